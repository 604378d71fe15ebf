//! The authors' real-robot checkpoints (RGB, 60 Hz, 4 input delays) end to end on the command
//! line, and the rig made from a model: rest, the step response against the model's own
//! rollout, RGB recordings through numpy, and every mismatch refused by name.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use burn::prelude::*;
use common::{fails, ok, python, s, scr};
use scr_core::model::params::tensor;
use scr_core::model_rig::{ModelRig, ModelRigConfig};
use scr_core::twin::{PressureController, PressureParams};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn fixture(name: &str) -> PathBuf {
    root().join("tests/fixtures").join(name)
}

const KOOPMAN_ABCD: &str = "torch/20251029_1506_scr_match_2seg_koopman_attn";

/// The authors' Koopman + ABCD, imported with its rest frame and states.
fn import_real(dir: &Path) -> PathBuf {
    let out = dir.join("real.scrmodel");
    let ck = fixture(KOOPMAN_ABCD);
    let rest = format!("{}:0", s(&fixture("real_robot/rest.npz")));
    let text = ok(&scr(&[
        "import-torch",
        "--checkpoint",
        s(&ck.join("model_checkpoint.pt")),
        "--config",
        s(&ck.join("config.json")),
        "--rest-from",
        &rest,
        "--states",
        s(&fixture("real_robot/frames.npz")),
        "--out",
        s(&out),
    ]));
    assert!(
        text.contains("3x32x32 images") && text.contains("dt = 0.01667 s") && text.contains("latent std"),
        "{text}"
    );
    out
}

fn clean_config(dir: &Path) -> PathBuf {
    let p = dir.join("clean.toml");
    std::fs::write(&p, "pixel_noise = 0.0\n[pressure]\nsensor_noise = 0.0\n").unwrap();
    p
}

fn load(path: &Path) -> scr_core::model::LatentModel {
    scr_core::model::file::load_model(&std::fs::read(path).unwrap(), &Device::flex()).unwrap()
}

fn mse(a: &[u8], b: &[u8]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| ((x as f64 - y as f64) / 255.0).powi(2))
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn the_model_rig_at_rest_stays_at_the_models_rest_frame() {
    let dir = tempfile::tempdir().unwrap();
    let model = import_real(dir.path());
    let rest = load(&model).config().rest_frame.clone().unwrap();
    let cfg = ModelRigConfig::from_toml(&std::fs::read_to_string(clean_config(dir.path())).unwrap()).unwrap();
    let mut rig = ModelRig::new(load(&model), cfg, 3).unwrap();
    // Ten seconds vented: every frame stays at the stored rest frame (within the
    // encoder/decoder round trip, 5e-5 measured; a frame one tube width off is about 1e-2).
    let mut worst = 0.0f64;
    for _ in 0..600 {
        let o = rig.observe().unwrap();
        worst = worst.max(mse(&o.image, &rest));
        rig.advance().unwrap();
    }
    assert!(worst < 2e-4, "the rig drifts from rest: image MSE up to {worst:.2e}");
}

#[test]
fn the_model_rig_answers_a_step_as_the_models_own_rollout_through_the_same_pressure_loop() {
    let dir = tempfile::tempdir().unwrap();
    let path = import_real(dir.path());
    let model = load(&path);
    let cfg = model.config().clone();
    let config = ModelRigConfig {
        pixel_noise: 0.0,
        pressure: PressureParams {
            sensor_noise: 0.0,
            ..Default::default()
        },
    };
    let mut rig = ModelRig::new(model.clone(), config.clone(), 0).unwrap();
    // 0.5 s at rest, then a step of chamber 2 and 4 held for 1.5 s.
    let commands: Vec<[f64; 4]> = (0..120)
        .map(|k| if k < 30 { [0.0; 4] } else { [0.0, 0.5, 0.0, 0.3] })
        .collect();
    let rec = scr_core::model_rig::film(&mut rig, &commands, vec![0.0; commands.len()], &mut |_, _| {}).unwrap();
    assert_eq!((rec.frames.channels, rec.dt), (3, cfg.dt));

    // Independently: the tensor model (not the planner's flat dynamics the rig runs), from the
    // encoded rest frame, under the delay-stacked inputs of the twin's pressure loop stepped at
    // the same substeps (the sensor offset added: the model was trained on sensor readings).
    let device = Device::flex();
    let rest: Vec<f32> = cfg.rest_frame_f32().unwrap();
    let (mut z, _) = model.encode(tensor(rest, [1, 3, 32, 32], &device)).unwrap();
    let mut zd = z.zeros_like();
    let mut valves = PressureController::new(config.pressure.clone()).unwrap();
    let substeps = (cfg.dt / 0.002).ceil() as usize;
    let sensed = |v: &PressureController| v.chamber().map(|c| (c + config.pressure.sensor_offset) as f32);
    let mut history = vec![sensed(&valves); cfg.actuation_delays];
    let frame_of = |z: &Tensor<2>| -> Vec<u8> {
        let v: Vec<f32> = model
            .decode(z.clone())
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .unwrap();
        v.iter().map(|&x| (x.clamp(0.0, 1.0) * 255.0).round() as u8).collect()
    };
    let n = 3 * 32 * 32;
    let px = match &rec.frames.data {
        scr_core::data::FrameData::U8(v) => v,
        _ => panic!("uint8 frames"),
    };
    let mut moved = 0.0f64;
    for (k, cmd) in commands.iter().enumerate() {
        let mine = frame_of(&z);
        let theirs = &px[k * n..(k + 1) * n];
        let worst = mine.iter().zip(theirs).map(|(&a, &b)| a.abs_diff(b)).max().unwrap();
        assert!(
            worst <= 2,
            "frame {k}: the rig's frame differs from the model's rollout by {worst} grey levels"
        );
        moved = moved.max(mse(&mine, &px[..n]));
        valves.command(*cmd).unwrap();
        for _ in 0..substeps {
            valves.step(cfg.dt / substeps as f64);
        }
        history.remove(0);
        history.push(sensed(&valves));
        let u: Vec<f32> = history.iter().flatten().copied().collect();
        (z, zd) = model.step(z, zd, tensor(u, [1, 16], &device)).unwrap();
    }
    // The step moved the robot (a test of a rig that never moves would pass the above).
    assert!(
        moved > 1e-3,
        "the step did not move the robot: image MSE to rest {moved:.2e}"
    );
}

#[test]
fn rgb_recordings_round_trip_through_numpy_and_derive_their_static_set_at_their_rate() {
    let dir = tempfile::tempdir().unwrap();
    let model = import_real(dir.path());
    let steps = dir.path().join("steps.npz");
    let text = ok(&scr(&[
        "record",
        "--kind",
        "steps",
        "--minutes",
        "0.7",
        "--rig",
        &format!("model:{}", s(&model)),
        "--out",
        s(&steps),
    ]));
    assert!(text.contains("at 60 Hz"), "{text}");
    // numpy reads it (keys, dtypes, shapes, rate) and writes it back without our `dt` key.
    let resaved = dir.path().join("resaved.npz");
    let script = root().join("tests/python/check_recording.py");
    let out = Command::new(python())
        .arg(&script)
        .args(["rgb", s(&steps), s(&resaved)])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // The rate is read back from its time base; the static set at 60 Hz as numpy makes it.
    let stat = dir.path().join("static.npz");
    let text = ok(&scr(&[
        "record",
        "--kind",
        "static",
        "--from",
        s(&resaved),
        "--out",
        s(&stat),
    ]));
    assert!(text.contains("1 frames"), "{text}");
    let out = Command::new(python())
        .arg(&script)
        .args(["static", s(&resaved), s(&stat)])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn the_authors_models_plan_and_run_on_the_model_rig_and_other_formats_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let model = import_real(dir.path());
    let rig = format!("model:{}", s(&model));
    let plan = dir.path().join("plan.json");
    // Plan to frames of the real robot as their models draw them, and run the plan there.
    let text = ok(&scr(&[
        "plan",
        "--model",
        s(&model),
        "--targets",
        s(&fixture("real_robot/frames.npz")),
        "--limit",
        "2",
        "--preset",
        "setpoint_normal",
        "--out",
        s(&plan),
        "--execute-rig",
        &rig,
    ]));
    assert!(
        text.contains("executed open-loop on the model rig") && text.contains("not the robot"),
        "{text}"
    );
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&plan).unwrap()).unwrap();
    // Setpoint plans hold each target 2 s: 120 steps of 1/60 s, then the rest.
    assert_eq!(json["pressures"].as_array().unwrap().len(), 3 * 120);
    assert!((json["dt"].as_f64().unwrap() - 0.01667).abs() < 1e-9);

    // Gray targets for an RGB model.
    let gray = dir.path().join("gray.npz");
    ok(&scr(&[
        "record",
        "--kind",
        "smooth",
        "--minutes",
        "0.05",
        "--out",
        s(&gray),
    ]));
    fails(
        &scr(&[
            "plan",
            "--model",
            s(&model),
            "--targets",
            s(&gray),
            "--preset",
            "setpoint_normal",
            "--out",
            s(&plan),
        ]),
        "the model takes RGB 3x32x32",
    );
    // A twin model on the model rig, and the RGB model on the twin.
    let twin_model = root().join("static/models/koopman.scrmodel");
    let out = dir.path().join("eval");
    let targets = root().join("static/targets");
    let e = scr(&[
        "evaluate",
        "control",
        "--models",
        s(&twin_model),
        "--rig",
        &rig,
        "--targets",
        s(&targets),
        "--out",
        s(&out),
        "--quick",
    ]);
    fails(&e, "gray 1x32x32 frames at 50.0 Hz");
    assert!(String::from_utf8_lossy(&e.stderr).contains("RGB 3x32x32 frames at 60.0 Hz"));
    fails(
        &scr(&[
            "plan",
            "--model",
            s(&model),
            "--targets",
            s(&fixture("real_robot/frames.npz")),
            "--limit",
            "1",
            "--preset",
            "setpoint_normal",
            "--out",
            s(&plan),
            "--execute-twin",
        ]),
        "the frames differ",
    );
}

#[test]
fn a_model_rig_of_a_bad_file_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.npz");
    let model = import_real(dir.path());
    let bytes = std::fs::read(&model).unwrap();
    let truncated = dir.path().join("truncated.scrmodel");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    fails(
        &scr(&[
            "record",
            "--kind",
            "smooth",
            "--minutes",
            "0.05",
            "--rig",
            &format!("model:{}", s(&truncated)),
            "--out",
            s(&out),
        ]),
        "cannot load the model",
    );
    let foreign = dir.path().join("foreign.scrmodel");
    std::fs::write(&foreign, b"PK\x03\x04 a zip, not a model").unwrap();
    fails(
        &scr(&[
            "record",
            "--kind",
            "smooth",
            "--minutes",
            "0.05",
            "--rig",
            &format!("model:{}", s(&foreign)),
            "--out",
            s(&out),
        ]),
        "not an scr model file",
    );
    // Imported without --rest-from: the rig would not know the robot at rest.
    let ck = fixture(KOOPMAN_ABCD);
    let bare = dir.path().join("bare.scrmodel");
    ok(&scr(&[
        "import-torch",
        "--checkpoint",
        s(&ck.join("model_checkpoint.pt")),
        "--config",
        s(&ck.join("config.json")),
        "--out",
        s(&bare),
    ]));
    fails(
        &scr(&[
            "record",
            "--kind",
            "smooth",
            "--minutes",
            "0.05",
            "--rig",
            &format!("model:{}", s(&bare)),
            "--out",
            s(&out),
        ]),
        "carries no rest frame",
    );
    // A rest frame of another camera.
    let gray = dir.path().join("gray.npz");
    ok(&scr(&[
        "record",
        "--kind",
        "smooth",
        "--minutes",
        "0.05",
        "--out",
        s(&gray),
    ]));
    fails(
        &scr(&[
            "import-torch",
            "--checkpoint",
            s(&ck.join("model_checkpoint.pt")),
            "--config",
            s(&ck.join("config.json")),
            "--rest-from",
            s(&gray),
            "--out",
            s(&bare),
        ]),
        "its frames are gray 1x32x32, the model takes RGB 3x32x32",
    );
    assert!(!out.exists());
}

#[test]
fn a_preset_trains_on_rgb_60_hz_data_as_it_is_and_keeps_its_rest_frame() {
    let dir = tempfile::tempdir().unwrap();
    let model = import_real(dir.path());
    let data = dir.path().join("smooth.npz");
    ok(&scr(&[
        "record",
        "--kind",
        "smooth",
        "--minutes",
        "0.7",
        "--seed",
        "3",
        "--rig",
        &format!("model:{}", s(&model)),
        "--out",
        s(&data),
    ]));
    let run = dir.path().join("run");
    let text = ok(&scr(&[
        "train",
        "--preset",
        "koopman_abcd@tiny",
        "--data",
        s(&data),
        "--out",
        s(&run),
    ]));
    assert!(
        text.contains("made for the data: RGB 3x32x32 frames at 60.0 Hz"),
        "{text}"
    );
    // 25 steps at 60 Hz are 0.42 s, not the twin's 0.50 s.
    assert!(text.contains("multi-step image MSE, 0.42 s (25 steps)"), "{text}");
    let trained = load(&run.join("model.scrmodel"));
    let cfg = trained.config();
    assert_eq!(
        (cfg.channels, cfg.resolution, cfg.dt, cfg.actuation_dim),
        (3, 32, 0.01667, 4)
    );
    // Its rest frame is the recording's first frame (the plant at rest, with its camera noise).
    let rec = scr_core::data::Recording::from_npz(&std::fs::read(&data).unwrap()).unwrap();
    let first: Vec<u8> = rec
        .first_frame()
        .unwrap()
        .iter()
        .map(|&v| (v * 255.0).round() as u8)
        .collect();
    assert_eq!(cfg.rest_frame.as_deref(), Some(first.as_slice()));
    // Resumed, the run keeps the data's format.
    let text = ok(&scr(&[
        "train",
        "--preset",
        "koopman_abcd@tiny",
        "--data",
        s(&data),
        "--out",
        s(&run),
        "--resume",
        "--epochs",
        "4",
    ]));
    assert!(!text.contains("error"), "{text}");
}

#[test]
fn the_authors_model_is_evaluated_on_the_rig_made_from_it_with_targets_designed_there() {
    let dir = tempfile::tempdir().unwrap();
    let model = import_real(dir.path());
    // A dynamic set designed on the plant: its states at 60 Hz, times in seconds.
    let spec = dir.path().join("dn.toml");
    std::fs::write(&spec, "preset = \"dynamic_normal\"\ncount = 1\nseed = 3\n[generate]\nkind = \"keyframes\"\nevery_s = 0.8\nrange = { low = 0.05, high = 0.6 }\n").unwrap();
    let targets = dir.path().join("targets");
    std::fs::create_dir_all(&targets).unwrap();
    ok(&scr(&[
        "design",
        "--spec",
        s(&spec),
        "--model",
        s(&model),
        "--out",
        s(&targets.join("dynamic_normal.json")),
    ]));
    let set: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(targets.join("dynamic_normal.json")).unwrap()).unwrap();
    assert_eq!(set["entries"][0]["shape"], serde_json::json!([3, 32, 32]));
    let out = dir.path().join("eval");
    let text = ok(&scr(&[
        "evaluate",
        "control",
        "--models",
        s(&model),
        "--targets",
        s(&targets),
        "--rig",
        &format!("model:{}", s(&model)),
        "--out",
        s(&out),
    ]));
    assert!(
        text.contains("1 cells done, 0 failed") && text.contains("not the robot"),
        "{text}"
    );
    let csv = std::fs::read_to_string(out.join("control.csv")).unwrap();
    let row: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    assert_eq!(row[3], "ok", "{csv}");
    // The dynamic normal preset is 4 s: 240 steps at 60 Hz.
    assert_eq!(row[8], "240", "{csv}");
    let (mse, rest): (f64, f64) = (row[4].parse().unwrap(), row[5].parse().unwrap());
    // Planned on the plant's own dynamics (not through its pressure loop): 4.2e-4 against
    // 2.8e-3 for holding rest when this was written.
    assert!(
        mse.is_finite() && mse < 0.5 * rest,
        "the plan beats holding rest on the rig made from its own model: {mse} vs {rest}"
    );
    assert!(
        std::fs::read_to_string(out.join("report.md"))
            .unwrap()
            .contains("not the robot")
    );
}
