//! Planning speed: the paper's long preset (T = 1000, 22 waypoints, 200 Adam iterations) for
//! Koopman and the VON, our flat adjoint against the same algorithm in PyTorch with autograd
//! through the rollout (`bench/torch_control.py`, same weights and targets, same CPU). Set
//! `SCR_BENCH_PYTHON` to a Python with torch; `SCR_BENCH_TORCH_ITERS` (default 10) PyTorch
//! iterations are timed and scaled to 200.

use std::process::Command;
use std::time::Instant;

use burn::prelude::*;
use scr_core::control::problem::{assign, waypoint_steps};
use scr_core::control::{ControlSettings, FlatDynamics, LatentTarget, PlanRequest, make_plan};
use scr_core::data::NpzWriter;
use scr_core::model::{LatentModel, ModelConfig, RandomInit, Recorder};

fn main() {
    let device = Device::flex();
    let python = std::env::var("SCR_BENCH_PYTHON").ok();
    let torch_iters: usize = std::env::var("SCR_BENCH_TORCH_ITERS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    println!("planning, preset `long`: T = 1000, 22 waypoints, 200 iterations");
    println!(
        "{:<10} {:>12} {:>16} {:>10}  first cost ours / PyTorch",
        "model", "ours (s)", "PyTorch (s)", "speedup"
    );
    for preset in ["koopman", "von"] {
        let mut rec = Recorder::new(RandomInit::new(3));
        let model =
            LatentModel::from_source(ModelConfig::preset(preset).expect("preset"), &mut rec, &device).expect("model");
        let dynamics = FlatDynamics::<f32>::from_model(&model).expect("export");
        let targets: Vec<LatentTarget> = (0..20)
            .map(|k| LatentTarget {
                z: (0..10).map(|i| 0.3 * ((k * 10 + i) as f32 * 0.37).sin()).collect(),
                z_dot: vec![0.0; 10],
            })
            .collect();
        let rest = LatentTarget {
            z: vec![0.0; 10],
            z_dot: vec![0.0; 10],
        };
        let settings = ControlSettings::preset("long").expect("preset");
        let request = PlanRequest {
            settings: settings.clone(),
            targets: targets.clone(),
            rest: rest.clone(),
            rest_pressure: vec![0.001; 4],
            latent_std: 0.2,
            model: preset.into(),
            rig_max_pressure: 2.0,
            rig_max_step_change: None,
            actuator: None,
        };
        let mut best = f64::INFINITY;
        let mut plan = None;
        for _ in 0..3 {
            let t = Instant::now();
            plan = Some(make_plan(&dynamics, &request, &mut |_, _| true).expect("plan"));
            best = best.min(t.elapsed().as_secs_f64());
        }
        let plan = plan.expect("plan");
        let ours_first = plan.cost[0];
        let Some(python) = &python else {
            println!("{preset:<10} {best:>12.3} {:>16} {:>10}  {ours_first:.5e}", "-", "-");
            continue;
        };
        let dir = tempfile::tempdir().expect("tmp");
        let mut w = NpzWriter::new();
        for (name, shape, data) in &rec.taken {
            w.add(name, shape, data).expect("npz");
        }
        std::fs::write(dir.path().join("w.npz"), w.finish().expect("npz")).expect("write");
        let refs: Vec<&LatentTarget> = std::iter::once(&rest)
            .chain(&targets)
            .chain(std::iter::once(&rest))
            .collect();
        let steps = waypoint_steps(refs.len(), 1000);
        let which = assign(&steps, 1000, settings.assignment);
        let mut p = NpzWriter::new();
        let flat_targets: Vec<f32> = refs.iter().flat_map(|t| t.z.iter().copied()).collect();
        p.add("targets", &[refs.len(), 10], &flat_targets).expect("npz");
        p.add(
            "steps",
            &[steps.len()],
            &steps.iter().map(|&s| s as i64).collect::<Vec<_>>(),
        )
        .expect("npz");
        p.add(
            "which",
            &[which.len()],
            &which.iter().map(|&s| s as i64).collect::<Vec<_>>(),
        )
        .expect("npz");
        p.add("s0", &[20], &[0.0f32; 20]).expect("npz");
        p.add("u0", &[4], &[0.001f32; 4]).expect("npz");
        let scalar = |p: &mut NpzWriter, k: &str, v: f64| p.add(k, &[], &[v]).expect("npz");
        scalar(&mut p, "T", 1000.0);
        scalar(&mut p, "latent_std", 0.2);
        let wt = &settings.weights;
        scalar(&mut p, "w_path", wt.path);
        scalar(&mut p, "w_terminal_velocity", wt.terminal_velocity);
        scalar(&mut p, "w_increment", wt.increment);
        scalar(&mut p, "w_increment_bound", wt.increment_bound);
        scalar(&mut p, "max_increment", wt.max_increment);
        std::fs::write(dir.path().join("p.npz"), p.finish().expect("npz")).expect("write");
        let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench/torch_control.py");
        let out = Command::new(python)
            .arg(script)
            .arg(dir.path().join("w.npz"))
            .arg(dir.path().join("p.npz"))
            .arg(preset)
            .arg(torch_iters.to_string())
            .output()
            .expect("run PyTorch");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let json: serde_json::Value = serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).expect("json");
        let torch_total = json["seconds_per_iteration"].as_f64().unwrap_or(f64::NAN) * 200.0;
        println!(
            "{preset:<10} {best:>12.3} {torch_total:>16.1} {:>9.0}x  {ours_first:.5e} / {:.5e}",
            torch_total / best,
            json["first_cost"].as_f64().unwrap_or(f64::NAN)
        );
    }
    println!("(PyTorch: {torch_iters} iterations timed, scaled to 200; ours: best of 3 full runs)");
    rgb_against_gray(&device);
    actuator_overhead(&device);
}

/// A plan at T = 1000 (the `long` preset: 22 waypoints, 200 iterations) with the authors'
/// RGB Koopman + ABCD (4 input delays) against the twin's gray Koopman + ABCD (1 delay), the
/// shipped files, same targets (each model's encoding of the real robot's frames), best of 3.
fn rgb_against_gray(device: &Device) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let frames =
        scr_core::data::read_frames(&std::fs::read(root.join("tests/fixtures/real_robot/frames.npz")).expect("frames"))
            .expect("frames");
    println!("\nplanning at T = 1000 (`long`, 20 targets, 200 iterations): an RGB model against the twin's gray one");
    println!("{:<34} {:>10} {:>12}", "model", "plan (s)", "per step (us)");
    let mut times = Vec::new();
    for (file, label) in [
        (
            "static/models/koopman_abcd.scrmodel",
            "koopman_abcd (gray 32x32, 50 Hz)",
        ),
        (
            "static/models/real/ral_koopman_abcd.scrmodel",
            "ral_koopman_abcd (RGB, 60 Hz, 4 delays)",
        ),
    ] {
        let model =
            scr_core::model::file::load_model(&std::fs::read(root.join(file)).expect("model"), device).expect("model");
        let cfg = model.config().clone();
        let n = cfg.frame_shape().len();
        // Targets: the real robot's frames for the RGB model, their mean over channels for the gray one.
        let image = |i: usize| -> Vec<f32> {
            let f = frames.frame_f32(i % frames.count);
            if cfg.channels == 3 {
                f
            } else {
                (0..n).map(|p| (f[p] + f[n + p] + f[2 * n + p]) / 3.0).collect()
            }
        };
        let targets: Vec<LatentTarget> = (0..20)
            .map(|k| {
                scr_core::control::targets::target_from_observation(&model, &image(k), None, device).expect("target")
            })
            .collect();
        let rest = scr_core::control::targets::target_from_observation(&model, &image(0), None, device).expect("rest");
        let request = PlanRequest {
            settings: ControlSettings::preset("long").expect("preset"),
            targets,
            rest,
            rest_pressure: vec![0.001; 4],
            latent_std: cfg.trained.as_ref().map_or(0.2, |t| t.latent_std as f32),
            model: cfg.name.clone(),
            rig_max_pressure: 2.0,
            rig_max_step_change: None,
            actuator: None,
        };
        let dynamics = FlatDynamics::<f32>::from_model(&model).expect("export");
        let best = (0..3)
            .map(|_| {
                let t = Instant::now();
                make_plan(&dynamics, &request, &mut |_, _| true).expect("plan");
                t.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min);
        println!("{label:<34} {best:>10.3} {:>12.2}", best / (1000.0 * 200.0) * 1e6);
        times.push(best);
    }
    println!(
        "RGB / gray: {:.2}x (the optimiser runs in the latent space: the frames' channels enter only the targets' encoding; what differs is the two models' dynamics and input maps)",
        times[1] / times[0]
    );
}

/// Planning with and without the twin's identified controller model (the goal: within 1.5x
/// of the plain plan's time), for the `upswing` and `long` presets, best of 3.
fn actuator_overhead(device: &Device) {
    use scr_core::actuator::{ActuatorModel, ChannelModel};
    let twin = ChannelModel {
        dead_time_steps: 1,
        time_constant: 0.08,
        rise_rate: 1.5,
        fall_rate: 1.5,
        max_pressure: None,
        offset: 0.001,
    };
    let mut actuator = ActuatorModel::ideal(4, 0.02);
    actuator.channels = vec![twin; 4];
    println!("\nplanning through the controller model (the twin's: 20 ms dead time, 80 ms lag, 1.5 bar/s)");
    println!(
        "{:<10} {:<8} {:>14} {:>14} {:>7}",
        "model", "preset", "without (s)", "with (s)", "ratio"
    );
    for preset in ["koopman", "von"] {
        let model = LatentModel::from_source(
            ModelConfig::preset(preset).expect("preset"),
            &mut Recorder::new(RandomInit::new(3)),
            device,
        )
        .expect("model");
        let dynamics = FlatDynamics::<f32>::from_model(&model).expect("export");
        for (control, n) in [("upswing", 3usize), ("long", 20)] {
            let targets: Vec<LatentTarget> = (0..n)
                .map(|k| LatentTarget {
                    z: (0..10).map(|i| 0.3 * ((k * 10 + i) as f32 * 0.37).sin()).collect(),
                    z_dot: vec![0.0; 10],
                })
                .collect();
            let request = PlanRequest {
                settings: ControlSettings::preset(control).expect("preset"),
                targets,
                rest: LatentTarget {
                    z: vec![0.0; 10],
                    z_dot: vec![0.0; 10],
                },
                rest_pressure: vec![0.001; 4],
                latent_std: 0.2,
                model: preset.into(),
                rig_max_pressure: 2.0,
                rig_max_step_change: Some(0.1),
                actuator: None,
            };
            let time = |r: &PlanRequest| {
                (0..3)
                    .map(|_| {
                        let t = Instant::now();
                        make_plan(&dynamics, r, &mut |_, _| true).expect("plan");
                        t.elapsed().as_secs_f64()
                    })
                    .fold(f64::INFINITY, f64::min)
            };
            let without = time(&request);
            let with = time(&PlanRequest {
                actuator: Some(actuator.clone()),
                ..request.clone()
            });
            println!(
                "{preset:<10} {control:<8} {without:>14.3} {with:>14.3} {:>6.2}x",
                with / without
            );
        }
    }
}
