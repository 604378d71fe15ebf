//! Model speed in any runtime, including wasm: VON decode (batch 1 and 32), encoder (batch 1
//! and 32), and all six shipped model types stepping and decoding one frame together (the
//! live simulator's work per 50 Hz tick). Built for `wasm32-wasip1` and run in Node.js by
//! `bench/wasm.sh`; natively with `cargo run --release -p scr-core --example model_speed`.

use std::time::Instant;

use burn::prelude::*;
use scr_core::control::{ControlSettings, FlatDynamics, LatentTarget, PlanRequest, make_plan};
use scr_core::model::{LatentModel, ModelConfig};

#[path = "../../bench/timed.rs"]
mod timed;
use timed::timed;

fn main() {
    let device = Device::flex();
    let von = LatentModel::new(ModelConfig::preset("von").expect("preset"), 7, &device).expect("model");
    let x: Tensor<4> = Tensor::full([32, 1, 32, 32], 0.3, &device);
    let z = von.encode(x.clone()).expect("encode").0;
    let (x1, z1) = (x.clone().narrow(0, 0, 1), z.clone().narrow(0, 0, 1));
    let rows = [
        (
            "VON decode, batch 1",
            timed(|| drop(von.decode(z1.clone()).into_data())),
        ),
        (
            "VON decode, batch 32",
            timed(|| drop(von.decode(z.clone()).into_data())),
        ),
        (
            "encoder, batch 1",
            timed(|| drop(von.encode(x1.clone()).expect("encode").0.into_data())),
        ),
        (
            "encoder, batch 32",
            timed(|| drop(von.encode(x.clone()).expect("encode").0.into_data())),
        ),
    ];
    for (name, ms) in rows {
        println!("{name:<40} {ms:8.3} ms");
    }
    let six: Vec<LatentModel> = ["koopman", "koopman_abcd", "mlp", "mlp_abcd", "oscillator", "von"]
        .iter()
        .map(|p| LatentModel::new(ModelConfig::preset(p).expect("preset"), 1, &device).expect("model"))
        .collect();
    let u: Tensor<2> = Tensor::full([1, 4], 0.4, &device);
    let tick = timed(|| {
        for m in &six {
            let (zn, _) = m.step(z1.clone(), z1.clone().zeros_like(), u.clone()).expect("step");
            drop(m.decode(zn).into_data());
        }
    });
    println!(
        "{:<40} {tick:8.3} ms  ({:.0} Hz possible; real time needs 50 Hz)",
        "six models: step + decode one frame",
        1e3 / tick
    );
    // Planning: the `long` preset (T = 1000, 22 waypoints, 200 iterations).
    for preset in ["koopman", "von"] {
        let model = LatentModel::new(ModelConfig::preset(preset).expect("preset"), 3, &device).expect("model");
        let dynamics = FlatDynamics::<f32>::from_model(&model).expect("export");
        let request = PlanRequest {
            settings: ControlSettings::preset("long").expect("preset"),
            targets: (0..20)
                .map(|k| LatentTarget {
                    z: (0..10).map(|i| 0.3 * ((k * 10 + i) as f32 * 0.37).sin()).collect(),
                    z_dot: vec![0.0; 10],
                })
                .collect(),
            rest: LatentTarget {
                z: vec![0.0; 10],
                z_dot: vec![0.0; 10],
            },
            rest_pressure: vec![0.001; 4],
            latent_std: 0.2,
            model: preset.into(),
            rig_max_pressure: 2.0,
            rig_max_step_change: None,
            actuator: None,
        };
        let t = Instant::now();
        let plan = make_plan(&dynamics, &request, &mut |_, _| true).expect("plan");
        println!(
            "{:<40} {:8.3} s  (T = {}, 200 iterations)",
            format!("plan `long`, {preset}"),
            t.elapsed().as_secs_f64(),
            plan.pressures.len()
        );
    }
}
