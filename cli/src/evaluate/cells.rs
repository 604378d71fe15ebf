//! The evaluation's cache: every finished cell (one model on one trajectory, one model's
//! ablation metrics, one stress test) is a JSON file under `OUT/cells/`, written atomically
//! as soon as it is done, so an interrupted run resumes where it stopped. Failed cells are
//! stored with their reason (the report shows them) and tried again by the next run.

use std::path::{Path, PathBuf};

use serde::{Serialize, de::DeserializeOwned};

use crate::fsio;

/// The cells of one study in an output folder.
pub struct Cells {
    dir: PathBuf,
}

/// A cell's outcome.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Outcome<T> {
    /// The value when the cell succeeded.
    pub value: Option<T>,
    /// Why it failed.
    pub failed: Option<String>,
}

impl Cells {
    /// The cells of `study` under `out` (the folder is made by the first [`Cells::put`]).
    pub fn new(out: &Path, study: &str) -> anyhow::Result<Self> {
        Ok(Self {
            dir: out.join("cells").join(study),
        })
    }

    /// Refuses to mix cells made under different settings in one folder: the first run
    /// writes `settings` (e.g. which actuator model planned the commands) next to its cells,
    /// a later run with other settings is an error naming both.
    pub fn pin(&self, settings: &str) -> anyhow::Result<()> {
        let file = self.dir.join("SETTINGS");
        match std::fs::read_to_string(&file) {
            Ok(old) if old == settings => Ok(()),
            Ok(old) => anyhow::bail!(
                "{} holds cells made with `{old}`, this run uses `{settings}`: choose another --out",
                self.dir.display()
            ),
            Err(_) => {
                std::fs::create_dir_all(&self.dir)?;
                crate::fsio::write_atomic(&file, settings.as_bytes())
            }
        }
    }

    fn path(&self, key: &str) -> PathBuf {
        let safe: String = key
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() || "_.-".contains(c) { c } else { '_' })
            .collect();
        self.dir.join(format!("{safe}.json"))
    }

    /// The stored outcome of `key`, if a run finished it (a file that does not read is ignored:
    /// the cell runs again).
    pub fn get<T: DeserializeOwned>(&self, key: &str) -> Option<Outcome<T>> {
        let bytes = std::fs::read(self.path(key)).ok()?;
        serde_json::from_slice(&bytes).ok()
    }

    /// A finished value of `key` (failed cells are `None`, so they run again).
    pub fn done<T: DeserializeOwned>(&self, key: &str) -> Option<T> {
        self.get::<T>(key).and_then(|o| o.value)
    }

    /// Stores an outcome atomically.
    pub fn put<T: Serialize>(&self, key: &str, outcome: &Outcome<T>) -> anyhow::Result<()> {
        std::fs::create_dir_all(&self.dir)
            .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", self.dir.display()))?;
        fsio::write_atomic(&self.path(key), &serde_json::to_vec(outcome)?)
    }

    /// Every stored outcome, sorted by key.
    pub fn all<T: DeserializeOwned>(&self) -> Vec<(String, Outcome<T>)> {
        let mut out: Vec<(String, Outcome<T>)> = std::fs::read_dir(&self.dir)
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| {
                let name = e.file_name().to_string_lossy().strip_suffix(".json")?.to_owned();
                let bytes = std::fs::read(e.path()).ok()?;
                Some((name, serde_json::from_slice(&bytes).ok()?))
            })
            .collect();
        out.sort_by(|a, b| a.0.cmp(&b.0));
        out
    }
}
