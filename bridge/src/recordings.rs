//! Recordings of executed plans, in the recordings' npz layout (`images`, measured `p1..pK`,
//! `commanded_p1..pK`, `trajectory_time`), written atomically into one directory and served
//! at `/recordings/` (list) and `/recordings/<id>.npz`.
//!
//! Frame 0 is the observation before the first setpoint (`trajectory_time` 0); frame `k`
//! is the observation after setpoint `k - 1`. `commanded_p*` at frame `k` is the setpoint
//! sent right after frame `k` was observed (setpoint `k`; the last frame repeats the last
//! setpoint, after which the rig vents): the convention of `scr record` and of plans, whose
//! row `k` is sent after state `k`. Rigs without a camera record black frames. Rigs with one
//! also record `frame_ok` (1 where the frame is the camera's, 0 where it had none: a camera
//! lost mid-run) and `frame_time` (when each frame was captured, s on the bridge's clock
//! since the run began; a missing frame gets the time of its step).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::Context;
use scr_core::data::{FrameData, Frames, Recording};

use crate::rig::Sample;

/// Camera side of the frames of the bridge's own cameras and of a rig without one.
pub const FRAME_SIDE: usize = 32;

/// A run being recorded.
#[derive(Debug, Clone)]
pub struct RunLog {
    channels: usize,
    dt: f64,
    shape: scr_core::data::FrameShape,
    images: Vec<u8>,
    measured: Vec<f64>,
    commanded: Vec<f64>,
    /// Tip positions while every sample carried one (the twin).
    tips: Option<Vec<f64>>,
    /// Per frame: whether the camera gave it.
    frame_ok: Vec<u8>,
    /// Per frame: its capture time since `start`, s.
    frame_time: Vec<f64>,
    /// When the log began (the run's clock origin).
    start: std::time::Instant,
    frames: usize,
}

impl RunLog {
    /// An empty log of a rig with `channels` channels, step `dt` (s) and frames of `shape`
    /// (a rig without a camera: `None`, black gray 32x32 frames).
    pub fn new(channels: usize, dt: f64, shape: Option<scr_core::data::FrameShape>) -> Self {
        Self {
            channels,
            dt,
            shape: shape.unwrap_or(scr_core::data::FrameShape::square(1, FRAME_SIDE)),
            images: Vec::new(),
            measured: Vec::new(),
            commanded: Vec::new(),
            tips: Some(Vec::new()),
            frame_ok: Vec::new(),
            frame_time: Vec::new(),
            start: std::time::Instant::now(),
            frames: 0,
        }
    }

    /// Adds one frame: the setpoint that was sent and what was measured after it.
    pub fn push(&mut self, commanded: &[f64], s: &Sample) {
        let ok = match &s.frame {
            Some(f) if f.len() == self.shape.len() => {
                self.images.extend_from_slice(f);
                true
            }
            _ => {
                self.images.extend(std::iter::repeat_n(0u8, self.shape.len()));
                false
            }
        };
        self.frame_ok.push(ok as u8);
        let taken = s.frame_stamp.filter(|_| ok).unwrap_or_else(std::time::Instant::now);
        self.frame_time.push(taken.saturating_duration_since(self.start).as_secs_f64());
        let pad = |v: &[f64], n: usize| {
            (0..n)
                .map(|i| v.get(i).copied().unwrap_or(0.0))
                .collect::<Vec<_>>()
        };
        self.measured.extend(pad(&s.measured, self.channels));
        self.commanded.extend(pad(commanded, self.channels));
        match (&mut self.tips, s.tip) {
            (Some(t), Some(xy)) => t.extend(xy),
            _ => self.tips = None,
        }
        self.frames += 1;
    }

    /// Frames recorded.
    pub fn len(&self) -> usize {
        self.frames
    }

    /// Whether nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.frames == 0
    }

    /// The recording.
    pub fn to_recording(&self) -> anyhow::Result<Recording> {
        let sh = self.shape;
        let frames = Frames { count: self.frames, channels: sh.channels, height: sh.height, width: sh.width, data: FrameData::U8(self.images.clone()) };
        let mut rec = Recording::new(frames, self.channels, self.measured.clone())?;
        rec.dt = self.dt;
        // Stored per push as (setpoint, what was measured after it); written as the setpoint
        // sent after each frame: shift by one frame, the last repeating the last setpoint.
        let m = self.channels;
        let mut commanded = self.commanded.get(m..).unwrap_or_default().to_vec();
        commanded.extend_from_slice(self.commanded.get(self.commanded.len().saturating_sub(m)..).unwrap_or_default());
        rec.commanded = Some(commanded);
        rec.tip = self.tips.clone().filter(|t| t.len() == 2 * self.frames && self.frames > 0);
        rec.trajectory_time = Some((0..self.frames).map(|k| k as f64 * self.dt).collect());
        // Only a rig with a camera (some frame came from it) records when its frames came.
        if self.frame_ok.contains(&1) {
            rec.frame_ok = Some(self.frame_ok.clone());
            rec.frame_time = Some(self.frame_time.clone());
        }
        Ok(rec)
    }
}

/// The directory of recordings.
#[derive(Debug)]
pub struct RecordingStore {
    dir: PathBuf,
    counter: AtomicU64,
}

impl RecordingStore {
    /// Uses (and creates) `dir`.
    pub fn new(dir: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create the recordings directory {}", dir.display()))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            counter: AtomicU64::new(0),
        })
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Writes a run atomically; returns its id (`<unix seconds>-<n>-<plan id>`).
    pub fn save(&self, plan_id: &str, log: &RunLog) -> anyhow::Result<String> {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let bytes = log.to_recording()?.to_npz()?;
        let mut tmp = tempfile::Builder::new()
            .prefix(".rec-")
            .suffix(".tmp")
            .tempfile_in(&self.dir)?;
        tmp.write_all(&bytes)?;
        tmp.as_file().sync_all()?;
        // Never over another recording: the rename refuses an existing name, and the next
        // number is tried (another bridge on the same folder counts from 0 too).
        loop {
            let n = self.counter.fetch_add(1, Ordering::Relaxed);
            let id = format!("{secs}-{n}-{plan_id}");
            match tmp.persist_noclobber(self.dir.join(format!("{id}.npz"))) {
                Ok(_) => return Ok(id),
                Err(e) if e.error.kind() == std::io::ErrorKind::AlreadyExists => tmp = e.file,
                Err(e) => return Err(e.error.into()),
            }
        }
    }

    /// Ids of the stored recordings, sorted.
    pub fn list(&self) -> Vec<String> {
        let mut out: Vec<String> = std::fs::read_dir(&self.dir)
            .map(|rd| {
                rd.filter_map(|e| e.ok())
                    .filter_map(|e| {
                        e.file_name()
                            .to_str()
                            .and_then(|n| n.strip_suffix(".npz"))
                            .map(str::to_owned)
                    })
                    .collect()
            })
            .unwrap_or_default();
        out.sort();
        out
    }

    /// The path of a recording id, if it is a valid, existing id.
    pub fn path_of(&self, id: &str) -> Option<PathBuf> {
        let ok = !id.is_empty()
            && id
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
            && !id.contains("..");
        let p = self.dir.join(format!("{id}.npz"));
        (ok && p.is_file()).then_some(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_stores_on_one_folder_never_overwrite_each_other() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (RecordingStore::new(dir.path()).unwrap(), RecordingStore::new(dir.path()).unwrap());
        let mut log = RunLog::new(4, 0.02, None);
        log.push(&[0.001; 4], &crate::rig::Sample { measured: vec![0.001; 4], ..Default::default() });
        let ids: Vec<String> = (0..5).flat_map(|_| [a.save("p", &log).unwrap(), b.save("p", &log).unwrap()]).collect();
        let mut unique = ids.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), 10, "{ids:?}");
        assert_eq!(a.list().len(), 10);
    }
}
