//! Target design: which saved states and drawings a plan should reach, in which order and
//! when. Setpoint presets hold each target for a time and return to rest; dynamic presets pass
//! through the targets as an ordered trajectory, evenly spaced (the paper) or at the times the
//! user gives. The result is a [`PlanJob`] for the planner worker.

use scr_core::control::REST_PRESSURE;

use crate::library::Library;
pub use crate::library::{Design, DesignItem};
use crate::planner::{PlanJob, TargetImage};

/// The planner job of `design` for `model` (whose step is `dt`, s, and whose rest frame is
/// `rest_image`) from the library's entries; a target of another frame shape than the model's
/// is refused by name.
pub fn job(
    design: &Design,
    library: &Library,
    model: &str,
    (rest_image, dt): (&[f32], f64),
    rig_max_pressure: f64,
    rig_max_step_change: Option<f64>,
) -> Result<PlanJob, String> {
    if design.items.is_empty() {
        return Err("add at least one target (a saved state or a drawing)".into());
    }
    let mut settings = design.settings_at(dt)?;
    // The preset's pressure bound (0.9 bar) follows a rig limited below it (`scr-bridge
    // --max-pressure 0.3`): otherwise no plan could be made for that rig at all.
    if rig_max_pressure.is_finite() && rig_max_pressure > 0.0 {
        settings.optimiser.u_max = settings.optimiser.u_max.min(rig_max_pressure);
    }
    let mut targets = Vec::with_capacity(design.items.len());
    for (k, item) in design.items.iter().enumerate() {
        let e = library
            .get(item.entry)
            .ok_or_else(|| format!("target {} was deleted from the library", k + 1))?;
        let [c, h, w] = e.shape();
        let mut image = e.image().to_vec();
        if let Some(want) = scr_core::data::FrameShape::square_of_len(rest_image.len())
            && [want.channels, want.height, want.width] != [c, h, w]
        {
            let theirs = scr_core::data::FrameShape {
                channels: c,
                height: h,
                width: w,
            };
            // A drawing is a gray sketch of the pose: for a colour model of the same size it is
            // the same sketch in every channel. A camera frame or a saved state is data of its
            // camera, never converted.
            let sketch = matches!(e.kind, crate::library::EntryKind::Drawing { .. })
                && c == 1
                && (h, w) == (want.height, want.width);
            if !sketch {
                return Err(format!(
                    "target {} (`{}`) is {theirs}, the model `{model}` takes {want}: use targets of this model's camera (save a state of it, or import its target set)",
                    k + 1,
                    e.label
                ));
            }
            image = image.repeat(want.channels);
        }
        // Saved states carry their velocity; drawings and recorded frames are static.
        targets.push(TargetImage {
            label: e.label.clone(),
            image,
            neighbours: e.neighbours().map(|(p, n)| (p.to_vec(), n.to_vec())),
        });
    }
    Ok(PlanJob {
        model: model.to_owned(),
        settings,
        targets,
        rest_image: rest_image.to_vec(),
        rest_pressure: vec![REST_PRESSURE; 4],
        rig_max_pressure,
        rig_max_step_change,
        preview_backend: None,
        actuator: None,
        speed: 1.0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::library::EntryKind;
    use scr_core::control::targets::SavedState;

    fn library() -> Library {
        let mut lib = Library::new();
        let s = SavedState {
            version: 1,
            model: "von".into(),
            shape: [1, 2, 2],
            image: vec![0.5; 4],
            prev: vec![0.4; 4],
            next: vec![0.6; 4],
            z: vec![0.0; 2],
            z_dot: vec![0.0; 2],
            pressures: vec![0.1; 4],
        };
        lib.add("a", 0.0, EntryKind::State(s)).unwrap();
        lib.add(
            "b",
            0.0,
            EntryKind::Drawing {
                shape: [1, 2, 2],
                image: vec![0.0, 1.0, 0.0, 1.0],
            },
        )
        .unwrap();
        lib
    }

    #[test]
    fn times_become_waypoint_steps_between_rest_and_rest() {
        let d = Design {
            preset: "dynamic_normal".into(),
            items: vec![
                DesignItem {
                    entry: 1,
                    time_s: Some(1.0),
                },
                DesignItem {
                    entry: 2,
                    time_s: Some(2.5),
                },
            ],
            duration_s: Some(4.0),
        };
        let s = d.settings().unwrap();
        assert_eq!(s.horizon, 200);
        // State i is the state after step i + 1, at (i + 1) dt.
        assert_eq!(s.waypoint_steps, Some(vec![0, 49, 124, 199]));
        let job = job(&d, &library(), "von", (&[0.1; 4], 0.02), 0.9, Some(0.1)).unwrap();
        assert_eq!(job.targets.len(), 2);
        assert_eq!(job.targets[0].neighbours.as_ref().unwrap().0, vec![0.4; 4]);
        assert!(job.targets[1].neighbours.is_none(), "drawings are static");
        // Untimed: the preset's horizon and even spacing.
        let mut even = d.clone();
        even.items.iter_mut().for_each(|i| i.time_s = None);
        even.duration_s = None;
        let s = even.settings().unwrap();
        assert_eq!((s.horizon, s.waypoint_steps), (200, None));
    }

    #[test]
    fn bad_designs_say_what_to_change() {
        let item = |entry, t| DesignItem { entry, time_s: t };
        let d = |preset: &str, items, dur| Design {
            preset: preset.into(),
            items,
            duration_s: dur,
        };
        let err = |x: Design| job(&x, &library(), "von", (&[0.1; 4], 0.02), 0.9, Some(0.1)).unwrap_err();
        assert!(err(d("dynamic_normal", vec![], None)).contains("at least one target"));
        assert!(err(d("nope", vec![item(1, None)], None)).contains("unknown preset"));
        assert!(
            err(d("dynamic_normal", vec![item(1, Some(1.0)), item(2, None)], None))
                .contains("every target a time or none")
        );
        assert!(
            err(d("dynamic_normal", vec![item(1, Some(2.0)), item(2, Some(1.0))], None)).contains("target 2 at 1 s")
        );
        assert!(err(d("dynamic_normal", vec![item(1, Some(4.0))], Some(4.0))).contains("inside (0, 4.00) s"));
        assert!(err(d("setpoint_normal", vec![item(1, Some(1.0))], None)).contains("times apply to dynamic"));
        assert!(err(d("setpoint_normal", vec![item(1, None)], Some(0.0))).contains("duration 0 s"));
        assert!(err(d("setpoint_normal", vec![item(9, None)], None)).contains("deleted"));
        // Setpoints: the duration is the hold time per target.
        let s = d("setpoint_normal", vec![item(1, None)], Some(1.5)).settings().unwrap();
        assert_eq!(s.horizon, 75);
    }

    #[test]
    fn targets_of_another_camera_are_refused_by_name_and_a_drawing_is_a_sketch_for_any() {
        let one = |entry| Design {
            preset: "setpoint_normal".into(),
            items: vec![DesignItem { entry, time_s: None }],
            duration_s: None,
        };
        // An RGB model (rest frame 3x2x2) and a gray saved state: refused.
        let e = job(
            &one(1),
            &library(),
            "ral_koopman_abcd",
            (&[0.1; 12], 1.0 / 60.0),
            0.9,
            Some(0.1),
        )
        .unwrap_err();
        assert!(
            e.contains("gray 1x2x2") && e.contains("RGB 3x2x2") && e.contains("ral_koopman_abcd"),
            "{e}"
        );
        // A gray drawing: the same sketch in each channel.
        let j = job(
            &one(2),
            &library(),
            "ral_koopman_abcd",
            (&[0.1; 12], 1.0 / 60.0),
            0.9,
            Some(0.1),
        )
        .unwrap();
        assert_eq!(j.targets[0].image, [0.0, 1.0, 0.0, 1.0].repeat(3));
        // Of another size it is refused too.
        assert!(
            job(&one(2), &library(), "big", (&[0.1; 48], 1.0 / 60.0), 0.9, Some(0.1))
                .unwrap_err()
                .contains("RGB 3x4x4")
        );
        let d = one(2);
        // At 60 Hz a setpoint holds its 2 s: 120 steps.
        let ok = job(&d, &library(), "von", (&[0.1; 4], 1.0 / 60.0), 0.9, Some(0.1)).unwrap();
        assert_eq!(ok.settings.horizon, 120);
    }

    #[test]
    fn the_evaluation_target_sets_import_and_plan_in_the_page() {
        // The sets `scr design` wrote for the report (static/targets/) are what the page imports:
        // each reads as a library, merges into a user's library, and every trajectory becomes a
        // planner job with its targets and times.
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../static/targets");
        let mut files: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == "json"))
            .collect();
        files.sort();
        assert_eq!(files.len(), 6, "one set per trajectory type in {}", dir.display());
        let mut mine = library();
        for f in files {
            let set = Library::from_json(&std::fs::read_to_string(&f).unwrap())
                .unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            assert!(!set.trajectories.is_empty());
            mine.merge(set);
        }
        let rest = vec![0.0; 1024];
        let mut kinds = std::collections::BTreeSet::new();
        for t in &mine.trajectories {
            let planned = job(&t.design, &mine, "von", (&rest, 0.02), 0.9, Some(0.1))
                .unwrap_or_else(|e| panic!("{}: {e}", t.name));
            assert_eq!(planned.targets.len(), t.design.items.len());
            kinds.insert(t.design.preset.clone());
        }
        assert_eq!(kinds.len(), 6, "{kinds:?}");
    }

    #[test]
    fn a_rig_limited_below_the_preset_bound_can_be_planned_for() {
        let d = Design {
            preset: "setpoint_normal".into(),
            items: vec![DesignItem { entry: 1, time_s: None }],
            duration_s: None,
        };
        let j = job(&d, &library(), "von", (&[0.1; 4], 0.02), 0.3, Some(0.1)).unwrap();
        assert_eq!(j.settings.optimiser.u_max, 0.3);
        // The request passes the planner's own check against the rig's limit.
        j.settings.validate(j.rig_max_pressure).unwrap();
        let j = job(&d, &library(), "von", (&[0.1; 4], 0.02), 2.0, Some(0.1)).unwrap();
        assert_eq!(
            j.settings.optimiser.u_max, 0.9,
            "a stronger rig keeps the preset's bound"
        );
    }
}
