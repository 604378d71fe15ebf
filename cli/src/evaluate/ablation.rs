//! `scr evaluate ablation`: the paper's indicator of open-loop setpoint control without
//! hardware (Sec. V-C, Fig. 4b), for the six models and the seven ablation VONs:
//!
//! * **pressure MAE**: for each of (up to) 50 static states of the step validation recording,
//!   plan from rest with the `setpoint_normal` preset to the encoded state; the pressure the
//!   plan holds at the end of that segment against the recorded pressure, in kPa;
//! * **multi-step image MSE**: rollouts from 50 validation windows driven by the recorded
//!   pressures, the mean over the first 0.5 s (and 1 s).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use burn::prelude::*;
use scr_core::control::targets::target_from_observation;
use scr_core::control::{ControlSettings, FlatDynamics, PlanRequest, REST_PRESSURE, make_plan};
use scr_core::data::Recording;
use scr_core::evaluation::score::pressure_mae_kpa;
use scr_core::model::LatentModel;
use scr_core::train::data::Dataset;
use scr_core::train::eval::{EvalSettings, evaluate};
use serde::{Deserialize, Serialize};

use super::cells::{Cells, Outcome};
use super::{Common, load_models, out_dir, progress};

/// One model's ablation metrics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AblationCell {
    /// Model name.
    pub model: String,
    /// `main` (the six) or `ablation`.
    pub group: String,
    /// Mean pressure MAE of the planned setpoints, kPa.
    pub pressure_mae_kpa: f64,
    /// Setpoints planned.
    pub setpoints: usize,
    /// Multi-step image MSE over the first 0.5 s.
    pub multi_step_mse: f64,
    /// The same over 1 s.
    pub multi_step_mse_1s: f64,
    /// Validation windows.
    pub windows: usize,
    /// Wall time, s.
    pub wall_s: f64,
}

/// `scr evaluate ablation`.
pub fn run(common: &Common, ablations: &[PathBuf]) -> anyhow::Result<()> {
    out_dir(&common.out)?;
    let mut models: Vec<(super::NamedModel, &str)> =
        load_models(&common.models)?.into_iter().map(|m| (m, "main")).collect();
    let present: Vec<PathBuf> = ablations.iter().filter(|p| p.exists()).cloned().collect();
    if present.len() < ablations.len() {
        println!(
            "ablation models not found in {:?}: train them with ./train_models.sh --ablations",
            ablations.iter().filter(|p| !p.exists()).collect::<Vec<_>>()
        );
    }
    if !present.is_empty() {
        models.extend(load_models(&present)?.into_iter().map(|m| (m, "ablation")));
    }
    let (rec, static_set) = common.step_recording()?;
    let rest = common.rest_image()?;
    let cells = Cells::new(&common.out, "ablation")?;
    for (m, _) in &models {
        let key = super::cells::key_part(&m.name);
        if cells.refresh(&m.name, &m.digest, |k| k == key)? > 0 {
            println!(
                "{}: the model file changed, its ablation cell is evaluated again",
                m.name
            );
        }
    }
    let bar = progress(models.len(), "ablation: setpoint pressure MAE and multi-step MSE");
    for (m, group) in &models {
        bar.inc(1);
        if cells.done::<AblationCell>(&m.name).is_some() {
            continue;
        }
        let result = m
            .model
            .as_ref()
            .map_err(|e| anyhow::anyhow!("the model does not load: {e}"))
            .and_then(|model| cell(model, &m.name, group, &rec, &static_set, &rest, common));
        let outcome = match result {
            Ok(c) => Outcome {
                value: Some(c),
                failed: None,
            },
            Err(e) => {
                bar.println(format!("{}: failed: {e:#}", m.name));
                Outcome {
                    value: None,
                    failed: Some(format!("{e:#}")),
                }
            }
        };
        cells.put(&m.name, &outcome)?;
    }
    bar.finish_and_clear();
    Ok(())
}

fn cell(
    model: &LatentModel,
    name: &str,
    group: &str,
    rec: &Recording,
    static_set: &Recording,
    rest: &[f32],
    common: &Common,
) -> anyhow::Result<AblationCell> {
    let start = Instant::now();
    let device = Device::flex();
    let cfg = model.config();
    let n = static_set.len().min(if common.quick { 5 } else { 50 });
    let m = static_set.actuation_dim;
    let mut settings = ControlSettings::preset("setpoint_normal")?;
    settings.optimiser.seed = common.seed;
    if common.quick {
        settings.optimiser.iterations = 30;
    }
    let dynamics = FlatDynamics::<f32>::from_model(model)?;
    let rest_target = target_from_observation(model, rest, None, &device)?;
    let mut total = 0.0;
    for i in 0..n {
        let image = static_set.frames.frame_f32(i);
        let target =
            target_from_observation(model, &image, None, &device).with_context(|| format!("static state {i}"))?;
        let request = PlanRequest {
            settings: settings.clone(),
            targets: vec![target],
            rest: rest_target.clone(),
            rest_pressure: vec![REST_PRESSURE; cfg.actuation_dim],
            latent_std: cfg.trained.as_ref().map(|t| t.latent_std as f32).unwrap_or(1.0),
            model: name.to_owned(),
            rig_max_pressure: 2.0,
            rig_max_step_change: Some(0.1),
            actuator: None,
        };
        let plan = make_plan(&dynamics, &request, &mut |_, _| true)?;
        // The pressure held at the end of the segment to the target (before the return to rest).
        let held = &plan.pressures[settings.horizon - 1];
        let truth: Vec<f32> = static_set.pressure[i * m..(i + 1) * m]
            .iter()
            .map(|&p| p as f32)
            .collect();
        total += pressure_mae_kpa(held, &truth)?;
    }
    let data = Dataset::new(rec, cfg, "the step recording")?;
    let eval = evaluate(
        model,
        &data,
        0..data.len,
        None,
        &EvalSettings {
            windows: if common.quick { 5 } else { 50 },
            horizons: vec![25, 50],
            hold_states: 0,
            hold_steps: 0,
        },
    )?;
    let at = |h: usize| eval.multi_step.iter().find(|(s, _)| *s == h).map_or(f64::NAN, |x| x.1);
    Ok(AblationCell {
        model: name.to_owned(),
        group: group.to_owned(),
        pressure_mae_kpa: total / n.max(1) as f64,
        setpoints: n,
        multi_step_mse: at(25),
        multi_step_mse_1s: at(50),
        windows: eval.windows,
        wall_s: start.elapsed().as_secs_f64(),
    })
}
