//! The target library: saved live-simulator states, drawn targets and recorded frames, and
//! the trajectories (target designs) made of them, as one versioned JSON file.
//!
//! The browser app keeps the user's library in `localStorage` and exports / imports it; `scr
//! design` writes the evaluation's target sets in the same format, so the page imports the very
//! targets of a report. Plain Rust, no I/O: every rule here is tested natively.
//!
//! ```json
//! {"version":1,
//!  "entries":[{"id":1,"label":"dn1 target 1","saved_ms":0,"kind":"state","version":1,"model":"koopman",...}],
//!  "trajectories":[{"name":"dn1","preset":"dynamic_normal","items":[{"entry":1,"time_s":0.58}],
//!                   "duration_s":null,"designed":{"model":"koopman","seed":0,"how":"..."}}]}
//! ```

use serde::{Deserialize, Serialize};

use crate::control::targets::SavedState;
use crate::control::{ControlSettings, DT};

/// Format version of the library file. Files without `trajectories` (the app's first
/// exports) are the same version: the field is optional.
pub const LIBRARY_VERSION: u32 = 1;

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
    /// A recorded camera frame (e.g. of a static set), static, with the pressures that
    /// produced it and, where the recording has it, the true tip position.
    Observation {
        /// Channels, height, width.
        shape: [usize; 3],
        /// Pixels in `[0, 1]`, C-order.
        image: Vec<f32>,
        /// The recorded (measured) pressures, bar.
        pressures: Vec<f32>,
        /// Ground-truth tip position `(x right, y down)`, m, when the recording carries it.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        tip_xy: Option<[f64; 2]>,
        /// Where it comes from (file and frame index).
        source: String,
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
    /// The target set it came with (imported sets keep their own group, apart from the
    /// user's saved states); `None` for the user's own.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub group: Option<String>,
    /// The content.
    #[serde(flatten)]
    pub kind: EntryKind,
}

/// One target of a design.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DesignItem {
    /// Library entry id.
    pub entry: u64,
    /// Dynamic presets: when the target is due, s from the start (all or none of the items).
    pub time_s: Option<f64>,
}

/// A target design: which entries a plan should reach, in which order and when.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Design {
    /// Control preset (one of the paper's six).
    pub preset: String,
    /// Targets in order.
    pub items: Vec<DesignItem>,
    /// Setpoints: how long each target is held (the segment horizon), s; `None` keeps the
    /// preset's. Dynamic: the trajectory's duration, s; `None` keeps the preset's.
    pub duration_s: Option<f64>,
}

/// How a trajectory of a target set was made, so a reader can make it again.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The model that was run to design the states (empty for recorded frames).
    pub model: String,
    /// Seed of the schedule generator, if one was used.
    #[serde(default)]
    pub seed: u64,
    /// The schedule: pressures (bar) and times (s), or the recording and frame indices.
    pub how: String,
}

/// A named trajectory of a target set: a design plus how its targets were made.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// Name, unique in the library (e.g. `dynamic_fast_2`).
    pub name: String,
    /// Preset, targets and times.
    #[serde(flatten)]
    pub design: Design,
    /// Who designed it, how.
    pub designed: Provenance,
}

impl Design {
    /// The control settings of this design at the twin's 50 Hz ([`DT`]).
    pub fn settings(&self) -> Result<ControlSettings, String> {
        self.settings_at(DT)
    }

    /// The control settings of this design for a model of step `dt` (s): the preset with its
    /// horizon and waypoint times, which are in seconds ([`ControlSettings::preset_at`]).
    pub fn settings_at(&self, dt: f64) -> Result<ControlSettings, String> {
        let mut s = ControlSettings::preset_at(&self.preset, dt).map_err(|e| e.to_string())?;
        if let Some(d) = self.duration_s {
            if !(d.is_finite() && d >= 2.0 * dt) {
                return Err(format!("the duration {d} s must be at least {} s", 2.0 * dt));
            }
            s.horizon = (d / dt).round() as usize;
        }
        let timed = self.items.iter().filter(|i| i.time_s.is_some()).count();
        if timed == 0 {
            return Ok(s);
        }
        if s.setpoint {
            return Err(format!(
                "`{}` holds each target for the duration; times apply to dynamic presets",
                self.preset
            ));
        }
        if timed != self.items.len() {
            return Err(format!(
                "give every target a time or none ({timed} of {} have one)",
                self.items.len()
            ));
        }
        let total = s.horizon as f64 * dt;
        let mut steps = vec![0];
        for (k, item) in self.items.iter().enumerate() {
            let t = item.time_s.unwrap_or(0.0);
            // The state after n steps (time n dt) is state index n - 1.
            let idx = (t / dt).round() as i64 - 1;
            let prev = *steps.last().unwrap_or(&0) as i64;
            if !t.is_finite() || idx <= prev || idx >= s.horizon as i64 - 1 {
                return Err(format!(
                    "target {} at {t} s: times must increase and lie inside (0, {total:.2}) s with at least one step between targets",
                    k + 1
                ));
            }
            steps.push(idx as usize);
        }
        steps.push(s.horizon - 1);
        s.waypoint_steps = Some(steps);
        Ok(s)
    }
}

impl Entry {
    /// The target image of this entry.
    pub fn image(&self) -> &[f32] {
        match &self.kind {
            EntryKind::State(s) => &s.image,
            EntryKind::Drawing { image, .. } | EntryKind::Observation { image, .. } => image,
        }
    }

    /// Channels, height, width.
    pub fn shape(&self) -> [usize; 3] {
        match &self.kind {
            EntryKind::State(s) => s.shape,
            EntryKind::Drawing { shape, .. } | EntryKind::Observation { shape, .. } => *shape,
        }
    }

    /// The previous and next frames of a saved state (its velocity); `None` for static
    /// targets (drawings and recorded frames).
    pub fn neighbours(&self) -> Option<(&[f32], &[f32])> {
        match &self.kind {
            EntryKind::State(s) => Some((&s.prev, &s.next)),
            _ => None,
        }
    }

    /// The pressures that produced the target, bar (none for drawings).
    pub fn pressures(&self) -> Option<&[f32]> {
        match &self.kind {
            EntryKind::State(s) => Some(&s.pressures),
            EntryKind::Observation { pressures, .. } => Some(pressures),
            EntryKind::Drawing { .. } => None,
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
        if let EntryKind::Observation { pressures, .. } = &self.kind
            && let Some(v) = pressures.iter().find(|v| !v.is_finite())
        {
            return Err(format!("{name}: non-finite pressure {v}"));
        }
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
    /// Named trajectories over the entries (target sets; empty in a user's own library).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub trajectories: Vec<Trajectory>,
}

impl Library {
    /// An empty library.
    pub fn new() -> Self {
        Self {
            version: LIBRARY_VERSION,
            entries: Vec::new(),
            trajectories: Vec::new(),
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
        let lib: Library = serde_json::from_value(value).map_err(|e| format!("not a library file: {e}"))?;
        for e in &lib.entries {
            e.check()?;
        }
        let mut ids: Vec<u64> = lib.entries.iter().map(|e| e.id).collect();
        ids.sort_unstable();
        if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
            return Err(format!("entry id {} appears twice", w[0]));
        }
        lib.check_trajectories()?;
        Ok(lib)
    }

    fn check_trajectories(&self) -> Result<(), String> {
        for (i, t) in self.trajectories.iter().enumerate() {
            if self.trajectories[..i].iter().any(|o| o.name == t.name) {
                return Err(format!("trajectory `{}` appears twice", t.name));
            }
            if t.design.items.is_empty() {
                return Err(format!("trajectory `{}` has no targets", t.name));
            }
            if let Some(item) = t.design.items.iter().find(|it| self.get(it.entry).is_none()) {
                return Err(format!(
                    "trajectory `{}` names entry {}, which the library does not hold",
                    t.name, item.entry
                ));
            }
            t.design
                .settings()
                .map_err(|e| format!("trajectory `{}`: {e}", t.name))?;
        }
        Ok(())
    }

    /// The trajectory called `name`.
    pub fn trajectory(&self, name: &str) -> Option<&Trajectory> {
        self.trajectories.iter().find(|t| t.name == name)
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
            group: None,
            kind,
        };
        entry.check()?;
        let id = entry.id;
        self.entries.push(entry);
        Ok(id)
    }

    /// Renames entry `id` to `label` (trimmed); a blank label, one another entry has, or an
    /// unknown id is refused with the reason.
    pub fn rename(&mut self, id: u64, label: &str) -> Result<(), String> {
        let label = label.trim();
        if label.is_empty() {
            return Err("a label cannot be blank".into());
        }
        if self.entries.iter().any(|e| e.id != id && e.label == label) {
            return Err(format!("another entry is already called `{label}`"));
        }
        let e = self
            .entries
            .iter_mut()
            .find(|e| e.id == id)
            .ok_or_else(|| format!("no entry {id}"))?;
        e.label = label.to_owned();
        Ok(())
    }

    /// Removes the entry `id` (and the trajectories that use it); false if there was none.
    pub fn remove(&mut self, id: u64) -> bool {
        let before = self.entries.len();
        self.entries.retain(|e| e.id != id);
        // A trajectory without one of its targets is no longer a valid design.
        self.trajectories
            .retain(|t| t.design.items.iter().all(|i| i.entry != id));
        self.entries.len() != before
    }

    /// The entry `id`.
    pub fn get(&self, id: u64) -> Option<&Entry> {
        self.entries.iter().find(|e| e.id == id)
    }

    /// Adds every entry of `other` under fresh ids (nothing of this library is replaced),
    /// and its trajectories with their entry ids renumbered (a name already used gets a
    /// suffix); returns how many entries were added. An entry this library already holds
    /// (same label, time and content) and a trajectory it already holds are not added again,
    /// so re-importing an export changes nothing.
    pub fn merge(&mut self, other: Library) -> usize {
        let mut added = 0;
        let mut renumber = Vec::with_capacity(other.entries.len());
        for mut e in other.entries {
            let same = |x: &&Entry| x.label == e.label && x.saved_ms == e.saved_ms && x.kind == e.kind;
            if let Some(existing) = self.entries.iter().find(same) {
                renumber.push((e.id, existing.id));
                continue;
            }
            let id = self.next_id();
            renumber.push((e.id, id));
            e.id = id;
            self.entries.push(e);
            added += 1;
        }
        for mut t in other.trajectories {
            for item in &mut t.design.items {
                if let Some(&(_, new)) = renumber.iter().find(|(old, _)| *old == item.entry) {
                    item.entry = new;
                }
            }
            if self.trajectories.contains(&t) {
                continue;
            }
            let base = t.name.clone();
            let mut k = 2;
            while self.trajectory(&t.name).is_some() {
                t.name = format!("{base} {k}");
                k += 1;
            }
            self.trajectories.push(t);
        }
        added
    }

    /// [`Library::merge`] of a target set (a library with trajectories) into its own group:
    /// its entries are kept apart from the user's saved states under `group` (the set's
    /// name), so that importing the evaluation's sets does not flood "saved states". A
    /// library without trajectories (an export of saved states) merges as it is.
    pub fn merge_set(&mut self, mut other: Library, group: &str) -> usize {
        if !other.trajectories.is_empty() {
            for e in &mut other.entries {
                e.group.get_or_insert_with(|| group.to_owned());
            }
        }
        self.merge(other)
    }

    /// The groups of imported sets, in the order they came, with their entry counts.
    pub fn groups(&self) -> Vec<(String, usize)> {
        let mut out: Vec<(String, usize)> = Vec::new();
        for g in self.entries.iter().filter_map(|e| e.group.as_deref()) {
            match out.iter_mut().find(|(n, _)| n == g) {
                Some((_, k)) => *k += 1,
                None => out.push((g.to_owned(), 1)),
            }
        }
        out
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
    fn entries_are_renamed_to_unique_non_blank_labels() {
        let mut lib = Library::new();
        let a = lib.add("a", 1.0, EntryKind::State(state(0.2))).unwrap();
        lib.add("b", 2.0, EntryKind::State(state(0.3))).unwrap();
        lib.rename(a, "  upswing start ").unwrap();
        assert_eq!(lib.get(a).unwrap().label, "upswing start");
        assert!(lib.rename(a, " ").unwrap_err().contains("blank"));
        assert!(lib.rename(a, "b").unwrap_err().contains("already called `b`"));
        assert!(lib.rename(99, "c").unwrap_err().contains("no entry 99"));
        lib.rename(a, "upswing start").unwrap();
        assert_eq!(lib.get(a).unwrap().label, "upswing start");
    }

    #[test]
    fn re_importing_an_export_adds_nothing() {
        let mut lib = Library::new();
        lib.add("a", 1.0, EntryKind::State(state(0.2))).unwrap();
        lib.add(
            "b",
            2.0,
            EntryKind::Drawing {
                shape: [1, 4, 4],
                image: vec![0.5; 16],
            },
        )
        .unwrap();
        let export = lib.to_json();
        let mut mine = Library::new();
        mine.add("mine", 3.0, EntryKind::State(state(0.1))).unwrap();
        assert_eq!(mine.merge(Library::from_json(&export).unwrap()), 2);
        assert_eq!(mine.merge(Library::from_json(&export).unwrap()), 0);
        assert_eq!(mine.entries.len(), 3);
        // The same label with other content is another entry.
        let mut changed = Library::from_json(&export).unwrap();
        changed.entries[0].saved_ms = 9.0;
        assert_eq!(mine.merge(changed), 1);
        assert_eq!(mine.entries.len(), 4);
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

    /// An imported target set keeps its own group; the user's saved states stay apart, and
    /// an export of saved states (no trajectories) merges as it is. The group survives JSON.
    #[test]
    fn an_imported_set_keeps_its_own_group() {
        let mut mine = Library::new();
        let s = |v: f32| EntryKind::Drawing {
            shape: [1, 2, 2],
            image: vec![v; 4],
        };
        mine.add("my state", 1.0, s(0.1)).unwrap();
        let mut set = Library::new();
        let a = set.add("a", 2.0, s(0.2)).unwrap();
        let b = set.add("b", 3.0, s(0.3)).unwrap();
        set.trajectories.push(Trajectory {
            name: "setpoint_normal_1".into(),
            design: Design {
                preset: "setpoint_normal".into(),
                items: vec![
                    DesignItem { entry: a, time_s: None },
                    DesignItem { entry: b, time_s: None },
                ],
                duration_s: None,
            },
            designed: Provenance::default(),
        });
        assert_eq!(mine.merge_set(set.clone(), "setpoint_normal"), 2);
        assert_eq!(mine.groups(), vec![("setpoint_normal".to_string(), 2)]);
        assert_eq!(
            mine.entries.iter().filter(|e| e.group.is_none()).count(),
            1,
            "saved states apart"
        );
        let back = Library::from_json(&mine.to_json()).unwrap();
        assert_eq!(back.groups(), mine.groups());
        assert_eq!(
            mine.merge_set(set, "setpoint_normal"),
            0,
            "importing it again adds nothing"
        );
        // An export of saved states merges as saved states.
        let mut other = Library::new();
        other.add("theirs", 4.0, s(0.4)).unwrap();
        mine.merge_set(other, "theirs.json");
        assert_eq!(mine.entries.iter().filter(|e| e.group.is_none()).count(), 2);
    }
}
