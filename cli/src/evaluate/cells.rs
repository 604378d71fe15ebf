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

/// `s` as it appears in a cell's file name (anything but letters, digits, `_.-` becomes `_`).
pub fn key_part(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "_.-".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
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

    /// Drops the cells of model `name` (those `owns` says are its) when they were made from
    /// another file than the one with `digest` (or from a file never recorded), so that a
    /// retrained or fine-tuned model is evaluated again rather than reported with its old
    /// numbers; then records `digest` for it.
    pub fn refresh(&self, name: &str, digest: &str, owns: impl Fn(&str) -> bool) -> anyhow::Result<usize> {
        let record = self.dir.join("models").join(name);
        if std::fs::read_to_string(&record).is_ok_and(|d| d == digest) {
            return Ok(0);
        }
        let mut dropped = 0;
        for e in std::fs::read_dir(&self.dir).into_iter().flatten().flatten() {
            let file = e.file_name().to_string_lossy().into_owned();
            if let Some(key) = file.strip_suffix(".json")
                && owns(key)
            {
                std::fs::remove_file(e.path())
                    .map_err(|err| anyhow::anyhow!("cannot remove {}: {err}", e.path().display()))?;
                dropped += 1;
            }
        }
        std::fs::create_dir_all(record.parent().unwrap_or(&self.dir))?;
        fsio::write_atomic(&record, digest.as_bytes())?;
        Ok(dropped)
    }

    fn path(&self, key: &str) -> PathBuf {
        self.dir.join(format!("{}.json", key_part(key)))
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
        std::fs::create_dir_all(&self.dir).map_err(|e| anyhow::anyhow!("cannot create {}: {e}", self.dir.display()))?;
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

#[cfg(test)]
mod tests {
    use super::{Cells, Outcome};

    #[test]
    fn a_changed_model_file_drops_only_its_own_cells() {
        let dir = tempfile::tempdir().unwrap();
        let cells = Cells::new(dir.path(), "control").unwrap();
        let one = Outcome {
            value: Some(1.0f64),
            failed: None,
        };
        for key in ["koopman__a", "koopman__b", "koopman_abcd__a"] {
            cells.put(key, &one).unwrap();
        }
        let owns = |k: &str| k.starts_with("koopman__");
        // Never recorded: its cells are of unknown origin and go; the other model's stay.
        assert_eq!(cells.refresh("koopman", "v1", owns).unwrap(), 2);
        assert!(cells.done::<f64>("koopman__a").is_none() && cells.done::<f64>("koopman_abcd__a").is_some());
        cells.put("koopman__a", &one).unwrap();
        assert_eq!(
            cells.refresh("koopman", "v1", owns).unwrap(),
            0,
            "the same file keeps its cells"
        );
        assert_eq!(cells.done::<f64>("koopman__a"), Some(1.0));
        assert_eq!(
            cells.refresh("koopman", "v2", owns).unwrap(),
            1,
            "a new file drops them"
        );
        assert_eq!(cells.all::<f64>().len(), 1, "only koopman_abcd's cell is left");
    }
}
