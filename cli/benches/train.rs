//! One VON training step (batch 32, horizon 10, every loss term, AdamW, clipping), burn
//! `flex` against the same step in PyTorch on this CPU (`bench/torch_train.py`, same weights
//! and batch, run from the venv named by `SCR_BENCH_PYTHON`). The first-step loss terms of
//! both are printed side by side as a check that the two compute the same thing.
//!
//! `SCR_BENCH_PYTHON=/path/to/venv/bin/python cargo bench -p scr-cli --bench train`

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use burn::prelude::*;
use scr_core::data::NpzWriter;
use scr_core::model::{LatentModel, ModelConfig, RandomInit, Recorder};
use scr_core::train::loss::{Noise, losses};
use scr_core::train::{Dataset, LossValues, TrainConfig, Trainer};
use scr_core::twin::TwinConfig;
use scr_core::twin::recorder::{RecordSpec, RecordingKind, record};

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("f32")
}

/// Median wall time of steps 3-7 of a fresh trainer (the first two warm the allocator).
fn median_step(cfg: TrainConfig, model_cfg: &ModelConfig, data: &Dataset, start: usize, ad: &Device) -> f64 {
    let mut trainer = Trainer::new(cfg, model_cfg.clone(), ad).expect("trainer");
    let mut times = Vec::new();
    for i in 0..7 {
        let t = Instant::now();
        trainer.step(data, start + 32 * (i % 3), 0, ad).expect("step");
        if i >= 2 {
            times.push(t.elapsed().as_secs_f64());
        }
    }
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn main() {
    scr_cli::train::keep_freed_memory();
    let seed = 7;
    let spec = RecordSpec::minutes(RecordingKind::Smooth, 0.7, 3).expect("spec");
    let rec = record(&TwinConfig::default(), &spec, &mut |_, _| {}).expect("record");
    let (mut cfg, model_cfg) = TrainConfig::preset("von@cpu").expect("preset");
    cfg.horizon_schedule = vec![[0, 10]];
    cfg.warmup_epochs = 0;
    cfg.seed = seed;
    let data = Dataset::new(&rec, &model_cfg, "twin").expect("data");
    let ad = Device::flex().autodiff();
    let trainer = Trainer::new(cfg.clone(), model_cfg.clone(), &ad).expect("trainer");
    let start = 400;
    // First-step losses without noise, on the plain device.
    let plain = Device::flex();
    let model = trainer.inference_model(&plain).expect("model");
    let batch = data.batch(start, 32, 1, &plain);
    let rest = data.batch(0, 32, 1, &plain);
    let noise = Noise {
        eps: Tensor::zeros([32, 10], &plain),
        gumbel: None,
    };
    let ours_first = losses(&model, &batch, Some(&rest), 10, &cfg.weights, noise).values();
    // One graph on one thread (as before the lanes), then the preset's lanes.
    let lanes = cfg.lanes;
    let mut one = cfg.clone();
    one.lanes = 1;
    let one_lane = median_step(one, &model_cfg, &data, start, &ad);
    let ours = median_step(cfg.clone(), &model_cfg, &data, start, &ad);
    println!(
        "VON training step (batch 32, H = 10, all losses, AdamW): burn flex {ours:.3} s on {lanes} lanes, {one_lane:.3} s on one graph (median of 5 each; {:.2}x)",
        one_lane / ours
    );
    let Ok(python) = std::env::var("SCR_BENCH_PYTHON") else {
        println!("(set SCR_BENCH_PYTHON to a Python with torch and numpy for the PyTorch baseline)");
        return;
    };
    // The same weights (same seed through a recorder) and the same batch for PyTorch.
    let mut src = Recorder::new(RandomInit::new(seed));
    let _ = LatentModel::from_source(ModelConfig::preset("von").expect("preset"), &mut src, &plain).expect("model");
    let dir = tempfile::tempdir().expect("temp dir");
    let mut w = NpzWriter::new();
    for (name, shape, data) in &src.taken {
        w.add(name, shape, data).expect("npz");
    }
    std::fs::write(dir.path().join("weights.npz"), w.finish().expect("npz")).expect("write");
    let mut w = NpzWriter::new();
    w.add("images", &[32, 1, 32, 32], &to_vec(batch.images)).expect("npz");
    w.add("images_dot", &[32, 1, 32, 32], &to_vec(batch.images_dot))
        .expect("npz");
    w.add("inputs", &[32, 4], &to_vec(batch.inputs)).expect("npz");
    w.add("rest_images", &[32, 1, 32, 32], &to_vec(rest.images))
        .expect("npz");
    w.add("rest_inputs", &[32, 4], &to_vec(rest.inputs)).expect("npz");
    std::fs::write(dir.path().join("batch.npz"), w.finish().expect("npz")).expect("write");
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../bench/torch_train.py");
    let run = Command::new(&python)
        .arg(&script)
        .arg(dir.path().join("weights.npz"))
        .arg(dir.path().join("batch.npz"))
        .current_dir(script.parent().expect("bench dir"))
        .output()
        .expect("run the PyTorch baseline");
    assert!(
        run.status.success(),
        "PyTorch baseline failed: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    let json: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&run.stdout).trim()).expect("baseline JSON");
    let theirs = json["step_s"].as_f64().expect("step_s");
    // Optionally keep the inputs and PyTorch's losses as a test fixture (core/tests/training.rs).
    if let Ok(fixture) = std::env::var("SCR_WRITE_LOSS_FIXTURE") {
        let fixture = PathBuf::from(fixture);
        std::fs::create_dir_all(&fixture).expect("fixture dir");
        for f in ["weights.npz", "batch.npz"] {
            std::fs::copy(dir.path().join(f), fixture.join(f)).expect("copy fixture");
        }
        let expected = serde_json::json!({
            "about": "PyTorch (bench/torch_train.py) loss terms of the VON on this batch, eps = 0, horizon 10",
            "names": LossValues::NAMES,
            "losses": json["first_losses"],
            "torch": json["torch"],
        });
        std::fs::write(
            fixture.join("expected.json"),
            serde_json::to_string_pretty(&expected).expect("json"),
        )
        .expect("write");
        println!("wrote the loss fixture to {}", fixture.display());
    }
    let first: Vec<f64> = json["first_losses"]
        .as_array()
        .expect("losses")
        .iter()
        .map(|v| v.as_f64().unwrap_or(f64::NAN))
        .collect();
    println!("first-step losses (no sampling noise), ours vs PyTorch:");
    for (name, (a, b)) in LossValues::NAMES.iter().zip(ours_first.to_array().iter().zip(&first)) {
        println!(
            "  {name:<17} {a:12.6e} {b:12.6e}  rel diff {:.1e}",
            (a - b).abs() / b.abs().max(1e-12)
        );
    }
    println!(
        "PyTorch {} ({} threads): {theirs:.3} s per step; ours {ours:.3} s ({lanes} lanes), {one_lane:.3} s (one graph); ratio (PyTorch / ours) {:.2}x ({:.2}x on one graph)",
        json["torch"],
        json["threads"],
        theirs / ours,
        theirs / one_lane
    );
}
