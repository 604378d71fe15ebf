//! Runs the same model on the CPU (flex) and on wgpu and compares: the device picks the
//! backend at runtime. `cargo run --release -p scr-core --features wgpu --example wgpu_check`
//! (needs a GPU or a software Vulkan such as lavapipe: `apt-get install mesa-vulkan-drivers`).

use std::time::Instant;

use burn::prelude::*;
use scr_core::model::{LatentModel, ModelConfig};

fn main() {
    let cpu = Device::flex();
    let gpu = Device::wgpu(Default::default());
    let cfg = ModelConfig::preset("von").expect("preset");
    let on_cpu = LatentModel::new(cfg.clone(), 5, &cpu).expect("model");
    let on_gpu = LatentModel::new(cfg, 5, &gpu).expect("model");
    let x: Vec<f32> = (0..32 * 1024).map(|i| ((i * 7919) % 1000) as f32 / 1000.0).collect();
    let run = |m: &LatentModel, d: &Device| {
        let t = Tensor::<4>::from_data(burn::tensor::TensorData::new(x.clone(), [32, 1, 32, 32]), d);
        let (mu, _) = m.encode(t).expect("encode");
        let img = m.decode(mu);
        img.into_data().try_to_vec::<f32>().expect("f32")
    };
    let a = run(&on_cpu, &cpu);
    let start = Instant::now();
    let b = run(&on_gpu, &gpu);
    let first = start.elapsed();
    let start = Instant::now();
    let _ = run(&on_gpu, &gpu);
    let diff = a.iter().zip(&b).fold(0.0f32, |m, (p, q)| m.max((p - q).abs()));
    println!(
        "wgpu vs flex, VON encode+decode batch 32: max |diff| {diff:.2e}; wgpu {:?} first call, {:?} second",
        first,
        start.elapsed()
    );
    assert!(diff < 1e-4, "backends disagree");
}
