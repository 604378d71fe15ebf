//! The stability probe against a linear model solved by hand, and the fine-tune making an
//! unstable model hold rest (judged by the probe, not by the fine-tune's own loss) while
//! its encoder stays exactly as it was.

use burn::prelude::*;
use scr_core::data::Recording;
use scr_core::model::params::{Init, ParamSource, RandomInit, tensor};
use scr_core::model::{LatentModel, ModelConfig, ModelError, TrainedStats};
use scr_core::train::{Dataset, StabilitySettings, StabilizeConfig, Stabilizer, stability_probe};
use scr_core::twin::TwinConfig;
use scr_core::twin::recorder::{RecordSpec, RecordingKind, record};

const L: usize = 10;

/// The authors' random initialisation, except that the Koopman operator is `rho I` and the
/// input map's last layer is zero with bias `b` (so `B(u) = b` for every pressure).
struct Linear {
    inner: RandomInit,
    rho: f32,
    b: Vec<f32>,
}

impl ParamSource for Linear {
    fn take(&mut self, name: &str, shape: &[usize], init: Init) -> Result<Vec<f32>, ModelError> {
        // Draw as usual first: the encoder and every other parameter stay those of the seed.
        let v = self.inner.take(name, shape, init)?;
        Ok(match name {
            "K" => (0..shape[0] * shape[1])
                .map(|i| if i % (shape[1] + 1) == 0 { self.rho } else { 0.0 })
                .collect(),
            "control_to_state.4.weight" => vec![0.0; v.len()],
            "control_to_state.4.bias" => self.b.clone(),
            _ => v,
        })
    }
}

fn koopman(rho: f32, b: Vec<f32>, std: f64) -> LatentModel {
    let cfg = ModelConfig::preset("koopman").unwrap();
    let mut src = Linear {
        inner: RandomInit::new(7),
        rho,
        b,
    };
    LatentModel::from_source(cfg, &mut src, &Device::flex())
        .unwrap()
        .with_trained(TrainedStats {
            latent_std: std,
            pressure_range: vec![[0.0, 0.9]; 4],
            motion_envelope: Vec::new(),
            train_preset: "test".into(),
            epochs: 1,
            stabilized: 0,
        })
        .unwrap()
}

fn rest_image() -> Vec<f32> {
    (0..1024).map(|i| 0.2 + 0.3 * ((i * 7 % 13) as f32 / 13.0)).collect()
}

fn encoded(model: &LatentModel, image: &[f32]) -> Vec<f64> {
    let (z, _) = model
        .encode(tensor(image.to_vec(), [1, 1, 32, 32], &Device::flex()))
        .unwrap();
    z.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap()
        .into_iter()
        .map(f64::from)
        .collect()
}

fn settings(steps: usize) -> StabilitySettings {
    StabilitySettings {
        steps,
        excursion_steps: 100,
        excursions: vec![vec![-1.0; 4], vec![2.0, -1.0, 2.0, -1.0]],
        sample_every: 50,
        hold_stds: 3.0,
        recovered_stds: 3.0,
    }
}

#[test]
fn the_probe_follows_a_linear_model_solved_by_hand() {
    let image = rest_image();
    let start = encoded(&koopman(0.99, vec![0.0; 2 * L], 1.0), &image);
    let far = start.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    // Decaying to zero from the start: |rho^t - 1| max|z_s| / std, with the std chosen so
    // that the start is 10 stds from zero.
    let std = far / 10.0;
    let r = stability_probe(&koopman(0.99, vec![0.0; 2 * L], std), &image, &settings(3000)).unwrap();
    assert_eq!(r.traces.len(), 3, "rest and two excursions");
    for tr in &r.traces {
        assert_eq!(tr.stds.len(), 60);
        for (k, v) in tr.stds.iter().enumerate() {
            let t = 50 * (k + 1);
            let want = (1.0 - 0.99f64.powi(t as i32)) * 10.0;
            assert!((v - want).abs() < 1e-3 * want.max(1.0), "sample {k}: {v} vs {want}");
        }
    }
    assert!(!r.passed());
    assert_eq!(r.failures().len(), 3, "{:?}", r.failures());
    assert!(
        r.failures()[0].starts_with("at rest it moves 10.0 latent stds"),
        "{}",
        r.failures()[0]
    );
    assert!(
        r.failures()[1].contains("-100/-100/-100/-100 kPa"),
        "{}",
        r.failures()[1]
    );

    // The start made the fixed point: b = (1 - rho) z_s holds it exactly.
    let mut b: Vec<f32> = start.iter().map(|z| (0.01 * z) as f32).collect();
    b.extend(vec![0.0; L]);
    let r = stability_probe(&koopman(0.99, b, std), &image, &settings(3000)).unwrap();
    assert!(r.passed(), "{:?}", r.failures());
    assert!(r.rest().max_stds < 1e-3, "{}", r.rest().max_stds);

    // Growing: rho^t blows up, the rows stop being finite, the model fails.
    let r = stability_probe(&koopman(1.05, vec![0.0; 2 * L], std), &image, &settings(30_000)).unwrap();
    assert!(r.rest().max_stds.is_infinite() && r.rest().stds.iter().any(|v| v.is_nan()));
    assert!(!r.passed());
}

#[test]
fn bad_probe_settings_are_refused_by_name() {
    let m = koopman(0.99, vec![0.0; 2 * L], 0.1);
    let mut s = settings(10);
    s.excursions = vec![vec![0.0; 3]];
    let e = stability_probe(&m, &rest_image(), &s).unwrap_err().to_string();
    assert!(e.contains("3 pressures for a model of 4 inputs"), "{e}");
    let e = stability_probe(&m, &[0.0; 10], &settings(10)).unwrap_err().to_string();
    assert!(e.contains("rest image has 10 values"), "{e}");
    let bad = StabilizeConfig {
        excursion_steps: [0, 10],
        ..StabilizeConfig::default()
    };
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("stabilize.excursion_steps")
    );
}

fn recording(seconds: f64) -> Recording {
    let spec = RecordSpec::minutes(RecordingKind::Smooth, seconds / 60.0, 4).unwrap();
    record(&TwinConfig::default(), &spec, &mut |_, _| {}).unwrap()
}

#[test]
fn the_fine_tune_makes_an_unstable_model_hold_rest_and_keeps_its_encoder() {
    let rec = recording(30.0);
    // Slightly unstable, pushed by a constant input: it runs away from rest.
    let model = koopman(1.003, vec![0.01; 2 * L], 0.05);
    let data = Dataset::new(&rec, model.config(), "twin").unwrap();
    let rest = data.frames[..data.frame_len].to_vec();
    let probe = settings(3000);
    assert!(
        !stability_probe(&model, &rest, &probe).unwrap().passed(),
        "the start must fail the probe"
    );
    let cfg = StabilizeConfig {
        iterations: 80,
        lr: 3e-3,
        rollout_steps: 200,
        excursion_steps: [10, 100],
        ..StabilizeConfig::default()
    };
    let mut tuner = Stabilizer::new(&model, &data, 0..data.len * 8 / 10, cfg, &Device::flex().autodiff()).unwrap();
    while !tuner.finished() {
        tuner.step().unwrap();
    }
    let tuned = tuner.model(&Device::flex()).unwrap();
    let report = stability_probe(&tuned, &rest, &probe).unwrap();
    assert!(report.passed(), "{:?}", report.failures());
    assert_eq!(
        encoded(&tuned, &rest),
        encoded(&model, &rest),
        "the encoder must not change"
    );
    let h = tuner.history();
    assert!(
        h.last().unwrap().hold < h[0].hold / 10.0,
        "hold {} -> {}",
        h[0].hold,
        h.last().unwrap().hold
    );
}
