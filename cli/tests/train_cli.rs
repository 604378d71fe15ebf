//! `scr train` and `scr eval-model` end to end on a short twin recording: the run directory's
//! files, a killed-and-resumed run equal to an uninterrupted one, and every bad input
//! refused before training with a message naming it.

mod common;

use common::{fails, ok, python, s, scr};
use std::process::Command;

#[test]
fn train_resume_and_evaluate() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("smooth.npz");
    ok(&scr(&[
        "record",
        "--kind",
        "smooth",
        "--minutes",
        "0.7",
        "--seed",
        "3",
        "--out",
        s(&data),
    ]));

    // Uninterrupted.
    let full = dir.path().join("full");
    let text = ok(&scr(&[
        "train",
        "--preset",
        "koopman@tiny",
        "--data",
        s(&data),
        "--out",
        s(&full),
    ]));
    assert!(text.contains("multi-step image MSE, 0.50 s (25 steps)"), "{text}");
    for f in [
        "train.json",
        "checkpoint.scrckpt",
        "history.csv",
        "loss.png",
        "loss.svg",
        "model.scrmodel",
        "eval.csv",
        "eval.json",
    ] {
        assert!(full.join(f).exists(), "{f} missing");
    }
    let csv = std::fs::read_to_string(full.join("history.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 4, "{csv}");
    assert!(lines[0].starts_with("epoch,horizon,lr,steps,train_total,train_recon_static,train_kl"));
    let cols: Vec<&str> = lines[3].split(',').collect();
    assert_eq!(
        (cols[0], cols[1]),
        ("2", "5"),
        "epoch 2 uses the tiny schedule's horizon 5"
    );
    assert!(cols[4].parse::<f64>().unwrap().is_finite());
    assert_eq!(
        &std::fs::read(full.join("loss.png")).unwrap()[..8],
        b"\x89PNG\r\n\x1a\n"
    );
    assert!(std::fs::read_to_string(full.join("loss.svg")).unwrap().contains("<svg"));

    // Stopped after one epoch (as if killed after its checkpoint), then resumed.
    let parts = dir.path().join("parts");
    let text = ok(&scr(&[
        "train",
        "--preset",
        "koopman@tiny",
        "--data",
        s(&data),
        "--out",
        s(&parts),
        "--max-epochs-now",
        "1",
    ]));
    assert!(text.contains("stopped after epoch 1/3"), "{text}");
    assert!(!parts.join("model.scrmodel").exists());
    fails(
        &scr(&[
            "train",
            "--preset",
            "koopman@tiny",
            "--data",
            s(&data),
            "--out",
            s(&parts),
        ]),
        "pass --resume",
    );
    fails(
        &scr(&[
            "train",
            "--preset",
            "mlp@tiny",
            "--data",
            s(&data),
            "--out",
            s(&parts),
            "--resume",
        ]),
        "from preset `koopman@tiny`, not `mlp@tiny`",
    );
    ok(&scr(&[
        "train",
        "--preset",
        "koopman@tiny",
        "--data",
        s(&data),
        "--out",
        s(&parts),
        "--resume",
    ]));
    assert_eq!(
        std::fs::read(parts.join("model.scrmodel")).unwrap(),
        std::fs::read(full.join("model.scrmodel")).unwrap(),
        "the resumed run must produce the same model as the uninterrupted one"
    );
    assert_eq!(
        std::fs::read(parts.join("history.csv")).unwrap(),
        std::fs::read(full.join("history.csv")).unwrap()
    );

    // A finished run can be extended.
    let text = ok(&scr(&[
        "train",
        "--preset",
        "koopman@tiny",
        "--data",
        s(&data),
        "--out",
        s(&parts),
        "--resume",
        "--epochs",
        "4",
    ]));
    assert!(text.contains("multi-step image MSE"), "{text}");
    assert_eq!(
        std::fs::read_to_string(parts.join("history.csv"))
            .unwrap()
            .lines()
            .count(),
        5
    );
    fails(
        &scr(&[
            "train",
            "--preset",
            "koopman@tiny",
            "--data",
            s(&data),
            "--out",
            s(&parts),
            "--resume",
            "--epochs",
            "2",
        ]),
        "below the 4 epochs",
    );

    // eval-model on the trained model, and its CSV.
    let table = dir.path().join("eval.csv");
    let text = ok(&scr(&[
        "eval-model",
        "--model",
        s(&full.join("model.scrmodel")),
        "--data",
        s(&data),
        "--out",
        s(&table),
    ]));
    assert!(text.contains("latent std (for planning)"), "{text}");
    let csv = std::fs::read_to_string(&table).unwrap();
    assert!(csv.starts_with("model,windows,mse_0.5s,mse_1s"), "{csv}");
    let row: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    assert_eq!((row[0], row[1]), ("koopman", "50"));
    let mse: f64 = row[2].parse().unwrap();
    assert!(mse > 0.0 && mse < 1.0, "{mse}");
    // The model carries its latent std and training ranges.
    let model = std::fs::read(full.join("model.scrmodel")).unwrap();
    let cfg = scr_core::model::file::read_config(&model).unwrap();
    let stats = cfg.trained.expect("trained statistics");
    assert!(stats.latent_std > 0.0 && stats.pressure_range.len() == 4 && stats.motion_envelope.len() == 1024);
    assert_eq!(stats.train_preset, "koopman@tiny");
}

#[test]
fn bad_inputs_are_refused_before_training() {
    let dir = tempfile::tempdir().unwrap();
    let short = dir.path().join("short.npz");
    ok(&scr(&[
        "record",
        "--kind",
        "smooth",
        "--minutes",
        "0.05",
        "--out",
        s(&short),
    ]));
    let out = dir.path().join("run");
    fails(
        &scr(&["train", "--preset", "vonn", "--data", s(&short), "--out", s(&out)]),
        "unknown training preset `vonn`",
    );
    fails(
        &scr(&["train", "--preset", "koopman", "--data", s(&short), "--out", s(&out)]),
        "batches of 32, the preset needs at least 8",
    );
    fails(
        &scr(&[
            "train",
            "--preset",
            "koopman",
            "--data",
            s(&dir.path().join("none.npz")),
            "--out",
            s(&out),
        ]),
        "none.npz",
    );
    fails(
        &scr(&[
            "train",
            "--preset",
            "koopman",
            "--data",
            s(&short),
            "--out",
            s(&out),
            "--backend",
            "wgpu",
        ]),
        "wgpu",
    );
    fails(
        &scr(&[
            "train",
            "--preset",
            "koopman@tiny",
            "--data",
            s(&short),
            "--out",
            s(&out),
            "--lanes",
            "0",
        ]),
        "--lanes 0: must be in 1..=64",
    );
    let not_npz = dir.path().join("x.npz");
    std::fs::write(&not_npz, b"not a zip").unwrap();
    fails(
        &scr(&["train", "--preset", "koopman", "--data", s(&not_npz), "--out", s(&out)]),
        "x.npz",
    );
    assert!(!out.join("checkpoint.scrckpt").exists());
}

#[test]
fn trains_on_a_recording_written_by_numpy_in_the_authors_layout() {
    // Only the authors' keys (images uint8, p1..p4, trajectory_time), written by numpy with
    // float32 pressures: what their notebooks save.
    let dir = tempfile::tempdir().unwrap();
    let ours = dir.path().join("ours.npz");
    ok(&scr(&[
        "record",
        "--kind",
        "smooth",
        "--minutes",
        "0.7",
        "--seed",
        "9",
        "--out",
        s(&ours),
    ]));
    let theirs = dir.path().join("theirs.npz");
    let code = format!(
        "import numpy as np\nd = np.load('{}')\nnp.savez('{}', images=d['images'], p1=d['p1'].astype(np.float32), p2=d['p2'].astype(np.float32), p3=d['p3'].astype(np.float32), p4=d['p4'].astype(np.float32), trajectory_time=d['trajectory_time'])\n",
        s(&ours),
        s(&theirs)
    );
    let out = Command::new(python()).args(["-c", &code]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let run = dir.path().join("run");
    let text = ok(&scr(&[
        "train",
        "--preset",
        "koopman@tiny",
        "--data",
        s(&theirs),
        "--out",
        s(&run),
    ]));
    assert!(text.contains("multi-step image MSE"), "{text}");
    assert!(run.join("model.scrmodel").exists());
}
