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
//!
//! While a run streams, its frames are also appended to `<id>.npz.partial` ([`journal`]),
//! locked while the run holds it; the finished recording replaces it. A bridge that starts
//! finds the unlocked ones (a crash cut their run short) and saves each as `<id>.npz`, so a
//! crash keeps what was streamed. Ids are reserved across processes by that file, so two
//! bridges on one folder never write the same recording.

pub mod journal;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::Context;
use scr_core::data::{FrameData, Frames, Recording};

use crate::rig::Sample;

use crate::camera::FRAME_SIDE;

/// A run being recorded.
#[derive(Debug)]
pub struct RunLog {
    plan_id: String,
    /// The id reserved for it, with its write-ahead journal ([`RecordingStore::begin`]).
    reserved: Option<(String, journal::Journal)>,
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
    /// What the run is scored against, when the client said (a run recovered from its
    /// journal after a crash has none).
    pub scoring: Option<scr_core::data::RunScoring>,
}

impl RunLog {
    /// An empty log of a rig with `channels` channels, step `dt` (s) and frames of `shape`
    /// (a rig without a camera: `None`, black gray 32x32 frames).
    pub fn new(plan_id: &str, channels: usize, dt: f64, shape: Option<scr_core::data::FrameShape>) -> Self {
        Self {
            plan_id: plan_id.to_owned(),
            reserved: None,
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
            scoring: None,
        }
    }

    /// Adds one frame: the setpoint that was sent and what was measured after it (and
    /// appends it to the journal, if the run has one).
    pub fn push(&mut self, commanded: &[f64], s: &Sample) {
        let (frame_ok, pixels) = match &s.frame {
            Some(f) if f.len() == self.shape.len() => (true, f.clone()),
            _ => (false, vec![0u8; self.shape.len()]),
        };
        let taken = s
            .frame_stamp
            .filter(|_| frame_ok)
            .unwrap_or_else(std::time::Instant::now);
        let pad = |v: &[f64], n: usize| (0..n).map(|i| v.get(i).copied().unwrap_or(0.0)).collect::<Vec<_>>();
        let entry = journal::Entry {
            commanded: pad(commanded, self.channels),
            measured: pad(&s.measured, self.channels),
            frame_ok,
            frame_time: taken.saturating_duration_since(self.start).as_secs_f64(),
            tip: s.tip,
            pixels,
        };
        if let Some((_, j)) = &mut self.reserved {
            j.append(&entry);
        }
        self.record(entry);
    }

    /// Adds one frame to the log in memory.
    fn record(&mut self, e: journal::Entry) {
        self.images.extend_from_slice(&e.pixels);
        self.frame_ok.push(e.frame_ok as u8);
        self.frame_time.push(e.frame_time);
        self.measured.extend(&e.measured);
        self.commanded.extend(&e.commanded);
        match (&mut self.tips, e.tip) {
            (Some(t), Some(xy)) => t.extend(xy),
            _ => self.tips = None,
        }
        self.frames += 1;
    }

    /// Why the run's journal stopped taking frames, if it did.
    pub fn journal_error(&self) -> Option<&str> {
        self.reserved.as_ref().and_then(|(_, j)| j.failed.as_deref())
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
        let frames = Frames {
            count: self.frames,
            channels: sh.channels,
            height: sh.height,
            width: sh.width,
            data: FrameData::U8(self.images.clone()),
        };
        let mut rec = Recording::new(frames, self.channels, self.measured.clone())?;
        rec.dt = self.dt;
        // Stored per push as (setpoint, what was measured after it); written as the setpoint
        // sent after each frame: shift by one frame, the last repeating the last setpoint.
        let m = self.channels;
        let mut commanded = self.commanded.get(m..).unwrap_or_default().to_vec();
        commanded.extend_from_slice(
            self.commanded
                .get(self.commanded.len().saturating_sub(m)..)
                .unwrap_or_default(),
        );
        rec.commanded = Some(commanded);
        rec.tip = self
            .tips
            .clone()
            .filter(|t| t.len() == 2 * self.frames && self.frames > 0);
        rec.trajectory_time = Some((0..self.frames).map(|k| k as f64 * self.dt).collect());
        rec.scoring = self.scoring.clone();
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
    /// Uses (and creates) `dir`, and saves the runs a crash cut short there
    /// ([`Self::recover`]).
    pub fn new(dir: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create the recordings directory {}", dir.display()))?;
        let store = Self {
            dir: dir.to_path_buf(),
            counter: AtomicU64::new(0),
        };
        for r in store.recover() {
            match r {
                Ok((id, frames)) => tracing::warn!("recovered {frames} frames of a run cut short: recording {id}"),
                Err(e) => tracing::error!("cannot recover a run cut short: {e:#}"),
            }
        }
        Ok(store)
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// A new run's log with its id reserved and its journal open (`<id>.npz.partial`,
    /// locked while the run holds it). A folder that cannot be written gives a log kept
    /// in memory only, with the reason: the run may go on, its save will fail by name.
    pub fn begin(
        &self,
        plan_id: &str,
        channels: usize,
        dt: f64,
        shape: Option<scr_core::data::FrameShape>,
    ) -> (RunLog, Option<String>) {
        let mut log = RunLog::new(plan_id, channels, dt, shape);
        let header = journal::Header {
            journal: 1,
            plan_id: plan_id.to_owned(),
            channels,
            dt,
            frame: log.shape,
        };
        for _ in 0..1000 {
            let id = self.next_id(plan_id);
            let path = self.dir.join(format!("{id}.npz.partial"));
            match journal::Journal::create(&path, header.clone()) {
                // Reserved once the journal exists; an id a finished run (of another bridge)
                // already took is given back.
                Ok(j) if !self.dir.join(format!("{id}.npz")).exists() => {
                    log.reserved = Some((id, j));
                    return (log, None);
                }
                Ok(j) => j.remove(),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                Err(e) => {
                    return (
                        log,
                        Some(format!("cannot start the recording in {}: {e}", self.dir.display())),
                    );
                }
            }
        }
        (log, Some(format!("no free recording id in {}", self.dir.display())))
    }

    /// `<unix seconds>-<n>-<plan id>`, `n` counting this store's ids.
    fn next_id(&self, plan_id: &str) -> String {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let n = self.counter.fetch_add(1, Ordering::Relaxed);
        format!("{secs}-{n}-{plan_id}")
    }

    /// Writes a run atomically under its reserved id (a log without one gets a fresh id),
    /// then removes its journal; returns the id. A failed save leaves the journal, so the
    /// next start recovers the run.
    pub fn save(&self, log: &mut RunLog) -> anyhow::Result<String> {
        let bytes = log.to_recording()?.to_npz()?;
        let reserved = log.reserved.take();
        let mut tmp = tempfile::Builder::new()
            .prefix(".rec-")
            .suffix(".tmp")
            .tempfile_in(&self.dir)
            .with_context(|| format!("cannot write in {}", self.dir.display()))?;
        tmp.write_all(&bytes)
            .and_then(|()| tmp.as_file().sync_all())
            .with_context(|| format!("cannot write {}", tmp.path().display()))?;
        let mut id = match &reserved {
            Some((id, _)) => id.clone(),
            None => self.next_id(&log.plan_id),
        };
        // Never over another recording: the rename refuses an existing name.
        loop {
            match tmp.persist_noclobber(self.dir.join(format!("{id}.npz"))) {
                Ok(_) => break,
                Err(e) if e.error.kind() == std::io::ErrorKind::AlreadyExists => {
                    tmp = e.file;
                    id = self.next_id(&log.plan_id);
                }
                Err(e) => {
                    return Err(
                        anyhow::Error::new(e.error).context(format!("cannot write {id}.npz in {}", self.dir.display()))
                    );
                }
            }
        }
        if let Some((_, j)) = reserved {
            j.remove();
        }
        Ok(id)
    }

    /// Saves each journal no bridge holds (a crash cut its run short) as `<id>.npz` and
    /// removes it: the ids and frame counts recovered, or why one could not be.
    pub fn recover(&self) -> Vec<anyhow::Result<(String, usize)>> {
        let Ok(rd) = std::fs::read_dir(&self.dir) else {
            return Vec::new();
        };
        let partial: Vec<PathBuf> = rd
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| p.to_str().is_some_and(|n| n.ends_with(".npz.partial")))
            .collect();
        partial
            .into_iter()
            .filter_map(|p| self.recover_one(&p).transpose())
            .collect()
    }

    /// One journal: `None` when a running bridge holds it.
    fn recover_one(&self, path: &Path) -> anyhow::Result<Option<(String, usize)>> {
        let file = std::fs::File::open(path)?;
        if file.try_lock().is_err() {
            return Ok(None);
        }
        let (header, entries) = journal::read(path)?;
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        let id = name.strip_suffix(".npz.partial").unwrap_or(name).to_owned();
        let frames = entries.len();
        if frames == 0 {
            std::fs::remove_file(path)?;
            return Ok(Some((id, 0)));
        }
        let mut log = RunLog::new(&header.plan_id, header.channels, header.dt, Some(header.frame));
        for e in entries {
            log.record(e);
        }
        let bytes = log.to_recording()?.to_npz()?;
        let mut tmp = tempfile::Builder::new()
            .prefix(".rec-")
            .suffix(".tmp")
            .tempfile_in(&self.dir)?;
        tmp.write_all(&bytes)?;
        tmp.as_file().sync_all()?;
        tmp.persist_noclobber(self.dir.join(format!("{id}.npz")))
            .map_err(|e| e.error)?;
        std::fs::remove_file(path)?;
        Ok(Some((id, frames)))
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
        let ok =
            !id.is_empty() && id.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) && !id.contains("..");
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
        let (a, b) = (
            RecordingStore::new(dir.path()).unwrap(),
            RecordingStore::new(dir.path()).unwrap(),
        );
        let sample = crate::rig::Sample {
            measured: vec![0.001; 4],
            ..Default::default()
        };
        let save = |store: &RecordingStore| {
            let (mut log, why) = store.begin("p", 4, 0.02, None);
            assert_eq!(why, None);
            log.push(&[0.001; 4], &sample);
            store.save(&mut log).unwrap()
        };
        let ids: Vec<String> = (0..5).flat_map(|_| [save(&a), save(&b)]).collect();
        let mut unique = ids.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), 10, "{ids:?}");
        assert_eq!(a.list().len(), 10);
        // Every journal went with its finished recording.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 10);
    }

    #[test]
    fn a_run_cut_short_is_recovered_at_the_next_start_and_a_live_one_is_left_alone() {
        let dir = tempfile::tempdir().unwrap();
        let store = RecordingStore::new(dir.path()).unwrap();
        let shape = scr_core::data::FrameShape::square(1, 4);
        let sample = |k: u8| crate::rig::Sample {
            measured: vec![0.01 * k as f64; 4],
            frame: Some(vec![k; 16]),
            tip: Some([0.001 * k as f64, 0.2]),
            ..Default::default()
        };
        // A run that crashed after 3 frames and half of a fourth, and a live one.
        let (mut crashed, _) = store.begin("cut", 4, 0.02, Some(shape));
        for k in 0..3 {
            crashed.push(&[0.1 * k as f64; 4], &sample(k));
        }
        let (id, j) = crashed.reserved.take().unwrap();
        let path = j.path().to_path_buf();
        drop(j);
        let mut f = std::fs::OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(&[7u8; 20]).unwrap();
        let (mut live, _) = store.begin("live", 4, 0.02, Some(shape));
        live.push(&[0.0; 4], &sample(1));
        let again = RecordingStore::new(dir.path()).unwrap();
        assert_eq!(again.list(), vec![id.clone()], "only the cut run is recovered");
        let rec = scr_core::data::Recording::from_npz(&std::fs::read(again.path_of(&id).unwrap()).unwrap()).unwrap();
        assert_eq!(rec.len(), 3);
        assert_eq!(rec.tip.as_deref().unwrap()[4], 0.002);
        assert!(!path.exists());
        // The live run still saves under its own id.
        let live_id = store.save(&mut live).unwrap();
        assert!(live_id.ends_with("-live"), "{live_id}");
        assert_eq!(again.list().len(), 2);
    }
}
