//! The user's library: saved live-simulator states and drawn targets, kept in browser storage
//! across reloads and exported / imported as one versioned JSON file.
//!
//! Plain Rust (no browser calls), so every rule here is tested natively; the page only moves
//! the JSON in and out of `localStorage` and files.

use scr_core::control::targets::SavedState;
use serde::{Deserialize, Serialize};

/// Format version of the library file.
pub const LIBRARY_VERSION: u32 = 1;
/// The `localStorage` key.
pub const STORAGE_KEY: &str = "scr.library.v1";

/// What an entry holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EntryKind {
    /// A saved live-simulator state (image, neighbours, latent state, pressures).
    State(SavedState),
    /// A hand-drawn target image (`C * H * W` in `[0, 1]`), static.
    Drawing {
        /// Channels, height, width.
        shape: [usize; 3],
        /// Pixels, C-order.
        image: Vec<f32>,
    },
}

/// One saved item.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    /// Unique within the library.
    pub id: u64,
    /// User label.
    pub label: String,
    /// Milliseconds since the epoch when it was saved.
    pub saved_ms: f64,
    /// The content.
    #[serde(flatten)]
    pub kind: EntryKind,
}

impl Entry {
    /// The target image of this entry.
    pub fn image(&self) -> &[f32] {
        match &self.kind {
            EntryKind::State(s) => &s.image,
            EntryKind::Drawing { image, .. } => image,
        }
    }

    /// Channels, height, width.
    pub fn shape(&self) -> [usize; 3] {
        match &self.kind {
            EntryKind::State(s) => s.shape,
            EntryKind::Drawing { shape, .. } => *shape,
        }
    }

    fn check(&self) -> Result<(), String> {
        let [c, h, w] = self.shape();
        let n = c * h * w;
        let name = format!("entry {} (`{}`)", self.id, self.label);
        if n == 0 {
            return Err(format!("{name}: empty image shape {:?}", self.shape()));
        }
        let mut images: Vec<(&str, &[f32])> = vec![("image", self.image())];
        if let EntryKind::State(s) = &self.kind {
            images.push(("prev", &s.prev));
            images.push(("next", &s.next));
            if s.z.len() != s.z_dot.len() || s.z.is_empty() {
                return Err(format!(
                    "{name}: z has {} values and z_dot {}",
                    s.z.len(),
                    s.z_dot.len()
                ));
            }
            if let Some(v) = s.z.iter().chain(&s.z_dot).chain(&s.pressures).find(|v| !v.is_finite()) {
                return Err(format!("{name}: non-finite latent or pressure value {v}"));
            }
        }
        for (what, img) in images {
            if img.len() != n {
                return Err(format!(
                    "{name}: {what} has {} pixels, the shape {c}x{h}x{w} needs {n}",
                    img.len()
                ));
            }
            if let Some(v) = img.iter().find(|v| !(v.is_finite() && (0.0..=1.0).contains(*v))) {
                return Err(format!("{name}: {what} has pixel {v} outside [0, 1]"));
            }
        }
        Ok(())
    }
}

/// The whole library.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Library {
    /// Format version ([`LIBRARY_VERSION`]).
    pub version: u32,
    /// Entries, oldest first.
    pub entries: Vec<Entry>,
}

impl Library {
    /// An empty library.
    pub fn new() -> Self {
        Self {
            version: LIBRARY_VERSION,
            entries: Vec::new(),
        }
    }

    /// Parses and validates a library file (exported or from storage); the message names
    /// what is wrong.
    pub fn from_json(text: &str) -> Result<Self, String> {
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| format!("not a library file (not JSON: {e})"))?;
        match value.get("version").and_then(|v| v.as_u64()) {
            Some(v) if v == LIBRARY_VERSION as u64 => {}
            Some(v) => {
                return Err(format!(
                    "library version {v} is not supported (this app reads version {LIBRARY_VERSION})"
                ));
            }
            None => return Err("not a library file (no `version` field)".into()),
        }
        let lib: Library =
            serde_json::from_value(value).map_err(|e| format!("not a library file: {e}"))?;
        for e in &lib.entries {
            e.check()?;
        }
        let mut ids: Vec<u64> = lib.entries.iter().map(|e| e.id).collect();
        ids.sort_unstable();
        if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
            return Err(format!("entry id {} appears twice", w[0]));
        }
        Ok(lib)
    }

    /// Serialises the library.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_else(|_| "{}".into())
    }

    fn next_id(&self) -> u64 {
        self.entries.iter().map(|e| e.id + 1).max().unwrap_or(1)
    }

    /// Adds an entry after validating it; returns its id.
    pub fn add(&mut self, label: &str, saved_ms: f64, kind: EntryKind) -> Result<u64, String> {
        let entry = Entry {
            id: self.next_id(),
            label: label.trim().to_owned(),
            saved_ms,
            kind,
        };
        entry.check()?;
        let id = entry.id;
        self.entries.push(entry);
        Ok(id)
    }

    /// Removes the entry `id`; false if there was none.
    pub fn remove(&mut self, id: u64) -> bool {
        let before = self.entries.len();
        self.entries.retain(|e| e.id != id);
        self.entries.len() != before
    }

    /// The entry `id`.
    pub fn get(&self, id: u64) -> Option<&Entry> {
        self.entries.iter().find(|e| e.id == id)
    }

    /// Adds every entry of `other` under fresh ids (nothing of this library is replaced);
    /// returns how many were added.
    pub fn merge(&mut self, other: Library) -> usize {
        let n = other.entries.len();
        for mut e in other.entries {
            e.id = self.next_id();
            self.entries.push(e);
        }
        n
    }

    /// A label not yet used: `base`, `base 2`, `base 3`, ...
    pub fn fresh_label(&self, base: &str) -> String {
        let used = |l: &str| self.entries.iter().any(|e| e.label == l);
        if !used(base) {
            return base.to_owned();
        }
        (2..)
            .map(|i| format!("{base} {i}"))
            .find(|l| !used(l))
            .unwrap_or_else(|| base.to_owned())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(v: f32) -> SavedState {
        SavedState {
            version: 1,
            model: "von".into(),
            shape: [1, 4, 4],
            image: vec![v; 16],
            prev: vec![v * 0.5; 16],
            next: vec![v; 16],
            z: vec![0.1, -0.2],
            z_dot: vec![0.0, 0.3],
            pressures: vec![0.1, 0.2, 0.3, 0.4],
        }
    }

    #[test]
    fn entries_round_trip_through_json_and_merge_under_fresh_ids() {
        let mut lib = Library::new();
        let a = lib.add("bent left", 1.0, EntryKind::State(state(0.5))).unwrap();
        let b = lib
            .add(
                "drawn",
                2.0,
                EntryKind::Drawing {
                    shape: [1, 4, 4],
                    image: vec![0.25; 16],
                },
            )
            .unwrap();
        assert_ne!(a, b);
        let text = lib.to_json();
        // The file is plain JSON with the version and a kind per entry.
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["version"], 1);
        assert_eq!(v["entries"][0]["kind"], "state");
        assert_eq!(v["entries"][1]["kind"], "drawing");
        let back = Library::from_json(&text).unwrap();
        assert_eq!(back, lib);
        // Importing into a library that has entries keeps them and adds the others.
        let mut mine = Library::new();
        mine.add("mine", 3.0, EntryKind::State(state(0.1))).unwrap();
        assert_eq!(mine.merge(back), 2);
        assert_eq!(mine.entries.len(), 3);
        assert_eq!(mine.entries[0].label, "mine");
        let mut ids: Vec<u64> = mine.entries.iter().map(|e| e.id).collect();
        ids.dedup();
        assert_eq!(ids.len(), 3, "fresh ids");
        assert!(mine.remove(mine.entries[1].id));
        assert!(!mine.remove(999));
        assert_eq!(mine.entries.len(), 2);
        assert_eq!(mine.fresh_label("mine"), "mine 2");
        assert_eq!(mine.fresh_label("other"), "other");
    }

    #[test]
    fn bad_files_and_entries_are_refused_with_the_reason() {
        assert!(Library::from_json("PK\u{3}\u{4}").unwrap_err().contains("not JSON"));
        assert!(Library::from_json("{}").unwrap_err().contains("no `version`"));
        assert!(
            Library::from_json(r#"{"version":7,"entries":[]}"#)
                .unwrap_err()
                .contains("version 7 is not supported")
        );
        let mut lib = Library::new();
        let mut s = state(0.5);
        s.image.pop();
        assert!(
            lib.add("x", 0.0, EntryKind::State(s))
                .unwrap_err()
                .contains("image has 15 pixels")
        );
        let mut s = state(0.5);
        s.next[3] = 1.5;
        assert!(
            lib.add("x", 0.0, EntryKind::State(s))
                .unwrap_err()
                .contains("next has pixel 1.5")
        );
        let mut s = state(0.5);
        s.z_dot.push(0.0);
        assert!(lib.add("x", 0.0, EntryKind::State(s)).unwrap_err().contains("z has 2"));
        assert!(lib.entries.is_empty(), "nothing half-added");
        // A file with a duplicated id.
        lib.add("a", 0.0, EntryKind::State(state(0.2))).unwrap();
        let mut twice = lib.clone();
        twice.entries.push(lib.entries[0].clone());
        assert!(
            Library::from_json(&twice.to_json())
                .unwrap_err()
                .contains("appears twice")
        );
    }
}
