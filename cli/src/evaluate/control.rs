//! `scr evaluate control`: open-loop control on a rig, scored as the paper (Sec. V-B, Fig. 4a).
//!
//! For each model and trajectory: encode the targets with the model's own encoder, plan with the
//! trajectory's preset (projected onto the rig's limits), execute the plan open loop, and score
//! the executed camera frames (image MSE at the plan's evaluation steps, tip error where the
//! target's true tip is known). The baseline is what holding rest would score.

use std::time::Instant;

use anyhow::{Context, bail};
use burn::prelude::*;
use scr_core::control::targets::target_from_observation;
use scr_core::control::{FlatDynamics, Plan, PlanRequest, REST_PRESSURE, make_plan};
use scr_core::evaluation::score::{Tips, score_execution};
use scr_core::library::{EntryKind, Trajectory};
use scr_core::model::LatentModel;
use scr_core::model::params::tensor;
use serde::{Deserialize, Serialize};

use super::cells::{Cells, Outcome};
use super::rig::{BridgeRig, Rig, Run, TwinRig};
use super::{Common, TargetSet, load_models, load_sets, out_dir, progress};

/// One model on one trajectory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControlCell {
    /// Model name.
    pub model: String,
    /// Trajectory type (its preset).
    pub kind: String,
    /// Trajectory name.
    pub trajectory: String,
    /// Image MSE of the executed frames to the targets (the paper's score).
    pub image_mse: f64,
    /// What staying at rest would score at the same steps.
    pub baseline_mse: f64,
    /// Frames scored.
    pub frames: usize,
    /// Mean tip error, mm, where the targets carry the true tip.
    pub tip_error_mm: Option<f64>,
    /// Plan length, steps.
    pub steps: usize,
    /// Steps clipped to the rig's rate limit.
    pub rate_limited_steps: usize,
    /// Wall time of planning, s.
    pub plan_s: f64,
    /// Wall time of the execution, s.
    pub exec_s: f64,
    /// Wall time of scoring, s.
    pub score_s: f64,
}

/// What a Fig. 5 panel needs of one run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Trace {
    /// Model name.
    pub model: String,
    /// Trajectory type.
    pub kind: String,
    /// Trajectory name.
    pub trajectory: String,
    /// Image side.
    pub side: usize,
    /// `(step, target image)` at the end of each target's scored run of steps.
    pub targets: Vec<(usize, Vec<f32>)>,
    /// The executed frames at those steps.
    pub executed: Vec<Vec<u8>>,
    /// Predicted latent positions after each step.
    pub predicted: Vec<Vec<f32>>,
    /// Latent positions encoded from the executed frames after each step.
    pub encoded: Vec<Vec<f32>>,
    /// Commanded pressures per step, bar.
    pub commanded: Vec<Vec<f64>>,
    /// Measured pressures per step, bar.
    pub measured: Vec<Vec<f64>>,
}

/// The model whose runs the Fig. 5 panels show: the VON when it is evaluated, as the paper.
pub fn figure_model(names: &[String]) -> Option<String> {
    names.iter().find(|n| *n == "von").or(names.first()).cloned()
}

/// The trajectories of a set a run evaluates (`--quick`: the first).
pub fn chosen(set: &TargetSet, quick: bool) -> &[Trajectory] {
    let t = &set.library.trajectories;
    if quick { &t[..1] } else { t }
}

/// `scr evaluate control`.
pub fn run(common: &Common, bridge: Option<&str>) -> anyhow::Result<()> {
    out_dir(&common.out)?;
    let models = load_models(&common.models)?;
    let sets = load_sets(&common.targets)?;
    let mut rig: Box<dyn Rig> = match bridge {
        Some(url) => Box::new(BridgeRig::connect(url)?),
        None => Box::new(TwinRig::new(common.twin()?, common.seed)),
    };
    let study = if bridge.is_some() { "control_bridge" } else { "control" };
    let cells = Cells::new(&common.out, study)?;
    cells.pin(&match &common.actuator {
        Some(p) => format!("actuator {}", p.display()),
        None => "no actuator model".into(),
    })?;
    let rest = common.rest_image()?;
    let names: Vec<String> = models.iter().map(|m| m.name.clone()).collect();
    let fig_model = figure_model(&names);
    let total: usize = models.len() * sets.iter().map(|s| chosen(s, common.quick).len()).sum::<usize>();
    let bar = progress(total, &format!("control on {}", rig.describe()));
    let (mut done, mut failed) = (0, 0);
    for m in &models {
        for set in &sets {
            for (k, traj) in chosen(set, common.quick).iter().enumerate() {
                let key = format!("{}__{}", m.name, traj.name);
                bar.inc(1);
                if cells.done::<ControlCell>(&key).is_some() {
                    done += 1;
                    continue;
                }
                let want_trace = k == 0 && fig_model.as_deref() == Some(&m.name);
                let result = m
                    .model
                    .as_ref()
                    .map_err(|e| anyhow::anyhow!("the model does not load: {e}"))
                    .and_then(|model| {
                        cell(model, &m.name, set, traj, &rest, rig.as_mut(), common)
                    });
                let outcome = match result {
                    Ok((c, trace)) => {
                        if want_trace {
                            let tc = Cells::new(&common.out, &format!("{study}_traces"))?;
                            tc.put(&traj.design.preset, &Outcome { value: Some(trace), failed: None })?;
                        }
                        done += 1;
                        Outcome { value: Some(c), failed: None }
                    }
                    Err(e) => {
                        failed += 1;
                        bar.println(format!("{key}: failed: {e:#}"));
                        Outcome { value: None, failed: Some(format!("{e:#}")) }
                    }
                };
                cells.put(&key, &outcome)?;
            }
        }
    }
    bar.finish_and_clear();
    println!("control ({}): {done} cells done, {failed} failed", rig.describe());
    super::report::write_all(&common.out)?;
    Ok(())
}

/// A target as the planner and the scoring need it.
struct Target {
    image: Vec<f32>,
    neighbours: Option<(Vec<f32>, Vec<f32>)>,
    tip: Option<[f64; 2]>,
}

fn target_images(traj: &Trajectory, set: &TargetSet, model: &LatentModel) -> anyhow::Result<Vec<Target>> {
    let c = model.config();
    let want = [c.channels, c.resolution, c.resolution];
    traj.design
        .items
        .iter()
        .map(|item| {
            let e = set.library.get(item.entry).context("a trajectory names a missing entry")?;
            if e.shape() != want {
                bail!(
                    "target set `{}` has {:?} images (channels, height, width), the model expects {want:?}",
                    set.name,
                    e.shape()
                );
            }
            let tip = match &e.kind {
                EntryKind::Observation { tip_xy, .. } => *tip_xy,
                _ => None,
            };
            Ok(Target { image: e.image().to_vec(), neighbours: e.neighbours().map(|(p, n)| (p.to_vec(), n.to_vec())), tip })
        })
        .collect()
}

/// Plans, executes and scores one trajectory.
fn cell(
    model: &LatentModel,
    name: &str,
    set: &TargetSet,
    traj: &Trajectory,
    rest_image: &[f32],
    rig: &mut dyn Rig,
    common: &Common,
) -> anyhow::Result<(ControlCell, Trace)> {
    let device = Device::flex();
    let cfg = model.config();
    let targets = target_images(traj, set, model)?;
    let mut settings = traj.design.settings().map_err(anyhow::Error::msg)?;
    settings.optimiser.seed = common.seed;
    if common.quick {
        settings.optimiser.iterations = settings.optimiser.iterations.min(30);
    }
    let limits = rig.limits();
    let rig_max = limits.max_pressure.iter().copied().fold(f64::INFINITY, f64::min);
    settings.optimiser.u_max = settings.optimiser.u_max.min(rig_max);
    let t0 = Instant::now();
    let mut latent_targets = Vec::with_capacity(targets.len());
    for (k, t) in targets.iter().enumerate() {
        let nb = t.neighbours.as_ref().map(|(p, n)| (p.as_slice(), n.as_slice()));
        latent_targets.push(target_from_observation(model, &t.image, nb, &device).with_context(|| format!("target {}", k + 1))?);
    }
    let request = PlanRequest {
        settings,
        targets: latent_targets,
        rest: target_from_observation(model, rest_image, None, &device)?,
        rest_pressure: vec![REST_PRESSURE; cfg.actuation_dim],
        latent_std: cfg.trained.as_ref().map(|t| t.latent_std as f32).unwrap_or(1.0),
        model: name.to_owned(),
        rig_max_pressure: rig_max,
        rig_max_step_change: Some(limits.max_step_change),
        actuator: common.actuator(cfg.actuation_dim)?,
    };
    let dynamics = FlatDynamics::<f32>::from_model(model)?;
    let plan = make_plan(&dynamics, &request, &mut |_, _| true)?;
    if plan.pressures.len() > limits.max_steps {
        bail!("the plan has {} steps, the rig takes at most {}", plan.pressures.len(), limits.max_steps);
    }
    let plan_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let run = rig.run(&format!("{name}-{}", traj.name), &plan.pressures)?;
    let exec_s = t1.elapsed().as_secs_f64();
    let t2 = Instant::now();
    let images: Vec<Vec<f32>> = targets.iter().map(|t| t.image.clone()).collect();
    let tips: Vec<Option<[f64; 2]>> = targets.iter().map(|t| t.tip).collect();
    let rest_frame: Vec<f32> = run.frames.first().map(|f| f.iter().map(|&v| v as f32 / 255.0).collect()).unwrap_or_else(|| rest_image.to_vec());
    let score = score_execution(
        &plan,
        &images,
        &rest_frame,
        &run.frames,
        run.tips.as_deref().map(|t| Tips { run: t, targets: &tips, rest: t.first().copied() }),
    )?;
    let still = vec![run.frames.first().cloned().unwrap_or_default(); run.frames.len()];
    let baseline = score_execution(&plan, &images, &rest_frame, &still, None)?;
    let score_s = t2.elapsed().as_secs_f64();
    let trace = trace(model, name, traj, &plan, &images, &run)?;
    Ok((
        ControlCell {
            model: name.to_owned(),
            kind: traj.design.preset.clone(),
            trajectory: traj.name.clone(),
            image_mse: score.image_mse,
            baseline_mse: baseline.image_mse,
            frames: score.frames,
            tip_error_mm: score.tip_error_mm,
            steps: plan.pressures.len(),
            rate_limited_steps: plan.rate_limited_steps,
            plan_s,
            exec_s,
            score_s,
        },
        trace,
    ))
}

/// The Fig. 5 material of a run: targets and executed frames where each target's scored run
/// of steps ends, predicted against encoded latents, commanded against measured pressures.
fn trace(model: &LatentModel, name: &str, traj: &Trajectory, plan: &Plan, images: &[Vec<f32>], run: &Run) -> anyhow::Result<Trace> {
    let cfg = model.config();
    let l = cfg.latent_dim;
    let side = cfg.resolution;
    let rest = run.frames.first().map(|f| f.iter().map(|&v| v as f32 / 255.0).collect::<Vec<f32>>()).unwrap_or_default();
    let mut targets = Vec::new();
    let mut executed = Vec::new();
    for (i, &(j, k)) in plan.evaluation.iter().enumerate() {
        let last_of_run = plan.evaluation.get(i + 1).is_none_or(|n| n.1 != k);
        if last_of_run && let Some(f) = run.frames.get(j) {
            let img = k.and_then(|k| images.get(k).cloned()).unwrap_or_else(|| rest.clone());
            targets.push((j, img));
            executed.push(f.clone());
        }
    }
    let n = run.frames.len().saturating_sub(1);
    let encoded = if n > 0 {
        let pixels: Vec<f32> = run.frames[1..].iter().flatten().map(|&v| v as f32 / 255.0).collect();
        let (mu, _) = model.encode(tensor(pixels, [n, cfg.channels, side, side], &Device::flex()))?;
        let v = mu.into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default();
        v.chunks(l).map(<[f32]>::to_vec).collect()
    } else {
        Vec::new()
    };
    Ok(Trace {
        model: name.to_owned(),
        kind: traj.design.preset.clone(),
        trajectory: traj.name.clone(),
        side,
        targets,
        executed,
        predicted: plan.latent.iter().map(|s| s[..l].to_vec()).collect(),
        encoded,
        commanded: run.commanded.iter().skip(1).cloned().collect(),
        measured: run.measured.iter().skip(1).cloned().collect(),
    })
}
