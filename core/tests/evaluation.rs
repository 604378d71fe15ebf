//! The evaluation's rules against hand-computed values: scoring (initial frame excluded),
//! tip errors, pressure MAE, designed states against manual stepping, the stress-test engine
//! against a manual rollout, and target-set files (trajectories) in the library format.

use burn::prelude::*;
use scr_core::control::{Plan, REST_PRESSURE};
use scr_core::evaluation::design::design_states;
use scr_core::evaluation::score::{Tips, frame_mse, pressure_mae_kpa, score_execution};
use scr_core::evaluation::stress::rollout_mse;
use scr_core::library::{Design, DesignItem, EntryKind, Library, Provenance, Trajectory};
use scr_core::model::params::tensor;
use scr_core::model::{LatentModel, ModelConfig};

fn plan(evaluation: Vec<(usize, Option<usize>)>) -> Plan {
    Plan {
        version: 1,
        model: "m".into(),
        preset: "dynamic_normal".into(),
        dt: 0.02,
        pressures: vec![vec![0.0; 4]; 4],
        latent: vec![vec![0.0; 2]; 4],
        cost: vec![],
        terms: Default::default(),
        evaluation,
        rate_limited_steps: 0,
        measured: None,
    }
}

#[test]
fn scores_are_the_mean_frame_mse_at_the_evaluation_steps_and_the_tip_distance() {
    // Tiny 2-pixel images. Targets: 0 -> [0.5, 0.5], 1 -> [1, 0]; rest [0, 0].
    let targets = vec![vec![0.5f32, 0.5], vec![1.0, 0.0]];
    let rest = vec![0.0f32, 0.0];
    // Frame 0 is the start (never scored, even if it is far off), then three steps.
    let frames = vec![vec![255u8, 255], vec![255, 0], vec![255, 255], vec![51, 0]];
    // A dynamic plan through target 0 (step 1), target 1 (step 2) and rest (step 3): the paper
    // scores every waypoint but the initial one (state 0, which make_plan leaves out).
    let p = plan(vec![(1, Some(0)), (2, Some(1)), (3, None)]);
    // Hand: step 1 [1,0] vs [.5,.5]: (0.25 + 0.25)/2 = 0.25; step 2 [1,1] vs [1,0]: 0.5;
    // step 3 [0.2, 0] vs [0,0]: 0.02. Mean (0.25 + 0.5 + 0.02) / 3.
    let tips_run = [[0.0, 0.0], [0.003, 0.004], [0.01, 0.0], [0.0, 0.0]];
    let truth = [Some([0.0, 0.0]), None];
    let s = score_execution(
        &p,
        &targets,
        &rest,
        &frames,
        Some(Tips {
            run: &tips_run,
            targets: &truth,
            rest: Some([0.0, 0.001]),
        }),
    )
    .unwrap();
    assert!((s.image_mse - 0.77 / 3.0).abs() < 1e-12, "{s:?}");
    assert_eq!(s.frames, 3);
    // Tips: step 1 5 mm from target 0; target 1 has no truth; step 3 1 mm from the rest tip.
    assert!((s.tip_error_mm.unwrap() - 3.0).abs() < 1e-9, "{s:?}");
    // A run that stopped before a scored step is an error that says so.
    let e = score_execution(&p, &targets, &rest, &frames[..3], None).unwrap_err();
    assert!(e.to_string().contains("after step 3, the run has 3 frames"), "{e}");
    assert!((frame_mse(&[255, 0], &[0.5, 0.5]) - 0.25).abs() < 1e-12);
}

#[test]
fn pressure_mae_is_in_kpa_over_channels() {
    // |0.10 - 0.15| + |0.20 - 0.10| + 0 + |0.5 - 0.3| = 0.35 bar over 4 channels = 8.75 kPa.
    let mae = pressure_mae_kpa(&[0.10, 0.20, 0.0, 0.5], &[0.15, 0.10, 0.0, 0.3]).unwrap();
    assert!((mae - 8.75).abs() < 1e-5, "{mae}");
    assert!(
        pressure_mae_kpa(&[0.1], &[0.1, 0.2])
            .unwrap_err()
            .to_string()
            .contains("1 planned pressures against 2")
    );
}

fn model(preset: &str) -> LatentModel {
    let mut cfg = ModelConfig::preset(preset).unwrap();
    cfg.actuation_delays = 2;
    LatentModel::new(cfg, 7, &Device::flex()).unwrap()
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

#[test]
fn designed_states_are_the_models_state_after_the_steps_with_its_neighbours() {
    let m = model("von");
    let cfg = m.config().clone();
    let device = Device::flex();
    let rest: Vec<f32> = (0..1024).map(|i| (i % 7) as f32 / 7.0).collect();
    let pressures: Vec<Vec<f32>> = (0..6).map(|i| vec![0.05 * i as f32, 0.1, 0.0, 0.2]).collect();
    let states = design_states(&m, "von", &rest, &pressures, &[2, 6]).unwrap();
    assert_eq!(states.len(), 2);
    // By hand: encode, zero velocity, delay slots start at rest, step under the stacked inputs.
    let (mut z, _) = m.encode(tensor(rest.clone(), [1, 1, 32, 32], &device)).unwrap();
    let mut zd = z.zeros_like();
    let mut hist = vec![vec![REST_PRESSURE; 4]; 2];
    for (i, p) in pressures.iter().enumerate() {
        hist.remove(0);
        hist.push(p.clone());
        let u: Vec<f32> = hist.iter().flatten().copied().collect();
        (z, zd) = m.step(z, zd, tensor(u, [1, 8], &device)).unwrap();
        if i == 1 {
            let zs = to_vec(z.clone());
            for (a, b) in zs.iter().zip(&states[0].z) {
                assert!((a - b).abs() < 1e-6);
            }
            assert_eq!(states[0].pressures, p.clone());
        }
    }
    let (zs, zds) = (to_vec(z.clone()), to_vec(zd.clone()));
    assert!(zs.iter().zip(&states[1].z).all(|(a, b)| (a - b).abs() < 1e-6));
    assert!(zds.iter().zip(&states[1].z_dot).all(|(a, b)| (a - b).abs() < 1e-6));
    // prev = decode(z - dt z_dot), rounded to 1e-3 and clamped like the app's saved states.
    let prev = to_vec(m.decode(z.clone() - zd.clone().mul_scalar(cfg.dt as f32)));
    assert!(
        prev.iter()
            .zip(&states[1].prev)
            .all(|(a, b)| (a.clamp(0.0, 1.0) - b).abs() <= 5e-4 + 1e-6)
    );
    // Same inputs, same states.
    assert_eq!(design_states(&m, "von", &rest, &pressures, &[2, 6]).unwrap(), states);
    // Bad save times and inputs are named.
    let e = design_states(&m, "von", &rest, &pressures, &[3, 2]).unwrap_err();
    assert!(e.to_string().contains("must increase within 1..=6"), "{e}");
    let e = design_states(&m, "von", &rest, &[vec![0.1; 3]], &[1]).unwrap_err();
    assert!(e.to_string().contains("3 pressures for a model of 4 inputs"), "{e}");
}

#[test]
fn the_stress_engine_scores_a_manual_rollout() {
    let m = model("koopman");
    let device = Device::flex();
    let start: Vec<f32> = (0..1024).map(|i| ((i * 13) % 17) as f32 / 17.0).collect();
    let hold = vec![vec![0.3f32, 0.0, 0.2, 0.1]; 10];
    let reference = vec![0.25f32; 1024];
    let curve = rollout_mse(
        &m,
        std::slice::from_ref(&start),
        std::slice::from_ref(&hold),
        5,
        1,
        |_, _, _| Some(reference.as_slice()),
    )
    .unwrap();
    assert_eq!(curve.steps, vec![5, 10]);
    let (mut z, _) = m.encode(tensor(start, [1, 1, 32, 32], &device)).unwrap();
    let mut zd = z.zeros_like();
    let u: Vec<f32> = hold[0].iter().chain(&hold[0]).copied().collect();
    for t in 1..=10 {
        (z, zd) = m.step(z, zd, tensor(u.clone(), [1, 8], &device)).unwrap();
        if t % 5 == 0 {
            let img = to_vec(m.decode(z.clone()));
            let mse = img.iter().map(|v| ((*v - 0.25) as f64).powi(2)).sum::<f64>() / 1024.0;
            assert!((curve.mse[0][t / 5 - 1] - mse).abs() < 1e-9, "step {t}");
        }
    }
    assert!(rollout_mse(&m, &[vec![0.0; 10]], std::slice::from_ref(&hold), 5, 1, |_, _, _| None).is_err());
}

#[test]
fn target_sets_keep_their_trajectories_through_the_file_and_an_import() {
    let mut lib = Library::new();
    let img = vec![0.5f32; 16];
    let a = lib
        .add(
            "a",
            0.0,
            EntryKind::Observation {
                shape: [1, 4, 4],
                image: img.clone(),
                pressures: vec![0.1; 4],
                tip_xy: Some([0.01, 0.2]),
                source: "steps.npz frame 9".into(),
            },
        )
        .unwrap();
    let b = lib
        .add(
            "b",
            0.0,
            EntryKind::Drawing {
                shape: [1, 4, 4],
                image: img,
            },
        )
        .unwrap();
    let traj = |name: &str, items: Vec<u64>| Trajectory {
        name: name.into(),
        design: Design {
            preset: "dynamic_normal".into(),
            items: items
                .into_iter()
                .map(|entry| DesignItem { entry, time_s: None })
                .collect(),
            duration_s: None,
        },
        designed: Provenance {
            model: "koopman".into(),
            seed: 3,
            how: "keyframes".into(),
        },
    };
    lib.trajectories.push(traj("t1", vec![a, b]));
    let text = lib.to_json();
    let back = Library::from_json(&text).unwrap();
    assert_eq!(back, lib);
    // Imported into a library that has entries: ids are renumbered inside the trajectories too.
    let mut mine = Library::new();
    mine.add(
        "mine",
        0.0,
        EntryKind::Drawing {
            shape: [1, 4, 4],
            image: vec![0.1; 16],
        },
    )
    .unwrap();
    mine.merge(back.clone());
    // The same export again adds nothing (entries and trajectory deduplicated); another
    // trajectory of the same name is kept under a fresh name.
    mine.merge(back.clone());
    assert_eq!((mine.entries.len(), mine.trajectories.len()), (3, 1));
    let mut other = back;
    other.trajectories[0].design.items.reverse();
    mine.merge(other);
    assert_eq!((mine.entries.len(), mine.trajectories.len()), (3, 2));
    assert_eq!(mine.trajectories[1].name, "t1 2");
    for t in &mine.trajectories {
        assert!(
            t.design
                .items
                .iter()
                .all(|i| mine.get(i.entry).is_some_and(|e| e.label != "mine"))
        );
    }
    Library::from_json(&mine.to_json()).unwrap();
    // Deleting a target drops the trajectories that used it (both use `b`), not the others.
    let mut two = mine.clone();
    let first = mine.trajectories[0].design.items[1].entry;
    mine.remove(first);
    assert_eq!(mine.trajectories.len(), 0);
    let unused = two.entries.iter().find(|e| e.label == "mine").unwrap().id;
    two.remove(unused);
    assert_eq!(two.trajectories.len(), 2);
    // A trajectory naming a missing entry, or with a bad preset, is refused by name.
    let mut bad = lib.clone();
    bad.trajectories.push(traj("t2", vec![99]));
    assert!(
        Library::from_json(&bad.to_json())
            .unwrap_err()
            .contains("`t2` names entry 99")
    );
    let mut bad = lib.clone();
    bad.trajectories[0].design.preset = "wobble".into();
    assert!(
        Library::from_json(&bad.to_json())
            .unwrap_err()
            .contains("unknown preset")
    );
    // A user library without trajectories (the app's first exports) still reads.
    assert!(
        Library::from_json(r#"{"version":1,"entries":[]}"#)
            .unwrap()
            .trajectories
            .is_empty()
    );
}
