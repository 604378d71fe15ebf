//! The burn models against independent expectations: finite differences for the encoder
//! JVP, and plain-loop f64 re-implementations of the authors' equations for the VON's
//! 2-D ABCD and every oscillator variant (the published checkpoints cover only 1-D nodes,
//! Rayleigh damping and the explicit integrator). Plus every preset end to end, the model file
//! round trip and every bad input.

use burn::module::Param;
use burn::prelude::*;
use scr_core::model::file::{load_model, read_config, save_model};
use scr_core::model::{
    Activation, DampingParams, DecoderConfig, Dynamics, DynamicsConfig, InputMap, LatentModel, ModelConfig, ModelError,
    PRESETS, params::tensor,
};

fn dev() -> Device {
    Device::flex()
}

fn vals<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn pv<const D: usize>(p: &Param<Tensor<D>>) -> Vec<f64> {
    vals(p.val()).into_iter().map(|v| v as f64).collect()
}

/// Deterministic pseudo-random numbers in [-a, a].
fn noise(n: usize, seed: u64, a: f32) -> Vec<f32> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * a
        })
        .collect()
}

fn max_rel(a: &[f32], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-9);
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((*x as f64 - y).abs())) / scale
}

#[test]
fn encoder_jvp_matches_autodiff_gradients() {
    // Row i of J v is grad(mu_i) . v; burn's reverse-mode autodiff gives the gradients.
    let device = dev().autodiff();
    for preset in ["koopman", "von"] {
        let model = LatentModel::new(ModelConfig::preset(preset).unwrap(), 3, &device).unwrap();
        let x = noise(1024, 1, 0.5).into_iter().map(|v| v + 0.5).collect::<Vec<_>>();
        let v = noise(1024, 2, 1.0);
        let (_, jvp) = model
            .encode_with_velocity(
                tensor(x.clone(), [1, 1, 32, 32], &device),
                tensor(v.clone(), [1, 1, 32, 32], &device),
            )
            .unwrap();
        let jvp = vals(jvp);
        let mut want = Vec::new();
        for i in 0..10 {
            let xt = tensor(x.clone(), [1, 1, 32, 32], &device).require_grad();
            let (mu, _) = model.encode(xt.clone()).unwrap();
            let grads = mu.narrow(1, i, 1).sum().backward();
            let g = vals(xt.grad(&grads).expect("gradient w.r.t. the image"));
            want.push(g.iter().zip(&v).map(|(a, b)| *a as f64 * *b as f64).sum::<f64>());
        }
        let err = max_rel(&jvp, &want);
        assert!(err < 1e-5, "{preset}: JVP vs autodiff relative error {err}");
    }
}

fn leaky(x: f64, s: f64) -> f64 {
    if x > 0.0 { x } else { s * x }
}

/// The authors' ABCD, written out per pixel in f64 from the model's parameters.
fn naive_abcd(model: &LatentModel, z: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let a = model.decoder.abcd().unwrap();
    let DecoderConfig::Abcd(cfg) = &model.config().decoder else {
        unreachable!()
    };
    let l = z.len();
    let maps = l / cfg.dims_per_map;
    let f = cfg.feature_dim;
    let fd = f * cfg.dims_per_map;
    let side = 32;
    let ew = pv(&a.expander_weight);
    let eb = pv(&a.expander_bias);
    let bg = pv(&a.background_features);
    let layers = |net: &Vec<scr_core::model::layers::Pointwise>| -> Vec<(Vec<f64>, Vec<f64>, usize, usize)> {
        net.iter()
            .map(|p| {
                let [o, i] = p.weight.val().dims();
                (pv(&p.weight), pv(&p.bias), o, i)
            })
            .collect()
    };
    let att = layers(&a.attention_net);
    let dec = layers(&a.pixel_decoder);
    let run = |net: &[(Vec<f64>, Vec<f64>, usize, usize)], mut h: Vec<f64>, last_sigmoid: bool| {
        for (k, (w, b, o, i)) in net.iter().enumerate() {
            let mut y = vec![0.0; *o];
            for r in 0..*o {
                y[r] = b[r] + (0..*i).map(|c| w[r * i + c] * h[c]).sum::<f64>();
                y[r] = if k + 1 < net.len() {
                    leaky(y[r], 0.2)
                } else if last_sigmoid {
                    1.0 / (1.0 + (-y[r]).exp())
                } else {
                    y[r]
                };
            }
            h = y;
        }
        h
    };
    let mut image = vec![0.0; side * side];
    let mut attention = vec![0.0; maps * side * side];
    for row in 0..side {
        for col in 0..side {
            let y = -1.0 + 2.0 * row as f64 / 31.0;
            let x = -1.0 + 2.0 * col as f64 / 31.0;
            let mut input = z.to_vec();
            input.extend([y, x]);
            let mut logits = run(&att, input, false);
            logits.push(cfg.background_logit);
            let mx = logits.iter().cloned().fold(f64::MIN, f64::max);
            let e: Vec<f64> = logits.iter().map(|v| (v - mx).exp()).collect();
            let s: f64 = e.iter().sum();
            let w: Vec<f64> = e.iter().map(|v| v / s).collect();
            let mut feat = vec![0.0; fd];
            for n in 0..maps {
                attention[n * side * side + row * side + col] = w[n];
                for d in 0..cfg.dims_per_map {
                    let i = n * cfg.dims_per_map + d;
                    for k in 0..f {
                        feat[d * f + k] += w[n] * (ew[i * f + k] * z[i] + eb[i * f + k]);
                    }
                }
            }
            for k in 0..fd {
                feat[k] += w[maps] * bg[k * side * side + row * side + col];
            }
            feat.extend([y, x]);
            image[row * side + col] = run(&dec, feat, true)[0];
        }
    }
    (image, attention)
}

#[test]
fn abcd_with_2d_nodes_matches_the_per_pixel_definition() {
    let device = dev();
    for preset in ["von", "mlp_abcd"] {
        let model = LatentModel::new(ModelConfig::preset(preset).unwrap(), 11, &device).unwrap();
        let z: Vec<f32> = noise(10, 5, 1.5);
        let zt = tensor(z.clone(), [1, 10], &device);
        let img = vals(model.decode(zt.clone()));
        let att = vals(model.attention(zt.clone()).unwrap().maps);
        // One pass for both (the live view's overlay) gives the same image and maps.
        let (img1, maps1) = model.decode_with_attention(zt);
        assert_eq!(vals(img1), img, "{preset}");
        assert_eq!(vals(maps1.unwrap()), att, "{preset}");
        let z64: Vec<f64> = z.iter().map(|&v| v as f64).collect();
        let (want_img, want_att) = naive_abcd(&model, &z64);
        let e_img = img
            .iter()
            .zip(&want_img)
            .fold(0.0f64, |m, (a, b)| m.max((*a as f64 - b).abs()));
        let e_att = att
            .iter()
            .zip(&want_att)
            .fold(0.0f64, |m, (a, b)| m.max((*a as f64 - b).abs()));
        assert!(
            e_img < 1e-5 && e_att < 1e-5,
            "{preset}: image error {e_img}, attention error {e_att}"
        );
    }
}

fn softplus(x: f64) -> f64 {
    if x > 20.0 { x } else { x.exp().ln_1p() }
}

/// The authors' coupling matrix in f64.
fn coupling(raw: &[f64], ground: &[f64], scale: f64, n: usize) -> Vec<f64> {
    let mut p = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            p[i * n + j] = if i == j {
                0.0
            } else {
                0.5 * (softplus(raw[i * n + j]) + softplus(raw[j * n + i]))
            };
        }
    }
    let mut a = vec![0.0; n * n];
    for i in 0..n {
        let row: f64 = (0..n).map(|j| p[i * n + j]).sum();
        for j in 0..n {
            a[i * n + j] = (if i == j {
                row + softplus(ground[i])
            } else {
                -p[i * n + j]
            }) * scale.exp();
        }
    }
    a
}

fn input_force(map: &scr_core::model::dynamics::InputMapModule, u: &[f64], act: Option<Activation>) -> Vec<f64> {
    let mlp = match map {
        scr_core::model::dynamics::InputMapModule::Linear(b) => {
            let [i, o] = b.val().dims();
            let w = pv(b);
            return (0..o).map(|c| (0..i).map(|r| u[r] * w[r * o + c]).sum()).collect();
        }
        scr_core::model::dynamics::InputMapModule::Mlp(mlp) => mlp,
    };
    let mut h = u.to_vec();
    for (k, layer) in mlp.layers.iter().enumerate() {
        let [i, o] = layer.weight.val().dims();
        let w = pv(&layer.weight);
        let b = pv(layer.bias.as_ref().unwrap());
        h = (0..o)
            .map(|c| b[c] + (0..i).map(|r| h[r] * w[r * o + c]).sum::<f64>())
            .collect();
        if k + 1 < mlp.layers.len() {
            h = h
                .into_iter()
                .map(|v| match act.unwrap() {
                    Activation::LeakyRelu { slope } => leaky(v, slope),
                    Activation::Gelu => 0.5 * v * (1.0 + erf(v / std::f64::consts::SQRT_2)),
                    Activation::Relu => v.max(0.0),
                    Activation::Tanh => v.tanh(),
                })
                .collect();
        }
    }
    h
}

/// erf by Abramowitz-Stegun 7.1.26 refined with a Taylor series near 0 (|error| < 1e-7 is
/// enough for an f32 comparison).
fn erf(x: f64) -> f64 {
    if x.abs() < 2.0 {
        let mut sum = 0.0;
        let mut term = x;
        for n in 0..40 {
            sum += term / (2 * n + 1) as f64;
            term *= -x * x / (n + 1) as f64;
        }
        2.0 / std::f64::consts::PI.sqrt() * sum
    } else {
        x.signum() * (1.0 - (-(x * x)).exp() / (x.abs() * std::f64::consts::PI.sqrt()) * (1.0 - 0.5 / (x * x)))
    }
}

#[test]
fn every_oscillator_variant_steps_like_the_authors_equations() {
    let device = dev();
    for preset in ["oscillator", "von", "von_ablation1", "von_ablation6", "von_ablation7"] {
        let cfg = ModelConfig::preset(preset).unwrap();
        let DynamicsConfig::Oscillator {
            node_dim,
            integrator,
            input_map,
            ..
        } = cfg.dynamics.clone()
        else {
            unreachable!()
        };
        let act = match &input_map {
            InputMap::Mlp { activation, .. } => Some(*activation),
            InputMap::Linear => None,
        };
        let mut model = LatentModel::new(cfg, 21, &device).unwrap();
        // Non-trivial rest position and scales.
        {
            let Dynamics::Oscillator(o) = &mut model.dynamics else {
                unreachable!()
            };
            if o.z0.is_some() {
                o.z0 = Some(Param::from_tensor(tensor(noise(10, 8, 0.5), [10], &device)));
            }
            o.minv_raw = Param::from_tensor(tensor(noise(10 / node_dim, 9, 1.0), [10 / node_dim], &device));
        }
        let o = model.dynamics.oscillator().unwrap();
        let n = 10;
        let (z, zd, u) = (noise(n, 1, 1.0), noise(n, 2, 2.0), noise(4, 3, 0.9));
        let (zn, zdn) = model
            .step(
                tensor(z.clone(), [1, n], &device),
                tensor(zd.clone(), [1, n], &device),
                tensor(u.clone(), [1, 4], &device),
            )
            .unwrap();
        let (z, zd, u): (Vec<f64>, Vec<f64>, Vec<f64>) = (
            z.iter().map(|&v| v as f64).collect(),
            zd.iter().map(|&v| v as f64).collect(),
            u.iter().map(|&v| v as f64).collect(),
        );
        let m_scale = pv(&o.m_scale)[0];
        let minv: Vec<f64> = (0..n)
            .map(|i| softplus(pv(&o.minv_raw)[i / node_dim]) * m_scale.exp())
            .collect();
        let k = coupling(&pv(&o.k_raw), &pv(&o.k_ground), pv(&o.k_scale)[0], n);
        let d = match &o.damping {
            DampingParams::Full(f) => coupling(&pv(&f.raw), &pv(&f.ground), pv(&f.scale)[0], n),
            DampingParams::Rayleigh(r) => {
                let (a, b) = (pv(&r.alpha)[0].exp(), pv(&r.beta)[0].exp());
                (0..n * n)
                    .map(|ij| b * k[ij] + if ij / n == ij % n { a / minv[ij / n] } else { 0.0 })
                    .collect()
            }
        };
        let z0: Vec<f64> = o.z0.as_ref().map(pv).unwrap_or(vec![0.0; n]);
        let f = input_force(&o.input_map, &u, act);
        let dt = 0.02;
        let mut v_next = vec![0.0; n];
        for i in 0..n {
            let spring: f64 = f[i] + (0..n).map(|j| k[i * n + j] * (z0[j] - z[j])).sum::<f64>();
            v_next[i] = match integrator {
                scr_core::model::Integrator::ExplicitSymplectic => {
                    let damp: f64 = (0..n).map(|j| d[i * n + j] * zd[j]).sum();
                    zd[i] + dt * minv[i] * (spring - damp)
                }
                scr_core::model::Integrator::ImplicitDamping => {
                    (zd[i] + dt * minv[i] * spring) / (1.0 + dt * minv[i] * d[i * n + i])
                }
            };
        }
        let z_next: Vec<f64> = (0..n).map(|i| z[i] + dt * v_next[i]).collect();
        let (ez, ev) = (max_rel(&vals(zn), &z_next), max_rel(&vals(zdn), &v_next));
        assert!(ez < 1e-5 && ev < 1e-5, "{preset}: z error {ez}, z_dot error {ev}");
    }
}

#[test]
fn mlp_and_koopman_dynamics_step_like_their_equations() {
    let device = dev();
    let (z, zd, u) = (noise(10, 4, 1.0), noise(10, 5, 2.0), noise(4, 6, 0.9));
    let z64: Vec<f64> = z.iter().map(|&v| v as f64).collect();
    let zd64: Vec<f64> = zd.iter().map(|&v| v as f64).collect();
    let u64_: Vec<f64> = u.iter().map(|&v| v as f64).collect();
    let mut x = z64.clone();
    x.extend(&zd64);
    let t = |v: &Vec<f32>, n| tensor(v.clone(), [1, n], &device);
    // MLP: z_dot' = f([z, z_dot]) + B(u), z' = z + dt z_dot'.
    let model = LatentModel::new(ModelConfig::preset("mlp").unwrap(), 2, &device).unwrap();
    let Dynamics::Mlp(m) = &model.dynamics else {
        unreachable!()
    };
    let (zn, zdn) = model.step(t(&z, 10), t(&zd, 10), t(&u, 4)).unwrap();
    let fx = {
        let map = scr_core::model::dynamics::InputMapModule::Mlp(m.f.clone());
        input_force(&map, &x, Some(Activation::Gelu))
    };
    let bu = input_force(&m.input_map, &u64_, Some(Activation::Gelu));
    let v: Vec<f64> = (0..10).map(|i| fx[i] + bu[i]).collect();
    let zz: Vec<f64> = (0..10).map(|i| z64[i] + 0.02 * v[i]).collect();
    assert!(max_rel(&vals(zdn), &v) < 1e-5 && max_rel(&vals(zn), &zz) < 1e-5);
    // Koopman: x' = K x + B(u).
    let model = LatentModel::new(ModelConfig::preset("koopman").unwrap(), 2, &device).unwrap();
    let Dynamics::Koopman(k) = &model.dynamics else {
        unreachable!()
    };
    let kk = pv(&k.k);
    let bu = input_force(&k.input_map, &u64_, Some(Activation::Gelu));
    let next: Vec<f64> = (0..20)
        .map(|i| bu[i] + (0..20).map(|j| kk[i * 20 + j] * x[j]).sum::<f64>())
        .collect();
    let (zn, zdn) = model.step(t(&z, 10), t(&zd, 10), t(&u, 4)).unwrap();
    assert!(max_rel(&vals(zn), &next[..10]) < 1e-5 && max_rel(&vals(zdn), &next[10..]) < 1e-5);
}

#[test]
fn every_preset_runs_and_survives_its_model_file() {
    let device = dev();
    for name in PRESETS {
        let model = LatentModel::new(ModelConfig::preset(name).unwrap(), 1, &device).unwrap();
        let x = tensor(
            noise(3 * 1024, 3, 0.5).into_iter().map(|v| v + 0.5).collect(),
            [3, 1, 32, 32],
            &device,
        );
        let (mu, logvar) = model.encode(x.clone()).unwrap();
        assert_eq!(mu.dims(), [3, 10]);
        assert_eq!(logvar.dims(), [3, 10]);
        let img = model.decode(mu.clone());
        assert_eq!(img.dims(), [3, 1, 32, 32]);
        let v = vals(img.clone());
        assert!(v.iter().all(|p| (0.0..=1.0).contains(p)));
        let u = Tensor::<3>::zeros([5, 3, 4], &device);
        let (zs, zds) = model.rollout(mu.clone(), mu.zeros_like(), u.clone()).unwrap();
        assert_eq!(zs.dims(), [5, 3, 10]);
        let bytes = save_model(&model).unwrap();
        assert_eq!(read_config(&bytes).unwrap(), *model.config());
        let back = load_model(&bytes, &device).unwrap();
        assert_eq!(vals(back.decode(mu.clone())), v, "{name}");
        let (zs2, zds2) = back.rollout(mu.clone(), mu.zeros_like(), u).unwrap();
        assert_eq!((vals(zs), vals(zds)), (vals(zs2), vals(zds2)), "{name}");
        if model.config().attention_maps().is_some() {
            let att = model.attention(mu).unwrap();
            let maps = vals(att.maps);
            let bg = vals(att.background);
            // Attention and background are a partition of unity per pixel.
            let m = model.config().attention_maps().unwrap();
            for p in 0..1024 {
                let s: f32 = (0..m).map(|k| maps[k * 1024 + p]).sum::<f32>() + bg[p];
                assert!((s - 1.0).abs() < 1e-5);
            }
        }
    }
}

#[test]
fn bad_inputs_and_bad_files_are_clear_errors() {
    let device = dev();
    let model = LatentModel::new(ModelConfig::preset("von").unwrap(), 1, &device).unwrap();
    // Wrong image size or channels.
    let err = model.encode(Tensor::zeros([1, 3, 32, 32], &device)).unwrap_err();
    assert!(
        matches!(err, ModelError::Input(_)) && err.to_string().contains("3x32x32"),
        "{err}"
    );
    let err = model.encode(Tensor::zeros([1, 1, 64, 64], &device)).unwrap_err();
    assert!(err.to_string().contains("1x32x32"), "{err}");
    let z = Tensor::<2>::zeros([2, 10], &device);
    let err = model
        .step(z.clone(), z.clone(), Tensor::zeros([2, 3], &device))
        .unwrap_err();
    assert!(err.to_string().contains("inputs have shape"), "{err}");
    // Model files: foreign bytes, truncation anywhere, a newer version, a config that does not
    // fit the weights, NaN in a tensor.
    let bytes = save_model(&model).unwrap();
    assert!(
        load_model(b"PK\x03\x04 not a model", &device)
            .unwrap_err()
            .to_string()
            .contains("not an scr model file")
    );
    for cut in [0, 12, 20, 300, bytes.len() / 2, bytes.len() - 1] {
        let err = load_model(&bytes[..cut], &device).unwrap_err();
        assert!(matches!(err, ModelError::File(_)), "cut {cut}: {err}");
    }
    let mut newer = bytes.clone();
    newer[8] = 9;
    assert!(
        load_model(&newer, &device)
            .unwrap_err()
            .to_string()
            .contains("version 9")
    );
    // Rewrite the config with another latent size: the weights no longer fit.
    let n = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let mut cfg = read_config(&bytes).unwrap();
    cfg.latent_dim = 12;
    let json = cfg.to_json();
    let mut edited = bytes[..12].to_vec();
    edited.extend((json.len() as u32).to_le_bytes());
    edited.extend(json.as_bytes());
    edited.extend(&bytes[16 + n..]);
    let err = load_model(&edited, &device).unwrap_err();
    assert!(matches!(err, ModelError::ShapeMismatch { .. }), "{err}");
    let mut broken = LatentModel::new(ModelConfig::preset("koopman").unwrap(), 1, &device).unwrap();
    let Dynamics::Koopman(koopman) = &mut broken.dynamics else {
        unreachable!()
    };
    let mut k = vals(koopman.k.val());
    k[7] = f32::NAN;
    koopman.k = Param::from_tensor(tensor(k, [20, 20], &device));
    let err = load_model(&save_model(&broken).unwrap(), &device).unwrap_err();
    assert!(
        matches!(err, ModelError::NonFinite { index: 7, .. }) && err.to_string().contains("dynamics.Koopman.k"),
        "{err}"
    );
}

#[test]
fn other_resolutions_and_channel_counts_work() {
    let device = dev();
    for (resolution, channels) in [(16usize, 1usize), (64, 3), (32, 3)] {
        for preset in ["koopman", "von"] {
            let mut cfg = ModelConfig::preset(preset).unwrap();
            cfg.resolution = resolution;
            cfg.channels = channels;
            let model = LatentModel::new(cfg, 4, &device).unwrap();
            let x = Tensor::<4>::full([2, channels, resolution, resolution], 0.5, &device);
            let (mu, _) = model.encode(x).unwrap();
            assert_eq!(
                model.decode(mu).dims(),
                [2, channels, resolution, resolution],
                "{preset} {resolution}px {channels}ch"
            );
        }
    }
}

/// The shipped models were written by earlier versions (model file version 1, the presets of
/// their day): each still loads, carries exactly its preset's architecture, decodes to
/// finite images, and survives a save in today's version.
#[test]
fn shipped_models_load_and_match_their_presets() {
    let device = dev();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../static/models");
    let mut files: Vec<_> = std::fs::read_dir(&root)
        .unwrap()
        .chain(std::fs::read_dir(root.join("ablations")).unwrap())
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "scrmodel"))
        .collect();
    files.sort();
    assert!(files.len() >= 6, "{files:?}");
    for path in files {
        let bytes = std::fs::read(&path).unwrap();
        let model = load_model(&bytes, &device).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let mut cfg = model.config().clone();
        assert!(cfg.trained.is_some(), "{}", path.display());
        cfg.trained = None;
        let preset = ModelConfig::preset(&cfg.name).unwrap();
        assert_eq!(cfg, preset, "{}", path.display());
        let z = tensor(noise(20, 5, 1.0), [2, 10], &device);
        let img = vals(model.decode(z.clone()));
        assert!(img.iter().all(|v| v.is_finite()), "{}", path.display());
        let again = load_model(&save_model(&model).unwrap(), &device).unwrap();
        assert_eq!(vals(again.decode(z)), img, "{}", path.display());
    }
}
