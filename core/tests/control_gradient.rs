//! The flat dynamics and their hand-derived adjoint against the burn model: same rollout,
//! and the same gradient as finite differences (f64) and as burn's autodiff (f32), for every
//! dynamics type and ablation variant, with and without actuation delays.

use burn::prelude::*;
use scr_core::control::{FlatDynamics, Rollout};
use scr_core::model::{LatentModel, ModelConfig, PRESETS, params::tensor};

fn noise(n: usize, seed: u64, a: f64) -> Vec<f64> {
    let mut s = seed.wrapping_mul(0x9E3779B97F4A7C15).wrapping_add(7);
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            ((s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) * a
        })
        .collect()
}

/// Every preset, plus Koopman and the VON with three stacked actuation delays.
fn configs() -> Vec<ModelConfig> {
    let mut out: Vec<ModelConfig> = PRESETS.iter().map(|p| ModelConfig::preset(p).unwrap()).collect();
    for p in ["koopman", "von", "mlp", "von_ablation1"] {
        let mut c = ModelConfig::preset(p).unwrap();
        c.actuation_delays = 3;
        c.name = format!("{p}+3 delays");
        out.push(c);
    }
    out
}

const T: usize = 12;

/// A cost with linear and quadratic terms in every state: C = sum c.s + 0.5 |s|^2.
fn cost(states: &[f64], c: &[f64]) -> f64 {
    states.iter().zip(c).map(|(s, w)| w * s + 0.5 * s * s).sum()
}

#[test]
fn flat_rollout_equals_the_burn_model() {
    let device = Device::flex();
    for cfg in configs() {
        let name = cfg.name.clone();
        let m = cfg.input_width() / cfg.actuation_delays;
        let model = LatentModel::new(cfg, 5, &device).unwrap();
        let flat = FlatDynamics::<f32>::from_model(&model).unwrap();
        let mut r = Rollout::new(flat, T, m);
        let s0: Vec<f32> = noise(20, 1, 1.0).iter().map(|&v| v as f32).collect();
        let u: Vec<f32> = noise(T * m, 2, 0.45).iter().map(|&v| v as f32 + 0.45).collect();
        let ours = r.forward(&s0, &u).to_vec();
        // The same with the burn model, stacking delays oldest first.
        let d = model.config().actuation_delays;
        let mut stacked = Vec::new();
        for t in 0..T {
            for k in 0..d {
                let j = (t + k + 1).saturating_sub(d);
                stacked.extend_from_slice(&u[j * m..(j + 1) * m]);
            }
        }
        let (zs, zds) = model
            .rollout(
                tensor(s0[..10].to_vec(), [1, 10], &device),
                tensor(s0[10..].to_vec(), [1, 10], &device),
                tensor(stacked, [T, 1, m * d], &device),
            )
            .unwrap();
        let zs = zs.into_data().try_to_vec::<f32>().unwrap();
        let zds = zds.into_data().try_to_vec::<f32>().unwrap();
        let scale = ours.iter().fold(0.0f32, |a, v| a.max(v.abs()));
        for t in 0..T {
            for i in 0..10 {
                let (a, b) = (ours[t * 20 + i], zs[t * 10 + i]);
                let (c, e) = (ours[t * 20 + 10 + i], zds[t * 10 + i]);
                assert!(
                    (a - b).abs() <= 1e-5 * scale && (c - e).abs() <= 1e-5 * scale.max(1.0),
                    "{name} t={t} i={i}: {a} vs {b}, {c} vs {e}"
                );
            }
        }
    }
}

#[test]
fn adjoint_gradient_matches_finite_differences() {
    let device = Device::flex();
    // As learned, and slowed to 0.7 of its speed (the tracker's time-scale hypotheses).
    for (cfg, speed) in configs().into_iter().flat_map(|c| [(c.clone(), 1.0), (c, 0.7)]) {
        let name = format!("{} at {speed} of its speed", cfg.name);
        let m = cfg.input_width() / cfg.actuation_delays;
        let model = LatentModel::new(cfg, 9, &device).unwrap();
        let flat = FlatDynamics::<f64>::from_model(&model).unwrap().time_scaled(speed);
        let mut r = Rollout::new(flat, T, m);
        let s0 = noise(20, 3, 0.5);
        let u: Vec<f64> = noise(T * m, 4, 0.4).iter().map(|v| v + 0.45).collect();
        let c = noise(T * 20, 5, 1.0);
        let states = r.forward(&s0, &u).to_vec();
        let g: Vec<f64> = states.iter().zip(&c).map(|(s, w)| w + s).collect();
        let mut g_u = vec![0.0; T * m];
        r.backward(&g, &mut g_u);
        let h = 1e-6;
        let mut fd = vec![0.0; T * m];
        for i in 0..T * m {
            let mut up = u.clone();
            up[i] += h;
            let cp = cost(r.forward(&s0, &up), &c);
            up[i] -= 2.0 * h;
            let cm = cost(r.forward(&s0, &up), &c);
            fd[i] = (cp - cm) / (2.0 * h);
        }
        let scale = fd.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let err = g_u.iter().zip(&fd).fold(0.0f64, |a, (x, y)| a.max((x - y).abs())) / scale;
        assert!(scale > 5e-4, "{name}: degenerate test, gradient scale {scale}");
        assert!(
            err < 1e-4,
            "{name}: adjoint vs finite differences relative error {err:e}"
        );
    }
}

#[test]
fn adjoint_gradient_matches_burn_autodiff() {
    let device = Device::flex().autodiff();
    for cfg in configs() {
        let name = cfg.name.clone();
        let m = cfg.input_width() / cfg.actuation_delays;
        let d = cfg.actuation_delays;
        let model = LatentModel::new(cfg, 13, &device).unwrap();
        let flat = FlatDynamics::<f32>::from_model(&model).unwrap();
        let mut r = Rollout::new(flat, T, m);
        let s0: Vec<f32> = noise(20, 6, 0.5).iter().map(|&v| v as f32).collect();
        let u: Vec<f32> = noise(T * m, 7, 0.4).iter().map(|&v| v as f32 + 0.45).collect();
        let c: Vec<f32> = noise(T * 20, 8, 1.0).iter().map(|&v| v as f32).collect();
        let states = r.forward(&s0, &u).to_vec();
        let g: Vec<f32> = states.iter().zip(&c).map(|(s, w)| w + s).collect();
        let mut g_u = vec![0.0f32; T * m];
        r.backward(&g, &mut g_u);
        // Autodiff through the burn rollout.
        let ut = tensor(u.clone(), [T, m], &device).require_grad();
        let mut z = tensor(s0[..10].to_vec(), [1, 10], &device);
        let mut zd = tensor(s0[10..].to_vec(), [1, 10], &device);
        let mut total = Tensor::<1>::zeros([1], &device);
        for t in 0..T {
            let parts: Vec<Tensor<2>> = (0..d)
                .map(|k| ut.clone().narrow(0, (t + k + 1).saturating_sub(d), 1))
                .collect();
            let v = Tensor::cat(parts, 1);
            let (zn, zdn) = model.step(z, zd, v).unwrap();
            let s = Tensor::cat(vec![zn.clone(), zdn.clone()], 1);
            let ct = tensor(c[t * 20..(t + 1) * 20].to_vec(), [1, 20], &device);
            total = total + (s.clone() * ct + s.powi_scalar(2).mul_scalar(0.5)).sum().reshape([1]);
            z = zn;
            zd = zdn;
        }
        let grads = total.backward();
        let auto = ut.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
        let scale = auto.iter().fold(0.0f32, |a, v| a.max(v.abs())) as f64;
        let err = g_u
            .iter()
            .zip(&auto)
            .fold(0.0f64, |a, (x, y)| a.max((*x as f64 - *y as f64).abs()))
            / scale;
        assert!(err < 1e-4, "{name}: adjoint vs burn autodiff relative error {err:e}");
    }
}

/// A shipped model's response to a pressure step after `1 / speed` steps at rest, `steps`
/// steps at `speed` of its own speed (the step comes at the same model time at any speed):
/// the latent positions after each step, `(steps, L)`.
fn step_response(name: &str, speed: f64, steps: usize) -> Vec<Vec<f64>> {
    let path = format!("{}/../static/models/{name}.scrmodel", env!("CARGO_MANIFEST_DIR"));
    let model = scr_core::model::file::load_model(&std::fs::read(path).unwrap(), &Device::flex()).unwrap();
    let flat = FlatDynamics::<f64>::from_model(&model).unwrap().time_scaled(speed);
    let l = flat.latent_dim;
    let m = flat.input_width / model.config().actuation_delays;
    let mut r = Rollout::new(flat, steps, m);
    let rest = (1.0 / speed).round() as usize;
    let u: Vec<f64> = (0..steps)
        .flat_map(|t| if t < rest { [0.0; 4] } else { [0.4, 0.1, 0.0, 0.3] })
        .collect();
    r.forward(&vec![0.0; 2 * l], &u)
        .chunks(2 * l)
        .map(|s| s[..l].to_vec())
        .collect()
}

#[test]
fn a_slowed_model_is_the_same_motion_in_dilated_time() {
    // `time_scaled(r)` runs the dynamics at r times their speed: the model at half speed is,
    // after 2t steps, about where the model was after t (continuous-time dilation; one step's
    // discretisation, the fast modes most, keeps it from exact), far nearer than after t.
    for name in ["von", "koopman_abcd", "mlp"] {
        let (t, l) = (100, 10);
        let full = step_response(name, 1.0, t);
        let half = step_response(name, 0.5, 2 * t);
        let off = |a: &[f64], b: &[f64]| (0..l).map(|i| (a[i] - b[i]).abs()).fold(0.0, f64::max);
        let dilated = (0..t).map(|k| off(&half[2 * k + 1], &full[k])).fold(0.0, f64::max);
        let same_steps = (0..t).map(|k| off(&half[k], &full[k])).fold(0.0, f64::max);
        let range = full.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
        eprintln!("{name}: in dilated time off by {dilated:.4}, at the same steps {same_steps:.4}, of {range:.4}");
        assert!(range > 0.1, "{name}: the step hardly moves the model ({range})");
        assert!(
            dilated < 0.25 * same_steps,
            "{name}: at half speed off by {dilated} in dilated time, {same_steps} at the same steps"
        );
    }
}
