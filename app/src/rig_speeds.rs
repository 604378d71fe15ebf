//! Each model's speed against the rig, as the bridge's `welcome` gives them (`scr-bridge
//! --model-speeds`, fitted by `scr fit-speed` on the rig's recordings), and which of the
//! page's models may take them. A speed belongs to the weights it was fitted for: the bridge
//! sends the model file's digest with each fit that names one, and a model the user loaded
//! from another file under the same name plans at its own speed.

use std::collections::BTreeMap;

/// The rig's speeds, by model name, and the model file each was fitted for.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RigSpeeds {
    /// The usable speeds (see [`RigSpeeds::from_welcome`]).
    pub speeds: BTreeMap<String, f64>,
    /// The digest ([`scr_core::model::file::digest`]) of the file each speed was fitted
    /// for, where the bridge named one.
    pub digests: BTreeMap<String, String>,
}

/// The rig's speed for one of the page's models.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RigSpeed {
    /// The rig has no fit for a model of this name.
    NoFit,
    /// The fit for this model's file (or a fit that names no file).
    Fitted(f64),
    /// A fit made for another file of this name: not taken.
    OtherFile(f64),
}

impl RigSpeeds {
    /// The welcome's speeds and digests; a speed the planner cannot use
    /// ([`scr_core::train::speed::is_usable_speed`], as `scr fit-speed`'s files bound it) is
    /// left out and said, so a bad bridge file never reaches a plan.
    pub fn from_welcome(speeds: BTreeMap<String, f64>, digests: BTreeMap<String, String>) -> (Self, Option<String>) {
        let (usable, bad): (Vec<_>, Vec<_>) = speeds
            .into_iter()
            .partition(|(_, r)| scr_core::train::speed::is_usable_speed(*r));
        let said = (!bad.is_empty()).then(|| {
            let each: Vec<String> = bad.iter().map(|(name, r)| format!("{name} {r}")).collect();
            format!(
                "the bridge's model speeds {} are not speeds in [0.25, 4]: planned at the model's own speed",
                each.join(", ")
            )
        });
        (
            Self {
                speeds: usable.into_iter().collect(),
                digests,
            },
            said,
        )
    }

    /// Whether the rig gave no speeds.
    pub fn is_empty(&self) -> bool {
        self.speeds.is_empty()
    }

    /// The rig's speed for the page's model `name`, whose file has `digest`.
    pub fn of(&self, name: &str, digest: &str) -> RigSpeed {
        match (self.speeds.get(name), self.digests.get(name)) {
            (None, _) => RigSpeed::NoFit,
            (Some(&r), Some(fitted)) if fitted != digest => RigSpeed::OtherFile(r),
            (Some(&r), _) => RigSpeed::Fitted(r),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use scr_core::model::file::digest;

    #[test]
    fn a_speed_is_taken_only_by_the_file_it_was_fitted_for() {
        let speeds = [("von".to_string(), 0.942), ("mlp".to_string(), 1.009)].into();
        let digests = [("von".to_string(), digest(b"the shipped von"))].into();
        let (rig, said) = RigSpeeds::from_welcome(speeds, digests);
        assert_eq!(said, None);
        assert_eq!(rig.of("von", &digest(b"the shipped von")), RigSpeed::Fitted(0.942));
        assert_eq!(
            rig.of("von", &digest(b"a von the user trained")),
            RigSpeed::OtherFile(0.942)
        );
        assert_eq!(
            rig.of("mlp", &digest(b"any mlp")),
            RigSpeed::Fitted(1.009),
            "a fit that names no file is taken"
        );
        assert_eq!(rig.of("koopman", &digest(b"any")), RigSpeed::NoFit);
    }

    #[test]
    fn unusable_speeds_are_left_out_and_said() {
        let speeds = [
            ("von".to_string(), 0.942),
            ("mlp".to_string(), 0.0),
            ("osc".to_string(), f64::NAN),
        ]
        .into();
        let (rig, said) = RigSpeeds::from_welcome(speeds, BTreeMap::new());
        assert_eq!(rig.speeds.keys().collect::<Vec<_>>(), ["von"]);
        let said = said.unwrap();
        assert!(
            said.contains("mlp 0") && said.contains("osc NaN") && said.contains("[0.25, 4]"),
            "{said}"
        );
        assert!(RigSpeeds::default().is_empty());
    }
}
