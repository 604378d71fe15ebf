//! The planner job the Web Worker runs: encode the targets with the chosen model, optimise the
//! pressures on its flat dynamics, and decode the predicted path into preview frames. Plain Rust
//! on `scr-core` (tested natively); `worker.rs` moves jobs and results across the worker boundary.

use burn::prelude::*;
use scr_core::control::targets::{target_from_drawing, target_from_observation};
use scr_core::control::{ControlSettings, FlatDynamics, LatentTarget, Plan, PlanRequest, make_plan};
use scr_core::model::LatentModel;
use scr_core::model::params::tensor;
use serde::{Deserialize, Serialize};

use crate::backend::{Backend, read};

/// One target image of a job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TargetImage {
    /// Label shown in the page.
    pub label: String,
    /// The target image, `[0, 1]`, C-order.
    pub image: Vec<f32>,
    /// The neighbouring frames `(prev, next)` of a saved state (its velocity); `None` for a
    /// drawing (static, must not be empty).
    pub neighbours: Option<(Vec<f32>, Vec<f32>)>,
}

/// What the worker is asked to plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanJob {
    /// Model name (the model's bytes travel next to the job).
    pub model: String,
    /// Control settings (a preset with the design's horizon and times).
    pub settings: ControlSettings,
    /// Targets in order.
    pub targets: Vec<TargetImage>,
    /// The rest observation.
    pub rest_image: Vec<f32>,
    /// The initial static pressure, bar.
    pub rest_pressure: Vec<f32>,
    /// The rig's maximum pressure, bar.
    pub rig_max_pressure: f64,
    /// The rig's largest change per step, bar (the plan is projected onto it).
    pub rig_max_step_change: Option<f64>,
    /// Where to decode the preview; `None`: on both backends, timed, keeping the faster.
    #[serde(default)]
    pub preview_backend: Option<Backend>,
    /// The rig's pressure controller (an `actuator.json` the user loaded): plan the commands
    /// through it.
    #[serde(default)]
    pub actuator: Option<scr_core::actuator::ActuatorModel>,
    /// The model's speed against the rig (`scr fit-speed`, from the bridge's `welcome`): the
    /// plan runs the model at this many times its learned speed
    /// ([`FlatDynamics::time_scaled`]); 1: as learned.
    #[serde(default = "learned_speed")]
    pub speed: f64,
}

/// A model's own speed: [`PlanJob::speed`] of a job that says none.
fn learned_speed() -> f64 {
    1.0
}

/// What the worker sends back.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanOutcome {
    /// The plan (versioned JSON as the CLI writes it).
    pub plan: Plan,
    /// Decoded prediction after every step, `T` frames of `C * H * W` uint8, concatenated.
    #[serde(skip)]
    pub preview: Vec<u8>,
    /// The target images (to show next to the preview and for the execution's MSE).
    pub target_images: Vec<Vec<f32>>,
    /// The rest image (target `None` of the plan's evaluation pairs).
    pub rest_image: Vec<f32>,
    /// The targets as the plan's model encoded them, then the rest (what the closed loop
    /// aims at, `Tracker::aim_at`).
    #[serde(default)]
    pub latent_targets: Vec<LatentTarget>,
    /// The rest as the plan's model encoded it.
    #[serde(default)]
    pub latent_rest: Option<LatentTarget>,
    /// Optimisation time, ms.
    pub millis: f64,
    /// The backend that decoded the preview.
    #[serde(default)]
    pub preview_backend: Backend,
    /// Preview decode times, ms: (CPU, WebGPU including its start), where measured.
    #[serde(default)]
    pub preview_ms: (Option<f64>, Option<f64>),
    /// The job that made it (set by the page), so that a plan whose inputs changed since is
    /// known to be out of date.
    #[serde(skip)]
    pub inputs: Option<PlanJob>,
}

impl PlanJob {
    /// Whether `other` asks for the same plan: everything but where the preview is decoded.
    pub fn same_inputs(&self, other: &PlanJob) -> bool {
        PlanJob {
            preview_backend: None,
            ..self.clone()
        } == PlanJob {
            preview_backend: None,
            ..other.clone()
        }
    }

    /// The plan's length, known before optimising: refused when the rig cannot take it
    /// (`max_steps` from its limits), with the numbers and what to change; `dt`: the model's
    /// step, s.
    pub fn check_length(&self, max_steps: usize, dt: f64) -> Result<usize, String> {
        let steps = self.settings.plan_steps(self.targets.len());
        let s = |n: usize| n as f64 * dt;
        if steps > max_steps {
            let what = if self.settings.setpoint {
                "the hold per target"
            } else {
                "the duration"
            };
            return Err(format!(
                "this plan would be {steps} steps ({:.1} s), the rig takes at most {max_steps} ({:.1} s): shorten {what}",
                s(steps),
                s(max_steps)
            ));
        }
        Ok(steps)
    }
}

/// Decoded frames of `latent` (rows `[z, z_dot]`) on `device` as uint8, in batches of 64 (read
/// back asynchronously, as WebGPU needs; ready at once on the CPU).
pub async fn decode_preview(model: &LatentModel, latent: &[Vec<f32>], device: &Device) -> Result<Vec<u8>, String> {
    decode_preview_each(model, latent, device, &mut |_, _| {}).await
}

/// Frames of the first batch of a preview: few, so that the first frame shows soon after the
/// optimiser (the rest come in batches of [`PREVIEW_BATCH`]).
pub const FIRST_PREVIEW_BATCH: usize = 8;

/// Frames per later batch of a preview decode.
pub const PREVIEW_BATCH: usize = 64;

/// The batches of a preview of `n` frames: `(first frame, count)`.
pub fn preview_batches(n: usize) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut k = 0;
    while k < n {
        let size = if k == 0 { FIRST_PREVIEW_BATCH } else { PREVIEW_BATCH }.min(n - k);
        out.push((k, size));
        k += size;
    }
    out
}

/// [`decode_preview`], telling `on_batch(first frame, frames)` each batch as it is decoded (the
/// page shows the preview while the rest decodes).
pub async fn decode_preview_each(
    model: &LatentModel,
    latent: &[Vec<f32>],
    device: &Device,
    on_batch: &mut dyn FnMut(usize, &[u8]),
) -> Result<Vec<u8>, String> {
    let l = model.config().latent_dim;
    let mut out = Vec::with_capacity(latent.len() * model.config().channels * model.config().resolution.pow(2));
    for (from, size) in preview_batches(latent.len()) {
        let chunk = &latent[from..from + size];
        let z: Vec<f32> = chunk.iter().flat_map(|s| s[..l.min(s.len())].to_vec()).collect();
        if z.len() != chunk.len() * l {
            return Err(format!(
                "the plan's latent rows are shorter than the model's {l} latents"
            ));
        }
        let px = read(model.decode(tensor(z, [chunk.len(), l], device))).await?;
        let start = out.len();
        out.extend(px.iter().map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8));
        on_batch(from, &out[start..]);
    }
    Ok(out)
}

/// Runs a job (the preview is left to [`decode_preview`], on the backend the caller picks).
/// `progress(done, total)` returns false to cancel. `now_ms` measures time (the
/// page's clock in the browser).
pub fn run_job(
    model: &LatentModel,
    job: &PlanJob,
    progress: &mut dyn FnMut(usize, usize) -> bool,
    now_ms: &dyn Fn() -> f64,
) -> Result<PlanOutcome, String> {
    let device = Device::flex();
    let t0 = now_ms();
    let mut targets = Vec::with_capacity(job.targets.len());
    for t in &job.targets {
        let encoded = match &t.neighbours {
            Some((p, n)) => target_from_observation(model, &t.image, Some((p, n)), &device),
            None => target_from_drawing(model, &t.image, &device),
        }
        .map_err(|e| format!("target `{}`: {e}", t.label))?;
        targets.push(encoded);
    }
    let rest =
        target_from_observation(model, &job.rest_image, None, &device).map_err(|e| format!("rest image: {e}"))?;
    let latent_std = model
        .config()
        .trained
        .as_ref()
        .map(|t| t.latent_std as f32)
        .ok_or_else(|| {
            format!(
                "model `{}` carries no training statistics (latent std); train it with `scr train` or set them with `scr import-torch`",
                job.model
            )
        })?;
    let dynamics = FlatDynamics::from_model(model)
        .map_err(|e| e.to_string())?
        .time_scaled(job.speed);
    // Through a controller model, path-tracking plans keep each waypoint a little longer
    // (`ControlSettings::through_actuator` says why).
    let settings = job
        .settings
        .clone()
        .for_actuator(job.actuator.is_some(), model.config().dt);
    let request = PlanRequest {
        settings,
        targets,
        rest,
        rest_pressure: job.rest_pressure.clone(),
        latent_std,
        model: job.model.clone(),
        rig_max_pressure: job.rig_max_pressure,
        rig_max_step_change: job.rig_max_step_change,
        actuator: job.actuator.clone(),
    };
    let plan = make_plan(&dynamics, &request, progress).map_err(|e| e.to_string())?;
    let millis = now_ms() - t0;
    Ok(PlanOutcome {
        plan,
        preview: Vec::new(),
        target_images: job.targets.iter().map(|t| t.image.clone()).collect(),
        rest_image: job.rest_image.clone(),
        latent_targets: request.targets,
        latent_rest: Some(request.rest),
        millis,
        preview_backend: Backend::Cpu,
        preview_ms: (None, None),
        inputs: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::ready_now;
    use scr_core::model::{ModelConfig, TrainedStats};
    use scr_core::twin::{Twin, TwinConfig};

    fn model(preset: &str) -> LatentModel {
        let m = LatentModel::new(ModelConfig::preset(preset).unwrap(), 2, &Device::flex()).unwrap();
        m.with_trained(TrainedStats {
            latent_std: 0.5,
            pressure_range: vec![[0.0, 0.8]; 4],
            motion_envelope: Vec::new(),
            train_preset: "test".into(),
            epochs: 0,
            stabilized: 0,
        })
        .unwrap()
    }

    fn rest() -> Vec<f32> {
        let mut twin = Twin::new(TwinConfig::default(), 0).unwrap();
        twin.observe().image.iter().map(|&v| v as f32 / 255.0).collect()
    }

    #[test]
    fn a_job_plans_and_decodes_a_preview_frame_per_step() {
        let m = model("koopman");
        let rest = rest();
        let drawn: Vec<f32> = rest
            .iter()
            .enumerate()
            .map(|(i, v)| if i % 32 > 20 { 0.8 } else { *v })
            .collect();
        let mut settings = ControlSettings::preset("dynamic_fast").unwrap();
        settings.optimiser.iterations = 4;
        let job = PlanJob {
            model: "koopman".into(),
            settings,
            targets: vec![
                TargetImage {
                    label: "drawn".into(),
                    image: drawn.clone(),
                    neighbours: None,
                },
                TargetImage {
                    label: "state".into(),
                    image: rest.clone(),
                    neighbours: Some((rest.clone(), drawn.clone())),
                },
            ],
            rest_image: rest.clone(),
            rest_pressure: vec![0.001; 4],
            rig_max_pressure: 0.9,
            rig_max_step_change: Some(0.01),
            preview_backend: None,
            actuator: None,
            speed: 1.0,
        };
        let mut calls = Vec::new();
        let out = run_job(
            &m,
            &job,
            &mut |d, t| {
                calls.push((d, t));
                true
            },
            &|| 0.0,
        )
        .unwrap();
        assert_eq!(out.plan.pressures.len(), 150);
        assert_eq!(
            job.check_length(30_000, 0.02),
            Ok(150),
            "the length is known before optimising"
        );
        // A rig that takes fewer steps refuses the job before it is optimised, and says
        // what to shorten; a long setpoint hold likewise.
        let e = job.check_length(100, 0.02).unwrap_err();
        assert!(
            e.contains("150 steps (3.0 s)") && e.contains("at most 100 (2.0 s)") && e.contains("the duration"),
            "{e}"
        );
        let mut hold = job.clone();
        hold.settings = ControlSettings::preset("setpoint_normal").unwrap();
        hold.settings.horizon = 50_000; // 1000 s per target
        let e = hold.check_length(30_000, 0.02).unwrap_err();
        assert!(e.contains("150000 steps") && e.contains("the hold per target"), "{e}");
        // Another preview backend asks for the same plan; any other input does not.
        let same = PlanJob {
            preview_backend: Some(Backend::Cpu),
            ..job.clone()
        };
        assert!(job.same_inputs(&same));
        let other_model = PlanJob {
            model: "von".into(),
            ..job.clone()
        };
        let fewer_targets = PlanJob {
            targets: job.targets[..1].to_vec(),
            ..job.clone()
        };
        let lower_limit = PlanJob {
            rig_max_pressure: 0.3,
            ..job.clone()
        };
        let through = PlanJob {
            actuator: Some(scr_core::actuator::ActuatorModel::ideal(4, 0.02)),
            ..job.clone()
        };
        let slower = PlanJob {
            speed: 0.95,
            ..job.clone()
        };
        for changed in [other_model, fewer_targets, lower_limit, through, slower] {
            assert!(!job.same_inputs(&changed), "{changed:?}");
        }
        // The rig's rate limit holds for every step (from the fixed first input on).
        let du = out
            .plan
            .pressures
            .windows(2)
            .flat_map(|w| w[0].iter().zip(&w[1]).map(|(a, b)| (b - a).abs()))
            .fold(0.0f32, f32::max);
        assert!(du <= 0.01 + 1e-6, "largest change {du}");
        assert!(out.preview.is_empty(), "the preview is decoded by the caller");
        let preview = ready_now(decode_preview(&m, &out.plan.latent, &Device::flex()))
            .unwrap()
            .unwrap();
        assert_eq!(preview.len(), 150 * 1024);
        assert_eq!(calls.last(), Some(&(4, 4)));
        // The preview frames are the model's decodes of the plan's latent path.
        let l = m.config().latent_dim;
        let z = tensor(out.plan.latent[77][..l].to_vec(), [1, l], &Device::flex());
        let frame: Vec<u8> = m
            .decode(z)
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .unwrap()
            .iter()
            .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
            .collect();
        assert_eq!(&preview[77 * 1024..78 * 1024], &frame[..]);
        // Cancel.
        let e = run_job(&m, &job, &mut |d, _| d < 2, &|| 0.0).unwrap_err();
        assert_eq!(e, "cancelled");
        // An empty drawing is refused with the target's name.
        let mut bad = job.clone();
        bad.targets[0].image = vec![0.3; 1024];
        let e = run_job(&m, &bad, &mut |_, _| true, &|| 0.0).unwrap_err();
        assert!(e.contains("target `drawn`") && e.contains("empty"), "{e}");
        // A model without training statistics cannot plan (no latent std).
        let raw = LatentModel::new(ModelConfig::preset("koopman").unwrap(), 2, &Device::flex()).unwrap();
        let e = run_job(&raw, &job, &mut |_, _| true, &|| 0.0).unwrap_err();
        assert!(e.contains("latent std"), "{e}");
    }

    #[test]
    fn a_job_at_the_rigs_speed_plans_the_time_scaled_model() {
        let m = model("koopman");
        let rest = rest();
        let drawn: Vec<f32> = rest
            .iter()
            .enumerate()
            .map(|(i, v)| if i % 32 > 20 { 0.8 } else { *v })
            .collect();
        let mut settings = ControlSettings::preset("dynamic_fast").unwrap();
        settings.optimiser.iterations = 4;
        let target = TargetImage {
            label: "drawn".into(),
            image: drawn,
            neighbours: None,
        };
        let job = PlanJob {
            model: "koopman".into(),
            settings,
            targets: vec![target],
            rest_image: rest.clone(),
            rest_pressure: vec![0.001; 4],
            rig_max_pressure: 0.9,
            rig_max_step_change: Some(0.05),
            preview_backend: None,
            actuator: Some(scr_core::actuator::ActuatorModel::ideal(4, 0.02)),
            speed: 0.9,
        };
        let slow = run_job(&m, &job, &mut |_, _| true, &|| 0.0).unwrap();
        let own = run_job(
            &m,
            &PlanJob {
                speed: 1.0,
                ..job.clone()
            },
            &mut |_, _| true,
            &|| 0.0,
        )
        .unwrap();
        assert_ne!(
            slow.plan.pressures, own.plan.pressures,
            "the speed reaches the optimiser"
        );
        // The same problem handed to the core planner on the time-scaled model.
        let device = Device::flex();
        let target = target_from_drawing(&m, &job.targets[0].image, &device).unwrap();
        let request = PlanRequest {
            settings: job.settings.clone().for_actuator(true, m.config().dt),
            targets: vec![target],
            rest: target_from_observation(&m, &rest, None, &device).unwrap(),
            rest_pressure: job.rest_pressure.clone(),
            latent_std: m.config().trained.as_ref().unwrap().latent_std as f32,
            model: "koopman".into(),
            rig_max_pressure: 0.9,
            rig_max_step_change: Some(0.05),
            actuator: job.actuator.clone(),
        };
        let dynamics = FlatDynamics::from_model(&m).unwrap().time_scaled(0.9);
        let direct = make_plan(&dynamics, &request, &mut |_, _| true).unwrap();
        assert_eq!(slow.plan.pressures, direct.pressures);
        // An older page's job (no `speed`) plans at the model's own speed.
        let mut v = serde_json::to_value(&job).unwrap();
        v.as_object_mut().unwrap().remove("speed");
        assert_eq!(serde_json::from_value::<PlanJob>(v).unwrap().speed, 1.0);
    }

    #[test]
    fn a_preview_decodes_a_small_first_batch_then_full_ones_covering_every_frame() {
        assert_eq!(preview_batches(0), vec![]);
        assert_eq!(preview_batches(5), vec![(0, 5)]);
        assert_eq!(preview_batches(150), vec![(0, 8), (8, 64), (72, 64), (136, 14)]);
        let n = 1000;
        let b = preview_batches(n);
        assert_eq!(b.iter().map(|&(_, c)| c).sum::<usize>(), n);
        assert!(b.windows(2).all(|w| w[0].0 + w[0].1 == w[1].0), "contiguous");
    }
}
