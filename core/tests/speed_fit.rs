//! The speed fit (`train::speed`) recovers a speed that is known: a recording made by a shipped
//! model itself, run at 0.85 of its learned speed (`s' = s + r (F(s, u) - s)`, the planner's
//! time scaling) on a pressure schedule, its frames decoded and stored as uint8 like a camera's.
//! The fit sees only frames and pressures, as on a real recording. At the model's own speed the
//! same data fits at 1; a recording too short for the horizon is refused by name.

use burn::prelude::*;
use scr_core::data::{FrameData, Frames, Recording};
use scr_core::model::LatentModel;
use scr_core::model::dynamics::stack_delays;
use scr_core::model::params::tensor;
use scr_core::train::{Dataset, SpeedFitSettings, fit_speed};
use scr_core::twin::{Twin, TwinConfig};

fn shipped(model: &str) -> LatentModel {
    let path = format!("{}/../static/models/{model}.scrmodel", env!("CARGO_MANIFEST_DIR"));
    scr_core::model::file::load_model(&std::fs::read(path).unwrap(), &Device::flex()).unwrap()
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

/// Pressure steps every 40 frames (bar), first-order smoothed like a pressure loop, seeded.
fn schedule(n: usize) -> Vec<f32> {
    let mut state = 0x9e37_79b9_u64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state % 1000) as f32 / 1000.0
    };
    let mut level = [0.0f32; 4];
    let mut p = [0.0f32; 4];
    let mut out = Vec::with_capacity(n * 4);
    for k in 0..n {
        if k % 40 == 0 && k > 40 {
            level = std::array::from_fn(|_| 0.6 * next());
        }
        for c in 0..4 {
            p[c] += 0.15 * (level[c] - p[c]);
        }
        out.extend_from_slice(&p);
    }
    out
}

/// `n` frames of `model` run at `speed` from the twin's rest frame on [`schedule`].
fn recording_of(model: &LatentModel, speed: f32, n: usize) -> Recording {
    let device = Device::flex();
    let cfg = model.config();
    let (m, d) = (cfg.actuation_dim, cfg.actuation_delays);
    let mut twin = Twin::new(TwinConfig::default(), 1).unwrap();
    let rest: Vec<f32> = twin.observe().image.iter().map(|&v| v as f32 / 255.0).collect();
    let (mut z, _) = model.encode(tensor(rest, [1, 1, 32, 32], &device)).unwrap();
    let mut zd = z.zeros_like();
    let u = schedule(n);
    let stacked = stack_delays(&u, m, d);
    let mut frames = Vec::with_capacity(n * 1024);
    for k in 0..n {
        let img = to_vec(model.decode(z.clone()));
        frames.extend(img.iter().map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8));
        let uk = tensor(stacked[k * m * d..(k + 1) * m * d].to_vec(), [1, m * d], &device);
        let (zn, zdn) = model.step(z.clone(), zd.clone(), uk).unwrap();
        z = z.clone() + (zn - z) * speed;
        zd = zd.clone() + (zdn - zd) * speed;
    }
    let frames = Frames {
        count: n,
        channels: 1,
        height: 32,
        width: 32,
        data: FrameData::U8(frames),
    };
    Recording::new(frames, 4, u.iter().map(|&p| p as f64).collect()).unwrap()
}

fn settings() -> SpeedFitSettings {
    SpeedFitSettings {
        speeds: (0..9).map(|i| 0.7 + 0.05 * i as f64).collect(),
        horizon: 30,
        windows: 24,
    }
}

#[test]
fn the_fit_recovers_the_speed_a_recording_was_made_at() {
    let model = shipped("mlp");
    for (speed, within) in [(0.85f32, 0.03), (1.0, 0.03)] {
        let rec = recording_of(&model, speed, 600);
        let data = Dataset::new(&rec, model.config(), "synthetic").unwrap();
        let mut seen = 0;
        let fit = fit_speed(&model, &data, 0..data.len, &settings(), &mut |_| seen += 1).unwrap();
        assert_eq!(seen, settings().speeds.len(), "one progress call per candidate");
        assert!(
            (fit.speed - speed as f64).abs() < within,
            "made at {speed}, fitted {} ({:?})",
            fit.speed,
            fit.table
        );
        // The error grows away from the true speed on both sides (the fit is informative).
        let at = |r: f64| fit.table.iter().find(|x| (x.0 - r).abs() < 1e-9).unwrap().1;
        let best = at((speed as f64 * 20.0).round() / 20.0);
        assert!(at(0.7) > 1.5 * best && at(1.1) > 1.5 * best, "{:?}", fit.table);
    }
}

#[test]
fn a_recording_shorter_than_the_horizon_is_refused() {
    let model = shipped("mlp");
    let rec = recording_of(&model, 1.0, 20);
    let data = Dataset::new(&rec, model.config(), "short").unwrap();
    let err = fit_speed(&model, &data, 0..data.len, &settings(), &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("more than 32 frames") && err.contains("has 20"), "{err}");
}
