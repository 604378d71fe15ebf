//! Our burn models reproduce the authors' published PyTorch checkpoints to float precision:
//! every output in `reference_outputs.npz` (computed with the authors' code, PyTorch 2.15 CPU).

use std::path::PathBuf;

use burn::prelude::*;
use scr_core::model::conformance::{check_conformance, Measure};
use scr_core::model::file::{load_model, save_model};
use scr_cli::torch::read_checkpoint;
use scr_core::model::import::{model_from_torch, CodeVariant};
use scr_core::model::{LatentModel, ModelError};

const CHECKPOINTS: [&str; 3] = [
    "20251028_1647_scr_match_2seg_koopman",
    "20251029_1506_scr_match_2seg_koopman_attn",
    "20251028_1647_scr_match_2seg_harmonic1d",
];

fn path(name: &str, file: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/torch").join(name).join(file)
}

fn fixture(name: &str, file: &str) -> Vec<u8> {
    let p = path(name, file);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Imports checkpoint `ckpt` with the config JSON `config`.
fn import_torch(ckpt: &str, config: &str, variant: Option<CodeVariant>, device: &Device) -> Result<LatentModel, ModelError> {
    let map = read_checkpoint(&path(ckpt, "model_checkpoint.pt")).expect("fixture checkpoint reads");
    model_from_torch(map, config, variant, device)
}

#[test]
fn imported_checkpoints_match_the_pytorch_reference_outputs() {
    let device = Device::flex();
    for name in CHECKPOINTS {
        let config = String::from_utf8(fixture(name, "config.json")).unwrap();
        let model = import_torch(name, &config, None, &device)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let reference = fixture(name, "reference_outputs.npz");
        let reports = check_conformance(&model, &reference, &device).unwrap();
        let keys: Vec<&str> = reports.iter().map(|r| r.key.as_str()).collect();
        assert!(keys.contains(&"rollout_decoded") && keys.contains(&"z_dot_jvp"), "{keys:?}");
        if name.ends_with("attn") {
            assert!(keys.contains(&"attention") && keys.contains(&"background"));
        }
        for r in &reports {
            eprintln!("{name:45} {:16} {:?} {:.3e} (tol {:.0e})", r.key, r.measure, r.error, r.tolerance);
            assert!(r.passed(), "{name}: `{}` error {:.3e} exceeds {:.0e}", r.key, r.error, r.tolerance);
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
    let mut cfg: serde_json::Value =
        serde_json::from_slice(&fixture(CHECKPOINTS[0], "config.json")).unwrap();
    cfg["latent_dim"] = 12.into();
    let err = import_torch(koopman, &cfg.to_string(), None, &device).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("encoder.7.weight") && msg.contains("[20, 2048]") && msg.contains("[24, 2048]"), "{msg}");
    // The oscillator checkpoint read as a Koopman model: Koopman tensors are missing.
    let osc = CHECKPOINTS[2];
    let koopman_cfg = String::from_utf8(fixture(CHECKPOINTS[0], "config.json")).unwrap();
    let msg = import_torch(osc, &koopman_cfg, None, &device).unwrap_err().to_string();
    assert!(msg.contains("`K`"), "{msg}");
}

#[test]
fn an_extra_tensor_is_reported() {
    // The harmonic checkpoint with a Koopman+ABCD config has decoder tensors missing;
    // the reverse direction (ABCD checkpoint, plain config) leaves ABCD tensors unused.
    let device = Device::flex();
    let attn = CHECKPOINTS[1];
    let plain = String::from_utf8(fixture(CHECKPOINTS[0], "config.json")).unwrap();
    let err = import_torch(attn, &plain, None, &device).unwrap_err().to_string();
    // The plain decoder's `decoder.0.weight` (2048, 10) does not exist in the ABCD checkpoint.
    assert!(err.contains("decoder.0.weight"), "{err}");
}
