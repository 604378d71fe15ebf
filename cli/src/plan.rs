//! `scr plan`: optimise a pressure plan for target observations, and optionally execute it
//! open-loop on the physics twin and score it like the paper (image MSE at the waypoints;
//! for setpoints every frame after the initial one).
//!
//! Targets file (`.npz`): `images` uint8 `(K, H, W)` (or float `(K, C, H, W)`) target
//! observations; optional `images_prev` / `images_next` of the same shape give target
//! velocities (encoder JVP along `(next - prev) / 2 dt`); optional `rest` `(H, W)` is the rest
//! observation (default: the model's own rest frame; for a twin-trained file without one, the
//! twin's camera at rest). Every array must hold frames of the model's shape (an RGB model:
//! `(K, 3, H, W)`), or the file is refused. A static set from `scr record --kind static` is a
//! valid targets file.

use std::path::PathBuf;

use anyhow::{Context, bail};
use burn::prelude::*;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use scr_core::control::targets::target_from_observation;
use scr_core::control::{
    CONTROL_PRESETS, ControlSettings, FlatDynamics, Plan, PlanRequest, REST_PRESSURE, evaluation_mse, make_plan,
};
use scr_core::data::{FrameShape, NpzReader};
use scr_core::model::LatentModel;
use scr_core::twin::{Twin, TwinConfig};

use crate::{fsio, models::read_model};

/// Arguments of `scr plan`.
#[derive(Args, Debug)]
#[command(
    after_help = "Example:\n  scr plan --model models/von.scrmodel --targets data/twin_static.npz --preset setpoint_normal --out plan.json --execute-twin"
)]
pub struct PlanArgs {
    /// Model file.
    #[arg(long)]
    model: PathBuf,
    /// Targets `.npz` (see `scr plan --help`).
    #[arg(long)]
    targets: PathBuf,
    /// Control preset: setpoint_normal, setpoint_extrapolated, dynamic_normal, dynamic_fast, upswing, long.
    #[arg(long)]
    preset: String,
    /// Use only the first N targets of the file.
    #[arg(long)]
    limit: Option<usize>,
    /// Scalar latent standard deviation (errors are divided by it). Default: the one the
    /// model file carries from training, else 1.
    #[arg(long)]
    latent_std: Option<f32>,
    /// The rig's largest pressure change per step, bar (the bridge's `--max-step-change`);
    /// the optimised plan is projected onto it. 0 turns the projection off.
    #[arg(long, default_value_t = 0.1)]
    max_step_change: f64,
    /// Seed of the initial control noise (and of the twin).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output plan (JSON, written atomically).
    #[arg(long)]
    out: PathBuf,
    /// Run the plan open-loop on the physics twin and print the image MSE to the targets
    /// (`--execute-rig twin`).
    #[arg(long, conflicts_with = "execute_rig")]
    execute_twin: bool,
    /// Run the plan open-loop on an in-process rig and print the image MSE to the targets:
    /// `twin`, or `model:FILE.scrmodel` (a rig made from a model: a learned model of a robot,
    /// not the robot).
    #[arg(long)]
    execute_rig: Option<crate::rig_spec::RigSpec>,
    /// The twin variant to execute on (TOML, see static/twin/default.toml); default today's twin.
    #[arg(long)]
    twin_config: Option<PathBuf>,
    /// The rig's pressure controller (`scr identify-actuator --out actuator.json`): optimise
    /// the commands through it, so that the measured pressures are the ones the model needs.
    #[arg(long)]
    actuator: Option<PathBuf>,
    /// A speeds file (`scr fit-speed`): plan with the model at the speed fitted for it (by its
    /// file stem) on a recording of the robot.
    #[arg(long)]
    model_speeds: Option<PathBuf>,
}

/// Frames of an array as f32 `[0, 1]`, `(K, per-frame)`, refused by name unless they are
/// `shape` (the model's frames): a file of another camera is never read as this one's.
fn frames(r: &mut NpzReader, key: &str, shape: FrameShape) -> anyhow::Result<Option<Vec<Vec<f32>>>> {
    let Some(a) = r.read_optional(key)? else {
        return Ok(None);
    };
    // `rest` may be one frame without its leading axis (never a stack of targets: three gray
    // targets must not read as one RGB frame).
    let single = a.shape.len() == 2 || (a.shape.len() == 3 && a.shape[0] == shape.channels && shape.channels > 1);
    let a = if key == "rest" && single {
        scr_core::data::Array {
            shape: [vec![1], a.shape].concat(),
            data: a.data,
        }
    } else {
        a
    };
    let f = scr_core::data::recording::frames_from_array(a).with_context(|| format!("`{key}` of the targets file"))?;
    if f.shape() != shape || f.count == 0 {
        bail!(
            "`{key}` holds {} {} frames, the model takes {shape}: give targets of the model's camera",
            f.count,
            f.shape()
        );
    }
    Ok(Some((0..f.count).map(|i| f.frame_f32(i)).collect()))
}

/// The target observations of a targets file (with `--limit`), their neighbour frames if
/// present (for target velocities), and the rest observation (the file's, else the twin's).
struct TargetImages {
    images: Vec<Vec<f32>>,
    prev: Option<Vec<Vec<f32>>>,
    next: Option<Vec<Vec<f32>>>,
    rest: Vec<f32>,
}

impl TargetImages {
    fn read(args: &PlanArgs, cfg: &scr_core::model::ModelConfig) -> anyhow::Result<Self> {
        let per = cfg.frame_shape();
        let bytes = fsio::read(&args.targets)?;
        let mut r =
            NpzReader::new(&bytes).with_context(|| format!("cannot read targets {}", args.targets.display()))?;
        let mut images = frames(&mut r, "images", per)?.context("the targets file has no `images`")?;
        let prev = frames(&mut r, "images_prev", per)?;
        let next = frames(&mut r, "images_next", per)?;
        if let Some(n) = args.limit {
            if n == 0 {
                bail!("--limit must be at least 1");
            }
            images.truncate(n);
        }
        // The file's rest, else the model's own, else (a twin-trained file without one) the
        // twin's camera at rest.
        let rest = match (frames(&mut r, "rest", per)?, cfg.rest_frame_f32()) {
            (Some(mut v), _) => v.remove(0),
            (None, Some(own)) => own,
            (None, None) => {
                let twin_rest = scr_core::model::rest::rest_frame(cfg)?;
                anyhow::ensure!(twin_rest.1 == scr_core::model::rest::RestSource::Twin, "no rest frame");
                let mut twin = Twin::new(crate::twin_config::load(args.twin_config.as_deref())?, args.seed)?;
                twin.observe().image.iter().map(|&v| v as f32 / 255.0).collect()
            }
        };
        Ok(Self {
            images,
            prev,
            next,
            rest,
        })
    }

    /// The planning request: targets and rest encoded by the model, the CLI's limits.
    fn request(&self, model: &LatentModel, settings: ControlSettings, args: &PlanArgs) -> anyhow::Result<PlanRequest> {
        let device = Device::flex();
        let cfg = model.config();
        let mut targets = Vec::with_capacity(self.images.len());
        for (k, img) in self.images.iter().enumerate() {
            let neighbours = match (&self.prev, &self.next) {
                (Some(p), Some(n)) if p.len() > k && n.len() > k => Some((p[k].as_slice(), n[k].as_slice())),
                _ => None,
            };
            targets
                .push(target_from_observation(model, img, neighbours, &device).with_context(|| format!("target {k}"))?);
        }
        let actuator = args
            .actuator
            .as_deref()
            .map(|p| crate::inputs::read_actuator(p, cfg.actuation_dim))
            .transpose()?;
        // Through a controller model, path-tracking plans keep each waypoint a little longer
        // (`ControlSettings::through_actuator` says why).
        let settings = settings.for_actuator(actuator.is_some(), cfg.dt);
        Ok(PlanRequest {
            settings,
            targets,
            rest: target_from_observation(model, &self.rest, None, &device)?,
            rest_pressure: vec![REST_PRESSURE; cfg.actuation_dim],
            latent_std: args
                .latent_std
                .or(cfg.trained.as_ref().map(|t| t.latent_std as f32))
                .unwrap_or(1.0),
            model: cfg.name.clone(),
            rig_max_pressure: TwinConfig::default().pressure.max_pressure,
            rig_max_step_change: (args.max_step_change > 0.0).then_some(args.max_step_change),
            actuator,
        })
    }
}

/// Optimises with a progress bar of the iterations.
fn optimise(dynamics: &FlatDynamics<f32>, request: &PlanRequest) -> anyhow::Result<Plan> {
    let bar = ProgressBar::new(1).with_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} iterations ({eta})")
            .map_err(|e| anyhow::anyhow!("{e}"))?
            .progress_chars("=> "),
    );
    bar.set_message("optimising");
    let plan = make_plan(dynamics, request, &mut |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
        true
    })?;
    bar.finish_and_clear();
    Ok(plan)
}

/// `scr plan`.
pub fn run(args: PlanArgs) -> anyhow::Result<()> {
    let device = Device::flex();
    let model = read_model(&args.model, &device)?;
    let cfg = model.config().clone();
    let mut settings = ControlSettings::preset_at(&args.preset, cfg.dt)
        .with_context(|| format!("--preset {} (presets: {})", args.preset, CONTROL_PRESETS.join(", ")))?;
    settings.optimiser.seed = args.seed;
    // The speeds file is read before the targets: a run with both wrong names the cheaper
    // mistake first (the targets may be many images).
    let speed = match &args.model_speeds {
        Some(path) => {
            let speeds = crate::inputs::read_speeds(path)?;
            let name = crate::design::model_name(&args.model);
            let digest = scr_core::model::file::digest(&fsio::read(&args.model)?);
            let r = speeds
                .speed_of_file(&name, &digest)
                .map_err(|why| anyhow::anyhow!("--model-speeds {}: {why}", path.display()))?
                .with_context(|| format!("--model-speeds {} has no fit for model `{name}`", path.display()))?;
            println!(
                "planning with {name} at {r:.3} of its learned speed ({})",
                path.display()
            );
            Some(r)
        }
        None => None,
    };
    let targets = TargetImages::read(&args, &cfg)?;
    if !(args.max_step_change.is_finite() && args.max_step_change >= 0.0) {
        bail!(
            "--max-step-change {} must be a pressure change in bar >= 0 (0 turns the projection off)",
            args.max_step_change
        );
    }
    let request = targets.request(&model, settings, &args)?;
    let dynamics = FlatDynamics::<f32>::from_model(&model)?.time_scaled(speed.unwrap_or(1.0));
    let start = std::time::Instant::now();
    let plan = optimise(&dynamics, &request)?;
    let json = serde_json::to_vec_pretty(&plan).context("cannot serialise the plan")?;
    fsio::write_atomic(&args.out, &json)?;
    let iters = request.settings.optimiser.iterations.max(1);
    let initial: f64 = plan.cost.iter().step_by(iters).sum();
    if plan.rate_limited_steps > 0 {
        println!(
            "{} steps clipped to the rig's rate limit of {} bar per step (the prediction follows the clipped pressures)",
            plan.rate_limited_steps, args.max_step_change
        );
    }
    println!(
        "wrote {} ({} steps, {:.1} s, {} targets; cost summed over segments {:.4e} -> {:.4e}; optimised in {:.2} s)",
        args.out.display(),
        plan.pressures.len(),
        plan.pressures.len() as f64 * plan.dt,
        targets.images.len(),
        initial,
        plan.terms.total(),
        start.elapsed().as_secs_f64()
    );
    let rig = args
        .execute_rig
        .clone()
        .or(args.execute_twin.then_some(crate::rig_spec::RigSpec::Twin));
    if let Some(spec) = rig {
        let mut rig = crate::rig_spec::in_process(&spec, args.twin_config.as_deref(), args.seed)?;
        let (mse, frames) = execute_on(rig.as_mut(), &cfg, &plan, &targets)?;
        println!(
            "executed open-loop on {}: image MSE to the targets {mse:.4e} (over {frames} frames)",
            rig.describe()
        );
    }
    Ok(())
}

/// Runs a plan open-loop on `rig` (checked against the model's format first) and returns the
/// mean image MSE at the plan's evaluation frames and their count.
fn execute_on(
    rig: &mut dyn crate::evaluate::runner::PlanRunner,
    cfg: &scr_core::model::ModelConfig,
    plan: &Plan,
    targets: &TargetImages,
) -> anyhow::Result<(f64, usize)> {
    if let Some(theirs) = rig.format() {
        cfg.format()
            .check_against(&theirs, &format!("the model `{}`", cfg.name), &rig.describe())?;
    }
    let frames = rig.run("plan", &plan.pressures)?.frames;
    if let Some(&(j, _)) = plan.evaluation.iter().find(|(j, _)| *j >= frames.len()) {
        bail!("evaluation index {j} beyond the plan's {} frames", frames.len() - 1);
    }
    let mse = evaluation_mse(plan, &targets.images, &targets.rest, |j| {
        frames.get(j).map(Vec::as_slice)
    })?
    .context("the plan has no evaluation frames")?;
    Ok((mse, plan.evaluation.len()))
}
