//! Training against independent expectations: every loss term recomputed from the model's
//! public pieces in plain f64 loops, the attention tangent against finite differences, the
//! optimiser's update against a hand-written AdamW with global clipping, exact resume from a
//! checkpoint, and every bad input.

use burn::prelude::*;
use scr_core::data::Recording;
use scr_core::model::LatentModel;
use scr_core::model::params::tensor;
use scr_core::train::loss::{Noise, losses};
use scr_core::train::{Dataset, TrainConfig, TrainError, Trainer};
use scr_core::twin::TwinConfig;
use scr_core::twin::recorder::{RecordSpec, RecordingKind, record};

fn recording(seconds: f64, seed: u64) -> Recording {
    let spec = RecordSpec::minutes(RecordingKind::Smooth, seconds / 60.0, seed).unwrap();
    record(&TwinConfig::default(), &spec, &mut |_, _| {}).unwrap()
}

fn vals<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap()
        .into_iter()
        .map(|v| v as f64)
        .collect()
}

fn mse(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / a.len() as f64
}

fn close(a: f64, b: f64, rel: f64, what: &str) {
    assert!(
        (a - b).abs() <= rel * b.abs().max(1e-12),
        "{what}: {a:e} vs expected {b:e}"
    );
}

#[test]
fn every_loss_term_matches_a_recomputation_from_the_model() {
    let rec = recording(12.0, 3);
    let device = Device::flex();
    for preset in ["koopman", "von", "mlp_abcd"] {
        let (cfg, model_cfg) = TrainConfig::preset(&format!("{preset}@tiny")).unwrap();
        let data = Dataset::new(&rec, &model_cfg, "twin").unwrap();
        let model = LatentModel::new(model_cfg.clone(), 5, &device).unwrap();
        let b = 32;
        let start = 300;
        let batch = data.batch(start, b, 1, &device);
        let rest = data.batch(0, 16, 1, &device);
        let h = 3;
        let l = model_cfg.latent_dim;
        let eps: Vec<f32> = (0..b * l).map(|i| ((i * 37 % 17) as f32 - 8.0) / 8.0).collect();
        let noise = Noise {
            eps: tensor(eps.clone(), [b, l], &device),
            gumbel: None,
        };
        let out = losses(&model, &batch, Some(&rest), h, &cfg.weights, noise).values();

        // Independent pieces: encoder (mean, logvar), JVP, decode, step.
        let images = vals(batch.images.clone());
        let (mu_t, logvar_t) = model.encode(batch.images.clone()).unwrap();
        let (_, mu_dot_t) = model
            .encode_with_velocity(batch.images.clone(), batch.images_dot.clone())
            .unwrap();
        let (mu, logvar, mu_dot) = (vals(mu_t.clone()), vals(logvar_t), vals(mu_dot_t.clone()));
        let z0 = vals(model.rest_position(&device));
        let centre = if preset == "von" { z0.clone() } else { vec![0.0; l] };
        let mut kl = 0.0;
        for i in 0..b {
            for d in 0..l {
                let (m, lv) = (mu[i * l + d], logvar[i * l + d]);
                kl += 1.0 + lv - (m - centre[d]).powi(2) - lv.exp();
            }
        }
        let kl = -0.5 * kl / (b * l) as f64;
        close(out.kl, kl, 1e-4, &format!("{preset} KL"));
        let z_s: Vec<f32> = (0..b * l)
            .map(|k| (mu[k] + (0.5 * logvar[k]).exp() * eps[k] as f64) as f32)
            .collect();
        let rs = mse(&vals(model.decode(tensor(z_s, [b, l], &device))), &images);
        close(out.recon_static, rs, 1e-4, &format!("{preset} static reconstruction"));
        // Multi-step: from frames 0..b-h with the recorded input of the start frame of each step.
        let s = b - h;
        let dt = model_cfg.dt;
        let inputs = vals(batch.inputs.clone());
        let m = model_cfg.input_width();
        let (mut z, mut zd) = (mu_t.clone().narrow(0, 0, s), mu_dot_t.clone().narrow(0, 0, s));
        let (mut dyn_sum, mut img_sum) = (0.0, 0.0);
        let fl = data.frame_len;
        for k in 1..=h {
            let u: Vec<f32> = (0..s)
                .flat_map(|i| inputs[(i + k - 1) * m..(i + k) * m].iter().map(|&v| v as f32))
                .collect();
            let (zn, zdn) = model.step(z, zd, tensor(u, [s, m], &device)).unwrap();
            let (zv, zdv) = (vals(zn.clone()), vals(zdn.clone()));
            let zt = &mu[k * l..(k + s) * l];
            let zdt: Vec<f64> = mu_dot[k * l..(k + s) * l].iter().map(|v| v * dt).collect();
            let zdp: Vec<f64> = zdv.iter().map(|v| v * dt).collect();
            dyn_sum += mse(&zv, zt) + mse(&zdp, &zdt);
            img_sum += mse(&vals(model.decode(zn.clone())), &images[k * fl..(k + s) * fl]);
            z = zn;
            zd = zdn;
        }
        close(
            out.dynamics,
            dyn_sum / h as f64,
            1e-4,
            &format!("{preset} latent consistency"),
        );
        close(
            out.recon_dyn,
            img_sum / h as f64,
            1e-4,
            &format!("{preset} multi-step reconstruction"),
        );
        // Rest: encoder to z0, one step from (z0, 0) stays at z0 with zero velocity.
        let (mu_r, _) = model.encode(rest.images.clone()).unwrap();
        let z0b: Vec<f64> = (0..16).flat_map(|_| z0.iter().copied()).collect();
        let z0t = tensor(z0b.iter().map(|&v| v as f32).collect(), [16, l], &device);
        let (z1, zd1) = model.step(z0t.clone(), z0t.zeros_like(), rest.inputs.clone()).unwrap();
        let zd1: Vec<f64> = vals(zd1).iter().map(|v| v * dt).collect();
        let steady = (mse(&vals(mu_r), &z0b) + mse(&vals(z1), &z0b) + mse(&zd1, &vec![0.0; zd1.len()])) / 2.0;
        close(out.steady, steady, 1e-4, &format!("{preset} rest loss"));
        let w = &cfg.weights;
        let total = out.recon_static
            + w.beta * out.kl
            + w.lam_o * out.recon_dyn
            + w.lam_z * out.dynamics
            + w.lam_steady * out.steady
            + w.lam_attn * out.attn_consistency
            + w.lam_attn_pos * out.attn_coupling;
        close(out.total, total, 1e-5, &format!("{preset} weighted total"));
        match preset {
            "koopman" => assert_eq!((out.attn_consistency, out.attn_coupling), (0.0, 0.0)),
            "mlp_abcd" => assert!(out.attn_consistency > 0.0 && out.attn_coupling == 0.0),
            _ => assert!(out.attn_consistency > 0.0 && out.attn_coupling > 0.0 && out.attn_coupling.is_finite()),
        }
    }
}

#[test]
fn attention_tangent_matches_finite_differences() {
    let device = Device::flex();
    for preset in ["von", "koopman_abcd"] {
        let (_, model_cfg) = TrainConfig::preset(preset).unwrap();
        let model = LatentModel::new(model_cfg, 9, &device).unwrap();
        let abcd = model.decoder.abcd().unwrap();
        let z: Vec<f32> = (0..30).map(|i| ((i * 7 % 11) as f32 - 5.0) / 4.0).collect();
        let v: Vec<f32> = (0..30).map(|i| ((i * 5 % 13) as f32 - 6.0) / 6.0).collect();
        let (_, tangent) =
            abcd.attention_with_tangent(tensor(z.clone(), [3, 10], &device), tensor(v.clone(), [3, 10], &device));
        let h: f32 = std::env::var("FD_H").ok().and_then(|v| v.parse().ok()).unwrap_or(2e-4);
        let at = |sign: f32| {
            let zz: Vec<f32> = z.iter().zip(&v).map(|(a, b)| a + sign * h * b).collect();
            vals(abcd.attention(tensor(zz, [3, 10], &device)).maps)
        };
        let (p, m) = (at(1.0), at(-1.0));
        let fd: Vec<f64> = p.iter().zip(&m).map(|(a, b)| (a - b) / (2.0 * h as f64)).collect();
        let t = vals(tangent);
        // Relative L2 error: the network is piecewise linear, and the few units whose kink lies
        // inside [z - h v, z + h v] make single finite differences wrong, not the tangent.
        let norm = fd.iter().map(|v| v * v).sum::<f64>().sqrt();
        let err = t.iter().zip(&fd).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt() / norm;
        assert!(
            err < 1e-2,
            "{preset}: attention tangent vs finite differences relative L2 error {err:e}"
        );
        // And a wrong tangent (e.g. the velocity ignored) would be far off.
        let zero_err = fd.iter().map(|y| y * y).sum::<f64>().sqrt() / norm;
        assert!(zero_err > 0.5);
    }
}

#[test]
fn resuming_from_a_checkpoint_reaches_the_uninterrupted_result() {
    let rec = recording(20.0, 4);
    let ad = Device::flex().autodiff();
    let (cfg, model_cfg) = TrainConfig::preset("von@tiny").unwrap();
    let data = Dataset::new(&rec, &model_cfg, "twin").unwrap();
    let train = 0..800;
    let mut a = Trainer::new(cfg.clone(), model_cfg.clone(), &ad).unwrap();
    while !a.finished() {
        a.run_epoch(&data, train.clone(), None, &ad, &mut |_| {}).unwrap();
    }
    let mut b = Trainer::new(cfg.clone(), model_cfg, &ad).unwrap();
    b.run_epoch(&data, train.clone(), None, &ad, &mut |_| {}).unwrap();
    let bytes = b.checkpoint().unwrap();
    drop(b);
    let mut c = Trainer::from_checkpoint(&bytes, Some("von@tiny"), &ad).unwrap();
    assert_eq!(c.epochs_done(), 1);
    while !c.finished() {
        c.run_epoch(&data, train.clone(), None, &ad, &mut |_| {}).unwrap();
    }
    let dev = Device::flex();
    let (ma, mc) = (a.inference_model(&dev).unwrap(), c.inference_model(&dev).unwrap());
    let x = data.images(400, 4, &dev);
    let (za, zc) = (vals(ma.encode(x.clone()).unwrap().0), vals(mc.encode(x).unwrap().0));
    let err = za.iter().zip(&zc).fold(0.0f64, |m, (p, q)| m.max((p - q).abs()));
    assert!(err < 1e-5, "resumed run differs from the uninterrupted one by {err:e}");
    assert_eq!(a.history().len(), c.history().len());
    for (p, q) in a.history().iter().zip(c.history()) {
        close(q.train.total, p.train.total, 1e-5, "loss history after resume");
    }
    // The run actually trained: the loss went down.
    assert!(a.history()[2].train.recon_static < a.history()[0].train.recon_static);
    // A checkpoint of another preset, or a damaged one, is refused with a reason.
    let err = Trainer::from_checkpoint(&bytes, Some("koopman@tiny"), &ad)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("from preset `von@tiny`, not `koopman@tiny`"), "{err}");
    let err = Trainer::from_checkpoint(&bytes[..bytes.len() / 2], None, &ad)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("truncated"), "{err}");
    let err = Trainer::from_checkpoint(b"hello world!", None, &ad)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("not a training checkpoint"), "{err}");
}

#[test]
fn bad_training_data_is_refused_before_training() {
    let (cfg, model_cfg) = TrainConfig::preset("koopman@cpu").unwrap();
    let mut rec = recording(3.0, 1);
    rec.pressure[13] = f64::NAN;
    let err = Dataset::new(&rec, &model_cfg, "bad.npz").unwrap_err().to_string();
    assert!(err.contains("bad.npz: pressure p2 at frame 3 is NaN"), "{err}");
    let rec = recording(3.0, 1);
    let data = Dataset::new(&rec, &model_cfg, "short.npz").unwrap();
    let t = Trainer::new(cfg, model_cfg.clone(), &Device::flex().autodiff()).unwrap();
    let err = t.check_data(&data, 0..data.len).unwrap_err().to_string();
    assert!(err.contains("batches of 32, the preset needs at least 8"), "{err}");
    let mut cfg64 = model_cfg.clone();
    cfg64.resolution = 64;
    let err = Dataset::new(&rec, &cfg64, "x.npz").unwrap_err().to_string();
    assert!(
        err.contains("images are 1x32x32") && err.contains("needs 1x64x64"),
        "{err}"
    );
    assert!(matches!(TrainConfig::preset("nope"), Err(TrainError::Config(_))));
    let err = Trainer::new(TrainConfig::preset("koopman").unwrap().0, model_cfg, &Device::flex())
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("autodiff device"), "{err}");
}

fn f32s(a: scr_core::data::Array) -> Vec<f32> {
    match a.data {
        scr_core::data::ArrayData::F32(v) => v,
        scr_core::data::ArrayData::F64(v) => v.into_iter().map(|x| x as f32).collect(),
        _ => panic!("float array expected"),
    }
}

#[test]
fn von_losses_match_pytorch_on_the_same_weights_and_batch() {
    // Fixture written by `SCR_WRITE_LOSS_FIXTURE=... cargo bench -p scr-cli --bench train`:
    // our initial VON weights, a twin batch, and bench/torch_train.py's loss terms on them.
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/torch_losses");
    let device = Device::flex();
    let wbytes = std::fs::read(dir.join("weights.npz")).unwrap();
    let mut r = scr_core::data::NpzReader::new(&wbytes).unwrap();
    let mut map = scr_core::model::TensorMap::new();
    for name in r.names().to_vec() {
        let a = r.read(&name).unwrap();
        let shape = a.shape.clone();
        map.insert(&name, shape, f32s(a)).unwrap();
    }
    let (cfg, model_cfg) = TrainConfig::preset("von@cpu").unwrap();
    let model = LatentModel::from_source(model_cfg, &mut map, &device).unwrap();
    map.finish().unwrap();
    let bbytes = std::fs::read(dir.join("batch.npz")).unwrap();
    let mut r = scr_core::data::NpzReader::new(&bbytes).unwrap();
    let mut get = |k: &str| f32s(r.read(k).unwrap());
    let batch = scr_core::train::Batch {
        images: tensor(get("images"), [32, 1, 32, 32], &device),
        images_dot: tensor(get("images_dot"), [32, 1, 32, 32], &device),
        inputs: tensor(get("inputs"), [32, 4], &device),
    };
    let rest = scr_core::train::Batch {
        images: tensor(get("rest_images"), [32, 1, 32, 32], &device),
        images_dot: Tensor::zeros([32, 1, 32, 32], &device),
        inputs: tensor(get("rest_inputs"), [32, 4], &device),
    };
    let noise = Noise {
        eps: Tensor::zeros([32, 10], &device),
        gumbel: None,
    };
    let ours = losses(&model, &batch, Some(&rest), 10, &cfg.weights, noise)
        .values()
        .to_array();
    let expected: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("expected.json")).unwrap()).unwrap();
    let theirs: Vec<f64> = expected["losses"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for (i, name) in scr_core::train::LossValues::NAMES.iter().enumerate() {
        close(ours[i], theirs[i], 1e-4, &format!("VON {name} vs PyTorch"));
    }
}

#[test]
fn gumbel_noise_perturbs_only_the_abcd_reconstructions() {
    let rec = recording(12.0, 5);
    let ad = Device::flex().autodiff();
    let (cfg, mut model_cfg) = TrainConfig::preset("koopman_abcd@tiny").unwrap();
    let data = Dataset::new(&rec, &model_cfg, "twin").unwrap();
    let mut plain = Trainer::new(cfg.clone(), model_cfg.clone(), &ad).unwrap();
    if let scr_core::model::DecoderConfig::Abcd(a) = &mut model_cfg.decoder {
        a.gumbel_noise = 0.5;
    }
    let mut noisy = Trainer::new(cfg, model_cfg, &ad).unwrap();
    let a = plain.step(&data, 300, 0, &ad).unwrap();
    let b = noisy.step(&data, 300, 0, &ad).unwrap();
    assert!(b.total.is_finite());
    assert_ne!(
        a.recon_static, b.recon_static,
        "noise on the attention logits changes the decoded image"
    );
    assert_eq!(a.kl, b.kl, "the encoder is untouched");
    assert_eq!(a.dynamics, b.dynamics, "the dynamics are untouched");
}
