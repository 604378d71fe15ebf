//! The write-ahead file of a run being recorded (`<id>.npz.partial`): every frame appended as
//! it comes, so a bridge that crashes mid-run leaves what was streamed, and the next start
//! turns it into `<id>.npz` ([`super::RecordingStore::recover`]).
//!
//! Hand-written rather than an npz: a zip's directory comes last, so an npz cannot be
//! appended to and a cut one cannot be read. The layout is one JSON line of [`Header`], then
//! one fixed-size little-endian record per frame:
//!
//! ```text
//! commanded: channels x f64 | measured: channels x f64 | flags: u8 (1 frame_ok, 2 tip)
//! frame_time: f64 | tip: 2 x f64 | pixels: frame.len() x u8
//! ```
//!
//! A record cut short by the crash is dropped; every whole one is kept.

use std::io::{BufRead, Read, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The journal's first line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// The journal layout's version (1).
    pub journal: u32,
    /// The run's plan id.
    pub plan_id: String,
    /// Pressure channels.
    pub channels: usize,
    /// Step, s.
    pub dt: f64,
    /// Frame shape.
    pub frame: scr_core::data::FrameShape,
}

/// One recorded frame, as [`super::RunLog`] keeps it.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    /// The setpoint sent, bar (padded to the channels).
    pub commanded: Vec<f64>,
    /// What was measured after it, bar.
    pub measured: Vec<f64>,
    /// Whether the camera gave the frame.
    pub frame_ok: bool,
    /// When the frame was captured since the run began, s.
    pub frame_time: f64,
    /// The true tip position, where the rig knows it.
    pub tip: Option<[f64; 2]>,
    /// The frame (black where the camera gave none).
    pub pixels: Vec<u8>,
}

impl Header {
    fn record_len(&self) -> usize {
        16 * self.channels + 1 + 8 + 16 + self.frame.len()
    }
}

/// An open journal, appended to frame by frame.
#[derive(Debug)]
pub struct Journal {
    file: std::fs::File,
    path: PathBuf,
    header: Header,
    /// The first write that failed: the run goes on, its recording is saved from memory.
    pub failed: Option<String>,
}

impl Journal {
    /// Creates `path`, which must not exist, and writes the header.
    pub fn create(path: &Path, header: Header) -> std::io::Result<Self> {
        let mut file = std::fs::OpenOptions::new().write(true).create_new(true).open(path)?;
        // Held while the run lasts: a bridge starting on the same folder leaves it alone.
        file.try_lock()
            .map_err(|e| std::io::Error::other(format!("cannot lock {}: {e}", path.display())))?;
        let mut line = serde_json::to_vec(&header).map_err(std::io::Error::other)?;
        line.push(b'\n');
        file.write_all(&line)?;
        Ok(Self {
            file,
            path: path.to_path_buf(),
            header,
            failed: None,
        })
    }

    /// The journal's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Removes the journal (its run is saved), then lets its lock go.
    pub fn remove(self) {
        if let Err(e) = std::fs::remove_file(&self.path) {
            tracing::warn!("cannot remove {}: {e}", self.path.display());
        }
    }

    /// Appends one frame (one write: a crash leaves whole records and at most one cut one).
    pub fn append(&mut self, e: &Entry) {
        if self.failed.is_some() {
            return;
        }
        let mut rec = Vec::with_capacity(self.header.record_len());
        for v in e.commanded.iter().chain(&e.measured) {
            rec.extend_from_slice(&v.to_le_bytes());
        }
        rec.push(e.frame_ok as u8 | (e.tip.is_some() as u8) << 1);
        rec.extend_from_slice(&e.frame_time.to_le_bytes());
        for v in e.tip.unwrap_or([f64::NAN; 2]) {
            rec.extend_from_slice(&v.to_le_bytes());
        }
        rec.extend_from_slice(&e.pixels);
        if rec.len() != self.header.record_len() {
            self.failed = Some(format!(
                "a frame of {} bytes, the journal's records have {}",
                rec.len(),
                self.header.record_len()
            ));
            return;
        }
        if let Err(e) = self.file.write_all(&rec) {
            self.failed = Some(format!("cannot append to {}: {e}", self.path.display()));
        }
    }
}

/// Reads a journal: its header and every whole record.
pub fn read(path: &Path) -> anyhow::Result<(Header, Vec<Entry>)> {
    use anyhow::Context;
    let mut r = std::io::BufReader::new(std::fs::File::open(path)?);
    let mut line = Vec::new();
    r.by_ref().take(64 * 1024).read_until(b'\n', &mut line)?;
    let header: Header =
        serde_json::from_slice(&line).with_context(|| format!("{}: not a recording journal", path.display()))?;
    anyhow::ensure!(
        header.journal == 1,
        "{}: journal version {} (this bridge reads 1)",
        path.display(),
        header.journal
    );
    let (m, len) = (header.channels, header.record_len());
    let mut entries = Vec::new();
    let mut rec = vec![0u8; len];
    while r.read_exact(&mut rec).is_ok() {
        let f = |i: usize| f64::from_le_bytes(rec[8 * i..8 * i + 8].try_into().unwrap_or_default());
        let at = 16 * m;
        let flags = rec[at];
        let g = |o: usize| f64::from_le_bytes(rec[o..o + 8].try_into().unwrap_or_default());
        entries.push(Entry {
            commanded: (0..m).map(f).collect(),
            measured: (m..2 * m).map(f).collect(),
            frame_ok: flags & 1 == 1,
            frame_time: g(at + 1),
            tip: (flags & 2 == 2).then(|| [g(at + 9), g(at + 17)]),
            pixels: rec[at + 25..].to_vec(),
        });
    }
    Ok((header, entries))
}
