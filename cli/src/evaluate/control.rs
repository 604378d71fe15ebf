//! `scr evaluate control`: open-loop control on a rig, scored as the paper (Sec. V-B, Fig. 4a).
//!
//! For each model and trajectory: encode the targets with the model's own encoder, plan with the
//! trajectory's preset (projected onto the rig's limits), execute the plan open loop, and score
//! the executed camera frames (image MSE at the plan's evaluation steps, tip error where the
//! target's true tip is known). The baseline is what holding rest would score.

use std::time::Instant;

use anyhow::{Context, bail};
use burn::prelude::*;
use scr_core::control::mpc::{Tracker, TrackerConfig};
use scr_core::control::targets::target_from_observation;
use scr_core::control::{FlatDynamics, Plan, PlanRequest, REST_PRESSURE, make_plan};
use scr_core::evaluation::score::{ControlScore, Tips, score_execution};
use scr_core::library::{EntryKind, Trajectory};
use scr_core::model::LatentModel;
use scr_core::model::params::tensor;
use scr_core::protocol::Limits;
use serde::{Deserialize, Serialize};

use super::cells::{Cells, Outcome};
use super::rig_controller::{Learned, RigController};
use super::runner::{Amends, BridgeRunner, Controller, PlanRunner, Run};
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
    /// Closed loop (`--closed-loop`): how the re-plans went.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closed_loop: Option<LoopStats>,
}

/// What a closed-loop run did.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopStats {
    /// Re-plans made.
    pub replans: usize,
    /// Amendments taken, late and refused by the rig.
    pub amends: Amends,
    /// Mean and largest re-plan time (encode + estimate + optimise), ms.
    pub replan_ms: (f64, f64),
    /// The input gain the tracker re-planned with at the end (`input_gains`; 1: the model's).
    #[serde(default = "one")]
    pub input_gain: f64,
    /// The robot's speed against the model as learned, as the tracker re-planned at the end:
    /// the plan's speed (`--model-speeds`) times the observers' choice (`time_scales`).
    #[serde(default = "one")]
    pub time_scale: f64,
    /// The pressure controller the plan and its re-plans went through, where the loop learned
    /// it from the runs before (`RigController::Learned`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learned_controller: Option<Learned>,
}

fn one() -> f64 {
    1.0
}

/// The closed loop of one run: encode each frame, estimate, re-plan when due.
struct TrackLoop<'a> {
    model: &'a LatentModel,
    tracker: Tracker,
    replan_ms: Vec<f64>,
}

impl Controller for TrackLoop<'_> {
    fn frame(&mut self, k: usize, frame: &[u8], measured: &[f64]) -> anyhow::Result<Option<(usize, Vec<Vec<f32>>)>> {
        let t0 = Instant::now();
        self.tracker
            .measured(k, &measured.iter().map(|&p| p as f32).collect::<Vec<f32>>())?;
        let c = self.model.config();
        let pixels: Vec<f32> = frame.iter().map(|&v| v as f32 / 255.0).collect();
        if pixels.len() != c.channels * c.resolution * c.resolution {
            bail!(
                "a camera frame of {} pixels, the model takes {}x{}",
                pixels.len(),
                c.resolution,
                c.resolution
            );
        }
        let (mu, _) = self.model.encode(tensor(
            pixels,
            [1, c.channels, c.resolution, c.resolution],
            &Device::flex(),
        ))?;
        let z = mu.into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default();
        self.tracker.observe(k, &z)?;
        if !self.tracker.due(k) {
            return Ok(None);
        }
        let amendment = self.tracker.replan()?;
        let d: f32 = self.tracker.disturbance().iter().map(|v| v * v).sum::<f32>().sqrt();
        tracing::debug!(
            "re-plan at step {k}: |d| {d:.4}, input gain {}, speed {}, window cost before and after {:?}",
            self.tracker.input_gain(),
            self.tracker.time_scale(),
            amendment.as_ref().map(|a| a.cost)
        );
        self.replan_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        Ok(amendment.map(|a| (a.from_step, a.pressures)))
    }

    fn answered(&mut self, answer: scr_core::control::lead::AmendAnswer) {
        self.tracker.answered(answer);
    }
}

fn twin_dt() -> f64 {
    scr_core::control::DT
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
    /// The model's step, s (traces cached before it was stored: the twin's).
    #[serde(default = "twin_dt")]
    pub dt: f64,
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

/// `scr evaluate control`; a closed loop without `--actuator` learns the rig's controller
/// from its runs where `learn` ([`RigController`]).
pub fn run(common: &Common, bridge: Option<&str>, closed: Option<&TrackerConfig>, learn: bool) -> anyhow::Result<()> {
    out_dir(&common.out)?;
    // A bad speeds file stops the run before anything else is read.
    let speeds = common.model_speeds()?;
    let models = load_models(&common.models)?;
    let sets = load_sets(&common.targets)?;
    let mut rig: Box<dyn PlanRunner> = match bridge {
        Some(url) => Box::new(BridgeRunner::connect(url)?),
        None => common.in_process_rig()?,
    };
    super::check_formats(&models, rig.format(), &rig.describe())?;
    let study = study_name(bridge.is_some(), closed.is_some());
    let cells = Cells::new(&common.out, study)?;
    // An actuator model that cannot be read is refused here, not once per cell.
    let mut controller = rig_controller(
        common,
        &rig.limits(),
        closed.is_some() && learn,
        &common.out.join(format!("{study}_controller.json")),
    )?;
    let mut pinned = match (&common.actuator, &controller) {
        (Some(p), _) => format!("actuator {}", p.display()),
        (None, RigController::Learned { .. }) => "actuator learned from the runs".into(),
        (None, _) => "no actuator model".into(),
    };
    // Each model's speed, looked up (and a missing one warned about) once.
    let model_speed: Vec<f64> = models
        .iter()
        .map(|m| crate::inputs::speed_of(speeds.as_ref(), &m.name, &m.digest))
        .collect();
    if speeds.is_some() {
        let each: Vec<String> = models
            .iter()
            .zip(&model_speed)
            .map(|(m, r)| format!("{} {r:.4}", m.name))
            .collect();
        pinned.push_str(&format!("; model speeds {}", each.join(", ")));
    }
    if let Some(t) = closed {
        pinned.push_str(&format!("; closed loop {}", serde_json::to_string(t)?));
    }
    if let crate::rig_spec::RigSpec::Model(path) = &common.rig
        && bridge.is_none()
    {
        pinned.push_str(&format!("; model rig {}", path.display()));
    }
    cells.pin(&pinned)?;
    if let Some(said) = controller.warm_up(rig.as_mut())? {
        println!("{said}");
    }
    for m in &models {
        let prefix = format!("{}__", super::cells::key_part(&m.name));
        let n = cells.refresh(&m.name, &m.digest, |k| k.starts_with(&prefix))?;
        if n > 0 {
            println!(
                "{}: the model file changed, its {n} cached cells are evaluated again",
                m.name
            );
        }
    }
    let rest = common.rest_image()?;
    let names: Vec<String> = models.iter().map(|m| m.name.clone()).collect();
    let fig_model = figure_model(&names);
    let total: usize = models.len() * sets.iter().map(|s| chosen(s, common.quick).len()).sum::<usize>();
    let bar = progress(total, &format!("control on {}", rig.describe()));
    let (mut done, mut failed) = (0, 0);
    for (m, &speed) in models.iter().zip(&model_speed) {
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
                        let rest = super::rest_for(model, &rest);
                        let job = Job {
                            model,
                            name: &m.name,
                            set,
                            traj,
                            rest_image: &rest,
                            speed,
                        };
                        cell(&job, rig.as_mut(), common, &mut controller, closed)
                    });
                let outcome = match result {
                    Ok((c, trace)) => {
                        if want_trace {
                            let tc = Cells::new(&common.out, &format!("{study}_traces"))?;
                            tc.put(
                                &traj.design.preset,
                                &Outcome {
                                    value: Some(trace),
                                    failed: None,
                                },
                            )?;
                        }
                        done += 1;
                        Outcome {
                            value: Some(c),
                            failed: None,
                        }
                    }
                    Err(e) => {
                        failed += 1;
                        bar.println(format!("{key}: failed: {e:#}"));
                        Outcome {
                            value: None,
                            failed: Some(format!("{e:#}")),
                        }
                    }
                };
                cells.put(&key, &outcome)?;
            }
        }
    }
    bar.finish_and_clear();
    println!("control ({}): {done} cells done, {failed} failed", rig.describe());
    Ok(())
}

/// The plans' controller model: `--actuator`'s, else learned from the runs at `file` where
/// `learn`, else none.
pub fn rig_controller(
    common: &Common,
    limits: &Limits,
    learn: bool,
    file: &std::path::Path,
) -> anyhow::Result<RigController> {
    Ok(match common.actuator(limits.max_pressure.len())? {
        Some(a) => RigController::Given(a),
        None if learn => RigController::learning(file, limits.max_pressure.len(), limits.dt)?,
        None => RigController::None,
    })
}

/// The cells' study: open or closed loop, in-process or through a bridge.
pub fn study_name(bridge: bool, closed: bool) -> &'static str {
    match (bridge, closed) {
        (false, false) => "control",
        (true, false) => "control_bridge",
        (false, true) => "control_closed",
        (true, true) => "control_bridge_closed",
    }
}

/// A target as the planner and the scoring need it.
pub struct Target {
    pub image: Vec<f32>,
    pub neighbours: Option<(Vec<f32>, Vec<f32>)>,
    pub tip: Option<[f64; 2]>,
}

pub fn target_images(traj: &Trajectory, set: &TargetSet, model: &LatentModel) -> anyhow::Result<Vec<Target>> {
    let c = model.config();
    let want = [c.channels, c.resolution, c.resolution];
    traj.design
        .items
        .iter()
        .map(|item| {
            let e = set
                .library
                .get(item.entry)
                .context("a trajectory names a missing entry")?;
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
            Ok(Target {
                image: e.image().to_vec(),
                neighbours: e.neighbours().map(|(p, n)| (p.to_vec(), n.to_vec())),
                tip,
            })
        })
        .collect()
}

/// One trajectory for one model: what a cell plans, runs and scores.
pub struct Job<'a> {
    /// The model.
    pub model: &'a LatentModel,
    /// Its name (file stem).
    pub name: &'a str,
    /// The target set the trajectory is from.
    pub set: &'a TargetSet,
    /// The trajectory.
    pub traj: &'a Trajectory,
    /// The rest observation the plan starts from (and the score falls back to).
    pub rest_image: &'a [f32],
    /// The speed the model plans at (`--model-speeds`; 1: as learned).
    pub speed: f64,
}

/// Plans, executes and scores one trajectory through the rig's controller model as it stands,
/// timing each phase (also `scr track`); the run then goes to the controller's learner.
pub fn cell(
    job: &Job,
    rig: &mut dyn PlanRunner,
    common: &Common,
    controller: &mut RigController,
    closed: Option<&TrackerConfig>,
) -> anyhow::Result<(ControlCell, Trace)> {
    let t0 = Instant::now();
    super::check_trajectory(job.name, job.model, job.set, job.traj)?;
    let targets = target_images(job.traj, job.set, job.model)?;
    let planned = plan_job(job, &targets, &rig.limits(), common, controller.model().cloned())?;
    let plan_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let id = format!("{}-{}", job.name, job.traj.name);
    let (run, mut closed_loop) = execute(job.model, &planned, &id, rig, closed)?;
    let exec_s = t1.elapsed().as_secs_f64();
    if let Some(stats) = closed_loop.as_mut() {
        stats.learned_controller = controller.learned();
    }
    controller.after_run(&run)?;
    let t2 = Instant::now();
    let images: Vec<Vec<f32>> = targets.iter().map(|t| t.image.clone()).collect();
    let (score, baseline) = score_run(&planned.plan, &targets, &images, job.rest_image, &run)?;
    let score_s = t2.elapsed().as_secs_f64();
    let plan = &planned.plan;
    let trace = trace(job.model, job.name, job.traj, plan, &images, &run)?;
    Ok((
        ControlCell {
            model: job.name.to_owned(),
            kind: job.traj.design.preset.clone(),
            trajectory: job.traj.name.clone(),
            image_mse: score.image_mse,
            baseline_mse: baseline.image_mse,
            frames: score.frames,
            tip_error_mm: score.tip_error_mm,
            steps: plan.pressures.len(),
            rate_limited_steps: plan.rate_limited_steps,
            plan_s,
            exec_s,
            score_s,
            closed_loop,
        },
        trace,
    ))
}

/// A plan with what made it (the closed loop re-plans from the same request).
pub struct Planned {
    pub request: PlanRequest,
    pub dynamics: FlatDynamics<f32>,
    pub plan: Plan,
}

/// Encodes the targets and plans the trajectory with its preset, within the rig's limits
/// (u_max capped at the rig's lowest channel limit, the rate limit projected).
pub fn plan_job(
    job: &Job,
    targets: &[Target],
    limits: &Limits,
    common: &Common,
    actuator: Option<scr_core::actuator::ActuatorModel>,
) -> anyhow::Result<Planned> {
    let device = Device::flex();
    let cfg = job.model.config();
    let mut settings = job.traj.design.settings_at(cfg.dt).map_err(anyhow::Error::msg)?;
    settings.optimiser.seed = common.seed;
    if common.quick {
        settings.optimiser.iterations = settings.optimiser.iterations.min(30);
    }
    let rig_max = limits.max_pressure.iter().copied().fold(f64::INFINITY, f64::min);
    settings.optimiser.u_max = settings.optimiser.u_max.min(rig_max);
    let mut latent_targets = Vec::with_capacity(targets.len());
    for (k, t) in targets.iter().enumerate() {
        let nb = t.neighbours.as_ref().map(|(p, n)| (p.as_slice(), n.as_slice()));
        latent_targets.push(
            target_from_observation(job.model, &t.image, nb, &device).with_context(|| format!("target {}", k + 1))?,
        );
    }
    // Through a controller model, path-tracking plans keep each waypoint a little longer
    // (`ControlSettings::through_actuator` says why).
    settings = settings.for_actuator(actuator.is_some(), cfg.dt);
    let request = PlanRequest {
        settings,
        targets: latent_targets,
        rest: target_from_observation(job.model, job.rest_image, None, &device)?,
        rest_pressure: vec![REST_PRESSURE; cfg.actuation_dim],
        latent_std: cfg.trained.as_ref().map(|t| t.latent_std as f32).unwrap_or(1.0),
        model: job.name.to_owned(),
        rig_max_pressure: rig_max,
        rig_max_step_change: Some(limits.max_step_change),
        actuator,
    };
    let dynamics = FlatDynamics::<f32>::from_model(job.model)?.time_scaled(job.speed);
    let plan = make_plan(&dynamics, &request, &mut |_, _| true)?;
    if plan.pressures.len() > limits.max_steps {
        bail!(
            "the plan has {} steps, the rig takes at most {}",
            plan.pressures.len(),
            limits.max_steps
        );
    }
    Ok(Planned {
        request,
        dynamics,
        plan,
    })
}

/// Runs the plan on the rig, open loop or with the tracker amending it.
pub fn execute(
    model: &LatentModel,
    planned: &Planned,
    id: &str,
    rig: &mut dyn PlanRunner,
    closed: Option<&TrackerConfig>,
) -> anyhow::Result<(Run, Option<LoopStats>)> {
    let Some(config) = closed else {
        return Ok((rig.run(id, &planned.plan.pressures)?, None));
    };
    let (request, plan) = (&planned.request, &planned.plan);
    let start: Vec<f32> = request.rest.z.iter().chain(&request.rest.z_dot).copied().collect();
    let u_max = request.settings.optimiser.u_max;
    let max_step = Some(rig.limits().max_step_change);
    let mut tracker = Tracker::new(
        planned.dynamics.clone(),
        plan,
        &start,
        request.latent_std,
        u_max,
        max_step,
        config.clone(),
    )?;
    tracker.aim_at(&plan.evaluation, &request.targets, &request.rest)?;
    if let Some(actuator) = &request.actuator {
        tracker.through_actuator(actuator.clone())?;
    }
    let mut ctl = TrackLoop {
        model,
        tracker,
        replan_ms: Vec::new(),
    };
    let (run, amends) = rig.run_closed(id, &plan.pressures, &mut ctl)?;
    let n = ctl.replan_ms.len();
    let mean = ctl.replan_ms.iter().sum::<f64>() / n.max(1) as f64;
    let max = ctl.replan_ms.iter().copied().fold(0.0, f64::max);
    // The tracker's speeds are relative to the model it was given, which runs at the plan's.
    let time_scale = ctl.tracker.time_scale() * f64::from(planned.dynamics.time_scale);
    let input_gain = ctl.tracker.input_gain();
    Ok((
        run,
        Some(LoopStats {
            replans: n,
            amends,
            replan_ms: (mean, max),
            input_gain,
            time_scale,
            learned_controller: None,
        }),
    ))
}

/// The run's score (the paper's rule) and the rest baseline: what staying at the run's first
/// frame would have scored.
pub fn score_run(
    plan: &Plan,
    targets: &[Target],
    images: &[Vec<f32>],
    rest_image: &[f32],
    run: &Run,
) -> anyhow::Result<(ControlScore, ControlScore)> {
    let tips: Vec<Option<[f64; 2]>> = targets.iter().map(|t| t.tip).collect();
    let rest_frame: Vec<f32> = run
        .frames
        .first()
        .map(|f| f.iter().map(|&v| v as f32 / 255.0).collect())
        .unwrap_or_else(|| rest_image.to_vec());
    let score = score_execution(
        plan,
        images,
        &rest_frame,
        &run.frames,
        run.tips.as_deref().map(|t| Tips {
            run: t,
            targets: &tips,
            rest: t.first().copied(),
        }),
    )?;
    let still = vec![run.frames.first().cloned().unwrap_or_default(); run.frames.len()];
    let baseline = score_execution(plan, images, &rest_frame, &still, None)?;
    Ok((score, baseline))
}

/// The Fig. 5 material of a run: targets and executed frames where each target's scored run
/// of steps ends, predicted against encoded latents, commanded against measured pressures.
fn trace(
    model: &LatentModel,
    name: &str,
    traj: &Trajectory,
    plan: &Plan,
    images: &[Vec<f32>],
    run: &Run,
) -> anyhow::Result<Trace> {
    let cfg = model.config();
    let l = cfg.latent_dim;
    let side = cfg.resolution;
    let rest = run
        .frames
        .first()
        .map(|f| f.iter().map(|&v| v as f32 / 255.0).collect::<Vec<f32>>())
        .unwrap_or_default();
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
        dt: cfg.dt,
        targets,
        executed,
        predicted: plan.latent.iter().map(|s| s[..l].to_vec()).collect(),
        encoded,
        commanded: run.commanded.iter().skip(1).cloned().collect(),
        measured: run.measured.iter().skip(1).cloned().collect(),
    })
}
