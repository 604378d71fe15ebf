//! Recordings: camera frames and chamber pressures at a fixed rate.
//!
//! One loader reads three layouts:
//!
//! * **scr_match2** (the authors' control-paper dataset, and what we write): `images` uint8
//!   `(N, 32, 32)` grayscale with the robot's base at the top; `p1`..`pK` float `(N,)`
//!   measured chamber pressure in bar; `trajectory_time` float `(N,)` in s, 0 during the
//!   leading rest frames. 50 Hz. Static sets derived from step recordings have only `images`
//!   and `p1`..`pK`.
//! * **RA-L** (the authors' earlier dataset): `images` float `(N, 3, R, R)` RGB in `[0, 1]`
//!   (channel-last `(N, R, R, 3)` is accepted too), `p1`..`pK` in Pa / 101325 (atmospheres),
//!   59.94 fps, no `trajectory_time`. Pressures are converted to bar on load.
//! * our extras on top of scr_match2 (all optional): `commanded_p1`..`commanded_pK` float
//!   `(N,)` commanded pressure in bar, `backbone_xy` float32 `(N, P, 2)` and `tip_xy` float64
//!   `(N, 2)` ground truth in metres (`x` right, `y` down, base at the origin); from a
//!   bridge with a separate camera, `frame_ok` uint8 `(N,)` (1 where the frame is the
//!   camera's, 0 where it had none) and `frame_time` float64 `(N,)` (capture time, s since
//!   the run began).
//!
//! ```
//! use scr_core::data::{Frames, Recording};
//! let rec = Recording::new(
//!     Frames::gray_u8(2, 32, 32, vec![0u8; 2 * 32 * 32]),
//!     4,
//!     vec![0.0; 8],
//! ).unwrap();
//! let bytes = rec.to_npz().unwrap();
//! let back = Recording::from_npz(&bytes).unwrap();
//! assert_eq!(back.len(), 2);
//! ```

use super::format::{DT_TOLERANCE, DataFormat, FrameShape};
use super::npz::{Array, ArrayData, NpzError, NpzReader, NpzWriter};

/// Frame interval of the scr_match2 layout (50 Hz), in s.
pub const SCR_MATCH2_DT: f64 = 0.02;
/// Frame interval of the RA-L layout (59.94 fps), in s.
pub const RAL_DT: f64 = 1001.0 / 60000.0;
/// Bar per atmosphere: RA-L pressures are stored as Pa / 101325.
pub const BAR_PER_ATM: f64 = 1.01325;

/// Which file layout a recording came from (or is written in).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Layout {
    /// The authors' control-paper layout (bar, 50 Hz, uint8 grayscale).
    ScrMatch2,
    /// The authors' RA-L layout (atmospheres, 59.94 fps, float RGB).
    Ral,
}

/// A problem with a recording's content.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum DataError {
    /// Archive-level or member-level problem.
    #[error(transparent)]
    Npz(#[from] NpzError),
    /// An array has the wrong number of dimensions or sizes.
    #[error("array `{key}` has shape {found:?}, expected {expected}")]
    WrongShape {
        /// Array name.
        key: String,
        /// Shape in the file.
        found: Vec<usize>,
        /// Description of the expected shape.
        expected: String,
    },
    /// An array's length differs from the number of frames.
    #[error("array `{key}` has {found} entries but `images` has {expected} frames")]
    LengthMismatch {
        /// Array name.
        key: String,
        /// Its length.
        found: usize,
        /// Number of frames.
        expected: usize,
    },
    /// A value is NaN or infinite.
    #[error("array `{key}` has a non-finite value ({value}) at index {index}")]
    NonFinite {
        /// Array name.
        key: String,
        /// Flat index of the first bad value.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A wrong dtype for a key whose dtype is fixed by the layout.
    #[error("array `{key}` has dtype {found}, expected {expected}")]
    WrongDtype {
        /// Array name.
        key: String,
        /// dtype in the file.
        found: String,
        /// Expected dtype(s).
        expected: String,
    },
    /// The recording is too short for what was asked of it.
    #[error("recording too short: {0}")]
    TooShort(String),
    /// An array holds something it cannot (a bad record, an index out of range).
    #[error("array `{key}`: {why}")]
    Invalid {
        /// Array name.
        key: String,
        /// What is wrong.
        why: String,
    },
    /// An argument to a data operation is invalid.
    #[error("invalid argument `{name}`: {why}")]
    InvalidArgument {
        /// Parameter name.
        name: &'static str,
        /// What is wrong.
        why: String,
    },
}

/// Pixel data of a sequence of frames.
#[derive(Clone, Debug, PartialEq)]
pub enum FrameData {
    /// uint8, 0..255 (scr_match2).
    U8(Vec<u8>),
    /// float in `[0, 1]` (RA-L).
    F32(Vec<f32>),
}

/// A sequence of frames `(N, C, H, W)`, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Frames {
    /// Number of frames.
    pub count: usize,
    /// Channels (1 grayscale, 3 RGB).
    pub channels: usize,
    /// Image rows (pixels; row 0 is the top).
    pub height: usize,
    /// Image columns (pixels).
    pub width: usize,
    /// C-order pixels.
    pub data: FrameData,
}

impl Frames {
    /// Grayscale uint8 frames `(count, height, width)`.
    pub fn gray_u8(count: usize, height: usize, width: usize, data: Vec<u8>) -> Self {
        Self {
            count,
            channels: 1,
            height,
            width,
            data: FrameData::U8(data),
        }
    }

    /// The shape of one frame.
    pub fn shape(&self) -> FrameShape {
        FrameShape {
            channels: self.channels,
            height: self.height,
            width: self.width,
        }
    }

    /// Values per frame.
    pub fn frame_len(&self) -> usize {
        self.channels * self.height * self.width
    }

    /// Frame `i` as floats in `[0, 1]`, `(C, H, W)`.
    pub fn frame_f32(&self, i: usize) -> Vec<f32> {
        let n = self.frame_len();
        match &self.data {
            FrameData::U8(v) => v[i * n..(i + 1) * n].iter().map(|&x| x as f32 / 255.0).collect(),
            FrameData::F32(v) => v[i * n..(i + 1) * n].to_vec(),
        }
    }

    /// Frame `i` in the file's own units as f64 (0..255 for uint8, [0, 1] for float).
    pub fn frame_raw_f64(&self, i: usize) -> Vec<f64> {
        let n = self.frame_len();
        match &self.data {
            FrameData::U8(v) => v[i * n..(i + 1) * n].iter().map(|&x| x as f64).collect(),
            FrameData::F32(v) => v[i * n..(i + 1) * n].iter().map(|&x| x as f64).collect(),
        }
    }

    /// The frames at `indices`, in that order.
    pub fn select(&self, indices: &[usize]) -> Frames {
        let n = self.frame_len();
        let data = match &self.data {
            FrameData::U8(v) => FrameData::U8(
                indices
                    .iter()
                    .flat_map(|&i| v[i * n..(i + 1) * n].iter().copied())
                    .collect(),
            ),
            FrameData::F32(v) => FrameData::F32(
                indices
                    .iter()
                    .flat_map(|&i| v[i * n..(i + 1) * n].iter().copied())
                    .collect(),
            ),
        };
        Frames {
            count: indices.len(),
            data,
            ..*self
        }
    }
}

/// Ground-truth backbone points per frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Backbone {
    /// Points per frame (base to tip).
    pub points: usize,
    /// `(N, points, 2)` world metres, `x` right, `y` down.
    pub xy: Vec<f32>,
}

/// A recording: frames, pressures (bar) and optional time base, commands and ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct Recording {
    /// Camera frames.
    pub frames: Frames,
    /// Number of pressure inputs (4 for the two-segment robot).
    pub actuation_dim: usize,
    /// Measured pressures `(N, actuation_dim)` row-major, in bar.
    pub pressure: Vec<f64>,
    /// Seconds since the excitation started; 0 during leading rest frames.
    pub trajectory_time: Option<Vec<f64>>,
    /// Frame interval, in s.
    pub dt: f64,
    /// The layout the data came from.
    pub layout: Layout,
    /// Commanded pressures `(N, actuation_dim)`, in bar.
    pub commanded: Option<Vec<f64>>,
    /// Ground-truth backbone.
    pub backbone: Option<Backbone>,
    /// Ground-truth tip `(N, 2)`, in m.
    pub tip: Option<Vec<f64>>,
    /// Per frame, 1 where the camera gave it and 0 where it had none (black frame).
    pub frame_ok: Option<Vec<u8>>,
    /// Per frame, when it was captured, s since the run began.
    pub frame_time: Option<Vec<f64>>,
    /// What the run is scored against, where the page described its plan
    /// ([`super::scoring`]).
    pub scoring: Option<super::scoring::RunScoring>,
}

impl Recording {
    /// A scr_match2 recording from frames and row-major `(N, actuation_dim)` pressures in bar.
    pub fn new(frames: Frames, actuation_dim: usize, pressure: Vec<f64>) -> Result<Self, DataError> {
        let rec = Self {
            frames,
            actuation_dim,
            pressure,
            trajectory_time: None,
            dt: SCR_MATCH2_DT,
            layout: Layout::ScrMatch2,
            commanded: None,
            backbone: None,
            tip: None,
            frame_ok: None,
            frame_time: None,
            scoring: None,
        };
        rec.validate()?;
        Ok(rec)
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.count
    }

    /// Frame shape, frame interval and pressure channels.
    pub fn format(&self) -> DataFormat {
        DataFormat {
            frame: self.frames.shape(),
            dt: self.dt,
            inputs: self.actuation_dim,
        }
    }

    /// The first frame, in `[0, 1]` (`C * H * W`): the rest frame of a recording that starts
    /// at rest (every recording we make; the leading `trajectory_time == 0` frames).
    pub fn first_frame(&self) -> Option<Vec<f32>> {
        (!self.is_empty()).then(|| self.frames.frame_f32(0))
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.frames.count == 0
    }

    /// Measured pressures of frame `i`, in bar.
    pub fn pressure_at(&self, i: usize) -> &[f64] {
        &self.pressure[i * self.actuation_dim..(i + 1) * self.actuation_dim]
    }

    /// Number of leading rest frames (`trajectory_time == 0`); 0 without a time base.
    pub fn rest_frames(&self) -> usize {
        self.trajectory_time
            .as_ref()
            .map_or(0, |t| t.iter().take_while(|&&v| v == 0.0).count())
    }

    /// Checks internal consistency (lengths, finiteness). Loaders call this.
    pub fn validate(&self) -> Result<(), DataError> {
        let n = self.frames.count;
        let frame_len = self.frames.frame_len();
        let pix = match &self.frames.data {
            FrameData::U8(v) => v.len(),
            FrameData::F32(v) => v.len(),
        };
        if pix != n * frame_len {
            return Err(DataError::WrongShape {
                key: "images".into(),
                found: vec![pix],
                expected: format!("{n} x {frame_len} values"),
            });
        }
        if self.actuation_dim == 0 {
            return Err(DataError::InvalidArgument {
                name: "actuation_dim",
                why: "at least one pressure channel (p1) is required".into(),
            });
        }
        check_rows("p", &self.pressure, n, self.actuation_dim)?;
        if let Some(t) = &self.trajectory_time {
            check_rows("trajectory_time", t, n, 1)?;
        }
        if let Some(c) = &self.commanded {
            check_rows("commanded_p", c, n, self.actuation_dim)?;
        }
        if let Some(b) = &self.backbone
            && b.xy.len() != n * b.points * 2
        {
            return Err(DataError::LengthMismatch {
                key: "backbone_xy".into(),
                found: b.xy.len() / (2 * b.points.max(1)),
                expected: n,
            });
        }
        if let Some(t) = &self.tip {
            check_rows("tip_xy", t, n, 2)?;
        }
        if let Some(ok) = &self.frame_ok
            && ok.len() != n
        {
            return Err(DataError::LengthMismatch {
                key: "frame_ok".into(),
                found: ok.len(),
                expected: n,
            });
        }
        if let Some(t) = &self.frame_time {
            check_rows("frame_time", t, n, 1)?;
        }
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(DataError::InvalidArgument {
                name: "dt",
                why: format!("{} is not > 0", self.dt),
            });
        }
        Ok(())
    }

    /// Reads a recording from `.npz` bytes, detecting the layout (see the module docs).
    pub fn from_npz(bytes: &[u8]) -> Result<Self, DataError> {
        let mut r = NpzReader::new(bytes)?;
        let images = r.read("images")?;
        let has_time = r.contains("trajectory_time");
        let float_images = !matches!(images.data, ArrayData::U8(_));
        let layout = if float_images && !has_time {
            Layout::Ral
        } else {
            Layout::ScrMatch2
        };
        let frames = frames_from_array(images)?;
        let n = frames.count;
        let scale = if layout == Layout::Ral { BAR_PER_ATM } else { 1.0 };
        let channels = read_columns(&mut r, "p", n, None)?;
        if channels.is_empty() {
            return Err(missing(&r, "p1"));
        }
        let trajectory_time = match r.read_optional("trajectory_time")? {
            Some(a) => Some(float_column("trajectory_time", a, n)?),
            None => None,
        };
        let commanded_cols = read_columns(&mut r, "commanded_p", n, Some(channels.len()))?;
        let commanded = match commanded_cols.len() {
            0 => None,
            c if c == channels.len() => Some(interleave(&commanded_cols, scale)),
            c => return Err(missing(&r, &format!("commanded_p{}", c + 1))),
        };
        let layout_dt = if layout == Layout::Ral { RAL_DT } else { SCR_MATCH2_DT };
        let dt = match r.read_optional("dt")? {
            Some(a) => read_dt(a)?,
            None => trajectory_dt(trajectory_time.as_deref(), layout_dt),
        };
        let rec = Self {
            frames,
            actuation_dim: channels.len(),
            pressure: interleave(&channels, scale),
            trajectory_time,
            dt,
            layout,
            commanded,
            backbone: read_backbone(&mut r, n)?,
            tip: read_tip(&mut r, n)?,
            frame_ok: read_frame_ok(&mut r, n)?,
            frame_time: match r.read_optional("frame_time")? {
                Some(a) => Some(float_column("frame_time", a, n)?),
                None => None,
            },
            scoring: None,
        };
        rec.validate()?;
        let frame_len = rec.frames.frame_len();
        Ok(Self {
            scoring: super::scoring::RunScoring::read(&mut r, frame_len)?,
            ..rec
        })
    }

    /// Writes the recording as `.npz` bytes in the scr_match2 layout (plus extras that are
    /// present). Pressures are written in bar as float64.
    pub fn to_npz(&self) -> Result<Vec<u8>, DataError> {
        self.validate()?;
        let n = self.len();
        let f = &self.frames;
        let mut w = NpzWriter::new();
        let shape: Vec<usize> = if f.channels == 1 {
            vec![n, f.height, f.width]
        } else {
            vec![n, f.channels, f.height, f.width]
        };
        match &f.data {
            FrameData::U8(v) => w.add("images", &shape, v)?,
            FrameData::F32(v) => w.add("images", &shape, v)?,
        }
        let k = self.actuation_dim;
        for c in 0..k {
            let col: Vec<f64> = (0..n).map(|i| self.pressure[i * k + c]).collect();
            w.add(&format!("p{}", c + 1), &[n], &col)?;
        }
        if let Some(t) = &self.trajectory_time {
            w.add("trajectory_time", &[n], t)?;
        }
        if let Some(cmd) = &self.commanded {
            for c in 0..k {
                let col: Vec<f64> = (0..n).map(|i| cmd[i * k + c]).collect();
                w.add(&format!("commanded_p{}", c + 1), &[n], &col)?;
            }
        }
        if let Some(b) = &self.backbone {
            w.add("backbone_xy", &[n, b.points, 2], &b.xy)?;
        }
        if let Some(t) = &self.tip {
            w.add("tip_xy", &[n, 2], t)?;
        }
        if let Some(ok) = &self.frame_ok {
            w.add("frame_ok", &[n], ok)?;
        }
        if let Some(t) = &self.frame_time {
            w.add("frame_time", &[n], t)?;
        }
        if let Some(sc) = &self.scoring {
            sc.write(&mut w, k)?;
        }
        w.add("dt", &[], &[self.dt])?;
        Ok(w.finish()?)
    }
}

/// The `dt` key: one finite float > 0 (shape `()` or `(1,)`).
fn read_dt(a: Array) -> Result<f64, DataError> {
    let v = a
        .data
        .to_f64()
        .filter(|v| v.len() == 1)
        .ok_or_else(|| DataError::WrongShape {
            key: "dt".into(),
            found: a.shape.clone(),
            expected: "one float64, the frame interval in s".into(),
        })?;
    match v[0] {
        dt if dt.is_finite() && dt > 0.0 => Ok(dt),
        dt => Err(DataError::InvalidArgument {
            name: "dt",
            why: format!("{dt} s is not a frame interval > 0"),
        }),
    }
}

/// The frame interval of a time base: the median step between consecutive running frames,
/// or `fallback` where there are none or they agree with it (so a 50 Hz file reads as
/// exactly 0.02 s, not as its rounding).
fn trajectory_dt(time: Option<&[f64]>, fallback: f64) -> f64 {
    let Some(t) = time else { return fallback };
    let mut steps: Vec<f64> = t
        .windows(2)
        .filter(|w| w[0] > 0.0 && w[1] > w[0])
        .map(|w| w[1] - w[0])
        .collect();
    if steps.len() < 2 {
        return fallback;
    }
    steps.sort_by(f64::total_cmp);
    let median = steps[steps.len() / 2];
    if (median - fallback).abs() <= DT_TOLERANCE * fallback {
        fallback
    } else {
        median
    }
}

/// The `images` of an `.npz` alone (a recording, or a file of frames only, such as targets
/// or `scr import-torch --rest-from`'s), in any of the layouts' image shapes.
pub fn read_frames(bytes: &[u8]) -> Result<Frames, DataError> {
    frames_from_array(NpzReader::new(bytes)?.read("images")?)
}

fn check_rows(key: &str, v: &[f64], n: usize, width: usize) -> Result<(), DataError> {
    if v.len() != n * width {
        return Err(DataError::LengthMismatch {
            key: key.into(),
            found: v.len() / width,
            expected: n,
        });
    }
    check_finite(key, v)
}

fn check_finite(key: &str, v: &[f64]) -> Result<(), DataError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(DataError::NonFinite {
            key: key.into(),
            index,
            value: v[index],
        }),
        None => Ok(()),
    }
}

fn check_finite_f32(key: &str, v: &[f32]) -> Result<(), DataError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(DataError::NonFinite {
            key: key.into(),
            index,
            value: v[index] as f64,
        }),
        None => Ok(()),
    }
}

/// Frames of an `images`-like array: `(N, H, W)`, or `(N, C, H, W)` / `(N, H, W, C)` with C
/// in {1, 3}, uint8 or float in `[0, 1]`.
pub fn frames_from_array(images: Array) -> Result<Frames, DataError> {
    let s = images.shape.clone();
    let bad_shape = || DataError::WrongShape {
        key: "images".into(),
        found: s.clone(),
        expected: "(N, H, W) uint8, or (N, C, H, W) / (N, H, W, C) with C in {1, 3}".into(),
    };
    let (count, channels, height, width, channel_last) = match s.as_slice() {
        [n, h, w] => (*n, 1, *h, *w, false),
        [n, c, h, w] if *c == 1 || *c == 3 => (*n, *c, *h, *w, false),
        [n, h, w, c] if *c == 1 || *c == 3 => (*n, *c, *h, *w, true),
        _ => return Err(bad_shape()),
    };
    if height == 0 || width == 0 {
        return Err(bad_shape());
    }
    let data = match images.data {
        ArrayData::U8(v) => FrameData::U8(if channel_last {
            to_channel_first(&v, count, height, width, channels)
        } else {
            v
        }),
        ArrayData::F32(v) => {
            check_finite_f32("images", &v)?;
            FrameData::F32(if channel_last {
                to_channel_first(&v, count, height, width, channels)
            } else {
                v
            })
        }
        ArrayData::F64(v) => {
            let v: Vec<f32> = v.into_iter().map(|x| x as f32).collect();
            check_finite_f32("images", &v)?;
            FrameData::F32(if channel_last {
                to_channel_first(&v, count, height, width, channels)
            } else {
                v
            })
        }
    };
    Ok(Frames {
        count,
        channels,
        height,
        width,
        data,
    })
}

fn to_channel_first<T: Copy + Default>(v: &[T], n: usize, h: usize, w: usize, c: usize) -> Vec<T> {
    let mut out = vec![T::default(); v.len()];
    for i in 0..n {
        for y in 0..h {
            for x in 0..w {
                for ch in 0..c {
                    out[((i * c + ch) * h + y) * w + x] = v[((i * h + y) * w + x) * c + ch];
                }
            }
        }
    }
    out
}

/// A float column of length `n`: shape `(n,)` or `(n, 1)`.
fn float_column(key: &str, a: Array, n: usize) -> Result<Vec<f64>, DataError> {
    let len = match a.shape.as_slice() {
        [len] | [len, 1] => *len,
        _ => {
            return Err(DataError::WrongShape {
                key: key.into(),
                found: a.shape,
                expected: format!("({n},)"),
            });
        }
    };
    if len != n {
        return Err(DataError::LengthMismatch {
            key: key.into(),
            found: len,
            expected: n,
        });
    }
    let v = a.data.to_f64().ok_or_else(|| DataError::WrongDtype {
        key: key.into(),
        found: a.data.dtype_name().into(),
        expected: "float32 or float64".into(),
    })?;
    check_finite(key, &v)?;
    Ok(v)
}

fn interleave(cols: &[Vec<f64>], scale: f64) -> Vec<f64> {
    let n = cols[0].len();
    let k = cols.len();
    let mut out = vec![0.0; n * k];
    for (c, col) in cols.iter().enumerate() {
        for (i, v) in col.iter().enumerate() {
            out[i * k + c] = v * scale;
        }
    }
    out
}

/// `{prefix}1`, `{prefix}2`, ... as long as they exist (at most `max` of them), each checked
/// to be `n` finite floats.
fn read_columns(r: &mut NpzReader, prefix: &str, n: usize, max: Option<usize>) -> Result<Vec<Vec<f64>>, DataError> {
    let mut cols = Vec::new();
    for k in 1..=max.unwrap_or(usize::MAX) {
        let key = format!("{prefix}{k}");
        match r.read_optional(&key)? {
            Some(a) => cols.push(float_column(&key, a, n)?),
            None if max.is_some() => continue,
            None => break,
        }
    }
    Ok(cols)
}

/// The error for a key the layout needs, listing what the file has.
fn missing(r: &NpzReader, key: &str) -> DataError {
    NpzError::MissingKey {
        key: key.into(),
        available: r.names().join(", "),
    }
    .into()
}

/// The optional ground-truth backbone `(N, points, 2)`.
fn read_backbone(r: &mut NpzReader, n: usize) -> Result<Option<Backbone>, DataError> {
    let Some(a) = r.read_optional("backbone_xy")? else {
        return Ok(None);
    };
    if a.shape.len() != 3 || a.shape[2] != 2 {
        return Err(DataError::WrongShape {
            key: "backbone_xy".into(),
            found: a.shape,
            expected: "(N, points, 2)".into(),
        });
    }
    if a.shape[0] != n {
        return Err(DataError::LengthMismatch {
            key: "backbone_xy".into(),
            found: a.shape[0],
            expected: n,
        });
    }
    let xy = match a.data {
        ArrayData::F32(v) => v,
        ArrayData::F64(v) => v.into_iter().map(|x| x as f32).collect(),
        ArrayData::U8(_) => {
            return Err(DataError::WrongDtype {
                key: "backbone_xy".into(),
                found: "uint8".into(),
                expected: "float32 or float64".into(),
            });
        }
    };
    check_finite_f32("backbone_xy", &xy)?;
    Ok(Some(Backbone { points: a.shape[1], xy }))
}

/// The optional ground-truth tip `(N, 2)`.
/// `frame_ok`: uint8 (or numpy bool written as uint8) `(N,)`, each 0 or 1.
fn read_frame_ok(r: &mut NpzReader, n: usize) -> Result<Option<Vec<u8>>, DataError> {
    let Some(a) = r.read_optional("frame_ok")? else {
        return Ok(None);
    };
    if a.shape != [n] {
        return Err(DataError::WrongShape {
            key: "frame_ok".into(),
            found: a.shape,
            expected: format!("({n},)"),
        });
    }
    let ArrayData::U8(v) = a.data else {
        return Err(DataError::WrongDtype {
            key: "frame_ok".into(),
            found: a.data.dtype_name().into(),
            expected: "uint8".into(),
        });
    };
    if let Some(index) = v.iter().position(|&x| x > 1) {
        return Err(DataError::InvalidArgument {
            name: "frame_ok",
            why: format!("values are 0 or 1, frame {index} has {}", v[index]),
        });
    }
    Ok(Some(v))
}

fn read_tip(r: &mut NpzReader, n: usize) -> Result<Option<Vec<f64>>, DataError> {
    let Some(a) = r.read_optional("tip_xy")? else {
        return Ok(None);
    };
    if a.shape != [n, 2] {
        return Err(DataError::WrongShape {
            key: "tip_xy".into(),
            found: a.shape,
            expected: format!("({n}, 2)"),
        });
    }
    let v = a.data.to_f64().ok_or_else(|| DataError::WrongDtype {
        key: "tip_xy".into(),
        found: "uint8".into(),
        expected: "float32 or float64".into(),
    })?;
    check_finite("tip_xy", &v)?;
    Ok(Some(v))
}
