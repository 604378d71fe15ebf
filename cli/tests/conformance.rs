//! Our burn models reproduce the authors' published PyTorch checkpoints to float precision:
//! every output in `reference_outputs.npz` (computed with the authors' code, PyTorch 2.15 CPU).

use std::path::PathBuf;

use burn::prelude::*;
use scr_cli::torch::read_checkpoint;
use scr_core::model::conformance::{Measure, check_conformance};
use scr_core::model::file::{load_model, save_model};
use scr_core::model::import::{CodeVariant, model_from_torch};
use scr_core::model::{LatentModel, ModelError};

const CHECKPOINTS: [&str; 3] = [
    "20251028_1647_scr_match_2seg_koopman",
    "20251029_1506_scr_match_2seg_koopman_attn",
    "20251028_1647_scr_match_2seg_harmonic1d",
];

fn path(name: &str, file: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/torch")
        .join(name)
        .join(file)
}

fn fixture(name: &str, file: &str) -> Vec<u8> {
    let p = path(name, file);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Imports checkpoint `ckpt` with the config JSON `config`.
fn import_torch(
    ckpt: &str,
    config: &str,
    variant: Option<CodeVariant>,
    device: &Device,
) -> Result<LatentModel, ModelError> {
    let map = read_checkpoint(&path(ckpt, "model_checkpoint.pt")).expect("fixture checkpoint reads");
    model_from_torch(map, config, variant, device)
}

#[test]
fn imported_checkpoints_match_the_pytorch_reference_outputs() {
    let device = Device::flex();
    for name in CHECKPOINTS {
        let config = String::from_utf8(fixture(name, "config.json")).unwrap();
        let model = import_torch(name, &config, None, &device).unwrap_or_else(|e| panic!("{name}: {e}"));
        let reference = fixture(name, "reference_outputs.npz");
        let reports = check_conformance(&model, &reference, &device).unwrap();
        let keys: Vec<&str> = reports.iter().map(|r| r.key.as_str()).collect();
        assert!(
            keys.contains(&"rollout_decoded") && keys.contains(&"z_dot_jvp"),
            "{keys:?}"
        );
        if name.ends_with("attn") {
            assert!(keys.contains(&"attention") && keys.contains(&"background"));
        }
        for r in &reports {
            eprintln!(
                "{name:45} {:16} {:?} {:.3e} (tol {:.0e})",
                r.key, r.measure, r.error, r.tolerance
            );
            assert!(
                r.passed(),
                "{name}: `{}` error {:.3e} exceeds {:.0e}",
                r.key,
                r.error,
                r.tolerance
            );
            if r.measure == Measure::Absolute {
                assert!(r.tolerance <= 1e-5);
            }
        }
        // Saved and reloaded, the model is the same model.
        let bytes = save_model(&model).unwrap();
        let reloaded = load_model(&bytes, &device).unwrap();
        assert_eq!(reloaded.config(), model.config());
        let again = check_conformance(&reloaded, &reference, &device).unwrap();
        assert_eq!(again, reports, "{name}: reloaded model differs");
    }
}

#[test]
fn a_wrong_checkpoint_names_the_tensor_and_both_shapes() {
    let device = Device::flex();
    let koopman = CHECKPOINTS[0];
    // The Koopman checkpoint with the ABCD config: decoder tensors are missing or extra.
    let attn_config = String::from_utf8(fixture(CHECKPOINTS[1], "config.json")).unwrap();
    let err = import_torch(koopman, &attn_config, None, &device).unwrap_err();
    assert!(matches!(err, ModelError::MissingTensor { .. }), "{err}");
    assert!(err.to_string().contains("decoder.attention_net.0.weight"), "{err}");
    // A config with another latent size: the first tensor that differs is named with both shapes.
    let mut cfg: serde_json::Value = serde_json::from_slice(&fixture(CHECKPOINTS[0], "config.json")).unwrap();
    cfg["latent_dim"] = 12.into();
    let err = import_torch(koopman, &cfg.to_string(), None, &device).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("encoder.7.weight") && msg.contains("[20, 2048]") && msg.contains("[24, 2048]"),
        "{msg}"
    );
    // The oscillator checkpoint read as a Koopman model: Koopman tensors are missing.
    let osc = CHECKPOINTS[2];
    let koopman_cfg = String::from_utf8(fixture(CHECKPOINTS[0], "config.json")).unwrap();
    let msg = import_torch(osc, &koopman_cfg, None, &device).unwrap_err().to_string();
    assert!(msg.contains("`K`"), "{msg}");
}

#[test]
fn an_extra_tensor_is_reported_with_its_shape() {
    let device = Device::flex();
    let mut map = read_checkpoint(&path(CHECKPOINTS[0], "model_checkpoint.pt")).unwrap();
    map.insert("decoder.surplus.weight", vec![3, 2], vec![0.0; 6]).unwrap();
    let config = String::from_utf8(fixture(CHECKPOINTS[0], "config.json")).unwrap();
    let err = model_from_torch(map, &config, None, &device).unwrap_err();
    assert!(matches!(err, ModelError::ExtraTensors { .. }), "{err}");
    assert!(err.to_string().contains("decoder.surplus.weight [3, 2]"), "{err}");
    // A NaN in a checkpoint tensor is caught on read, naming it.
    let mut map = scr_core::model::TensorMap::new();
    let err = map.insert("K", vec![2], vec![1.0, f32::NAN]).unwrap_err();
    assert!(
        err.to_string().contains("`K`") && err.to_string().contains("index 1"),
        "{err}"
    );
}

fn scr(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_scr"))
        .args(args)
        .output()
        .expect("run scr")
}

#[test]
fn cli_import_then_conformance_passes_and_fails_where_it_should() {
    let dir = tempfile::tempdir().unwrap();
    for name in CHECKPOINTS {
        let out = dir.path().join(format!("{name}.scrmodel"));
        let o = scr(&[
            "import-torch",
            "--checkpoint",
            path(name, "model_checkpoint.pt").to_str().unwrap(),
            "--config",
            path(name, "config.json").to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let o = scr(&[
            "conformance",
            "--model",
            out.to_str().unwrap(),
            "--reference",
            path(name, "reference_outputs.npz").to_str().unwrap(),
        ]);
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{stdout}{}", String::from_utf8_lossy(&o.stderr));
        assert!(
            stdout.contains("within tolerance") && stdout.contains("rollout_decoded"),
            "{stdout}"
        );
    }
    // A model checked against another model's reference fails, naming the keys.
    let model = dir.path().join(format!("{}.scrmodel", CHECKPOINTS[0]));
    let o = scr(&[
        "conformance",
        "--model",
        model.to_str().unwrap(),
        "--reference",
        path(CHECKPOINTS[2], "reference_outputs.npz").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("exceed tolerance") && stderr.contains("decoded"),
        "{stderr}"
    );
    // Bad files.
    let junk = dir.path().join("junk.pt");
    std::fs::write(&junk, b"definitely not a checkpoint").unwrap();
    let cfg = path(CHECKPOINTS[0], "config.json");
    let o = scr(&[
        "import-torch",
        "--checkpoint",
        junk.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        "x.scrmodel",
    ]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("cannot read `vae_state_dict`"));
    let o = scr(&[
        "import-torch",
        "--checkpoint",
        "/no/such.pt",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        "x.scrmodel",
    ]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("no such file"));
    let o = scr(&[
        "conformance",
        "--model",
        junk.to_str().unwrap(),
        "--reference",
        path(CHECKPOINTS[0], "reference_outputs.npz").to_str().unwrap(),
    ]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("not an scr model file"));
    assert!(!std::path::Path::new("x.scrmodel").exists());
}
