//! VON decode (batch 1 and 32) and encoder pass, burn `flex` on this CPU against PyTorch on
//! the same CPU with the same weights and inputs (`bench/torch_models.py`, run from a venv
//! named by `SCR_BENCH_PYTHON`; without it only our numbers are printed).
//!
//! `SCR_BENCH_PYTHON=/path/to/venv/bin/python cargo bench -p scr-cli --bench models`

use std::path::PathBuf;
use std::process::Command;

use burn::prelude::*;
use scr_core::data::{ArrayData, NpzReader, NpzWriter};
use scr_core::model::{LatentModel, ModelConfig, RandomInit, Recorder, params::tensor};
use scr_core::twin::{Twin, TwinConfig};

#[path = "../../bench/timed.rs"]
mod timed;
use timed::timed;

fn main() {
    let device = Device::flex();
    let mut rec = Recorder::new(RandomInit::new(7));
    let model =
        LatentModel::from_source(ModelConfig::preset("von").expect("preset"), &mut rec, &device).expect("model");
    // Realistic inputs: 32 twin camera frames of a moving robot.
    let mut twin = Twin::new(TwinConfig::default(), 1).expect("twin");
    let mut images = Vec::new();
    for k in 0..32 {
        twin.command([0.0, 0.5 + 0.3 * (k as f64 * 0.3).sin(), 0.2, 0.6])
            .expect("finite");
        for _ in 0..5 {
            twin.advance();
        }
        images.extend(twin.observe().image.iter().map(|&v| v as f32 / 255.0));
    }
    let x = tensor(images.clone(), [32, 1, 32, 32], &device);
    let x1 = x.clone().narrow(0, 0, 1);
    let z = model.encode(x.clone()).expect("encode").0;
    let z1 = z.clone().narrow(0, 0, 1);
    let sync2 = |t: Tensor<2>| drop(t.into_data());
    let sync4 = |t: Tensor<4>| drop(t.into_data());
    let ours = [
        ("VON decode, batch 1", timed(|| sync4(model.decode(z1.clone())))),
        ("VON decode, batch 32", timed(|| sync4(model.decode(z.clone())))),
        (
            "encoder, batch 1",
            timed(|| sync2(model.encode(x1.clone()).expect("encode").0)),
        ),
        (
            "encoder, batch 32",
            timed(|| sync2(model.encode(x.clone()).expect("encode").0)),
        ),
    ];
    println!(
        "burn 0.22.1 flex (rayon), {} threads available",
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    let Ok(python) = std::env::var("SCR_BENCH_PYTHON") else {
        for (name, ms) in ours {
            println!("{name:<24} ours {ms:8.3} ms");
        }
        println!("(set SCR_BENCH_PYTHON to a Python with torch and numpy for the PyTorch baseline)");
        return;
    };
    let dir = tempfile::tempdir().expect("temp dir");
    let mut w = NpzWriter::new();
    for (name, shape, data) in &rec.taken {
        w.add(name, shape, data).expect("npz");
    }
    std::fs::write(dir.path().join("weights.npz"), w.finish().expect("npz")).expect("write");
    let mut w = NpzWriter::new();
    w.add("images", &[32, 1, 32, 32], &images).expect("npz");
    w.add("z", &[32, 10], &z.clone().into_data().try_to_vec::<f32>().expect("f32"))
        .expect("npz");
    std::fs::write(dir.path().join("inputs.npz"), w.finish().expect("npz")).expect("write");
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../bench/torch_models.py");
    let out = dir.path().join("torch_out.npz");
    let run = Command::new(&python)
        .arg(&script)
        .arg(dir.path().join("weights.npz"))
        .arg(dir.path().join("inputs.npz"))
        .arg(&out)
        .output()
        .expect("run the PyTorch baseline");
    assert!(
        run.status.success(),
        "PyTorch baseline failed: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    let json: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&run.stdout).trim()).expect("baseline JSON");
    // Same weights, same results?
    let bytes = std::fs::read(&out).expect("baseline outputs");
    let mut r = NpzReader::new(&bytes).expect("npz");
    let get = |r: &mut NpzReader, k: &str| match r.read(k).expect("key").data {
        ArrayData::F32(v) => v,
        _ => panic!("float32 expected"),
    };
    let dec_t = get(&mut r, "decoded");
    let enc_t = get(&mut r, "encoded");
    let dec_o = model.decode(z).into_data().try_to_vec::<f32>().expect("f32");
    let (mu, logvar) = model.encode(x).expect("encode");
    let mut enc_o = Vec::new();
    let (mu, logvar) = (
        mu.into_data().try_to_vec::<f32>().expect("f32"),
        logvar.into_data().try_to_vec::<f32>().expect("f32"),
    );
    for i in 0..32 {
        enc_o.extend_from_slice(&mu[i * 10..(i + 1) * 10]);
        enc_o.extend_from_slice(&logvar[i * 10..(i + 1) * 10]);
    }
    let diff = |a: &[f32], b: &[f32]| a.iter().zip(b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    println!(
        "PyTorch {} on the same CPU, {} threads; same weights: max |decoded diff| {:.1e}, max |encoder diff| {:.1e}",
        json["torch"].as_str().unwrap_or("?"),
        json["threads"],
        diff(&dec_o, &dec_t),
        diff(&enc_o, &enc_t)
    );
    println!(
        "{:<24} {:>10} {:>12} {:>10}",
        "", "ours (ms)", "PyTorch (ms)", "speedup"
    );
    for ((name, ms), key) in ours
        .iter()
        .zip(["decode_b1_ms", "decode_b32_ms", "encode_b1_ms", "encode_b32_ms"])
    {
        let t = json[key].as_f64().unwrap_or(f64::NAN);
        println!("{name:<24} {ms:>10.3} {t:>12.3} {:>9.2}x", t / ms);
    }
}
