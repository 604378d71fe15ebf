//! Times training steps of a preset on a recording: `cargo run --release -p scr-core
//! --features parallel --example train_step -- data/twin_smooth.npz von 10 [steps] [lanes]`
//! (lanes: autodiff graphs per step, default the preset's).
use std::time::Instant;

use burn::prelude::*;
use scr_core::data::Recording;
use scr_core::train::{Dataset, TrainConfig, Trainer};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let bytes = std::fs::read(&args[1]).expect("recording");
    let rec = Recording::from_npz(&bytes).expect("npz");
    let (mut cfg, model_cfg) = TrainConfig::preset(&format!("{}@cpu", args[2])).expect("preset");
    let h: usize = args[3].parse().expect("horizon");
    let steps: usize = args.get(4).map_or(5, |s| s.parse().expect("steps"));
    cfg.horizon_schedule = vec![[0, h]];
    if let Some(l) = args.get(5) {
        cfg.lanes = l.parse().expect("lanes");
    }
    let data = Dataset::new(&rec, &model_cfg, &args[1]).expect("data");
    let device = Device::flex().autodiff();
    let mut t = Trainer::new(cfg, model_cfg, &device).expect("trainer");
    for i in 0..steps {
        let t0 = Instant::now();
        let v = t.step(&data, 300 + 32 * i, 0, &device).expect("step");
        println!(
            "step {i}: {:.3} s  loss {:.5} {:?}",
            t0.elapsed().as_secs_f64(),
            v.total,
            v
        );
    }
}
