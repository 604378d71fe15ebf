//! `scr track`: closed-loop control of one model on one target set, headless: each
//! trajectory is planned with its preset (or `--preset`), streamed to a running
//! `scr-bridge` (or the twin in-process), and re-planned from the camera frames while it
//! runs (`scr_core::control::mpc::Tracker`; the amendments go to the bridge as `amend`
//! messages). The same core and the same scoring as `scr evaluate control --closed-loop`;
//! this is its one-run form for a lab, with each run's figures.
//!
//! ```text
//! scr-bridge --rig serial --serial-port /dev/ttyUSB0 --camera v4l2:/dev/video0   # prints its URL
//! scr track --bridge 'http://127.0.0.1:8080/?token=...' --model static/models/von.scrmodel \
//!     --targets static/targets/dynamic_normal.json --out runs/track
//! ```

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;

use crate::evaluate::control::{self, ControlCell, Job};
use crate::evaluate::runner::{BridgeRunner, PlanRunner};
use crate::evaluate::{Common, out_dir, report, tracker_config};
use crate::fsio;
use crate::inputs::{TargetSet, load_models, load_sets};

/// Arguments of `scr track`.
#[derive(Args, Debug)]
#[command(
    after_help = "Example:\n  scr track --model static/models/von.scrmodel --targets static/targets/dynamic_normal.json --out runs/track\n  scr track --bridge 'http://127.0.0.1:8080/?token=...' --model static/models/von.scrmodel --targets static/targets/long.json --trajectory long_1 --out runs/track"
)]
pub struct TrackArgs {
    /// Model file (`.scrmodel`).
    #[arg(long)]
    model: PathBuf,
    /// Target set (a library file from `scr design` or the page's export).
    #[arg(long)]
    targets: PathBuf,
    /// Only this trajectory of the set (default: every one).
    #[arg(long)]
    trajectory: Option<String>,
    /// Plan with this preset instead of each trajectory's own (setpoint_normal,
    /// setpoint_extrapolated, dynamic_normal, dynamic_fast, upswing, long).
    #[arg(long)]
    preset: Option<String>,
    /// A running scr-bridge (the URL it printed, with its token); default: the twin in-process.
    #[arg(long)]
    bridge: Option<String>,
    /// Run open loop (no re-planning), for a comparison under the same conditions.
    #[arg(long)]
    open_loop: bool,
    /// The closed loop's settings: a TOML file of `TrackerConfig` fields, missing ones keep
    /// their defaults (listed by --help).
    #[arg(long, conflicts_with = "open_loop", long_help = crate::evaluate::tracker_help())]
    tracker: Option<PathBuf>,
    /// The rig's pressure controller model (`scr identify-actuator`): plan through it.
    #[arg(long)]
    actuator: Option<PathBuf>,
    /// The closed loop from the camera alone: without --actuator, the loop otherwise learns
    /// the rig's pressure controller, from a 10 s excitation before its first run and then from
    /// every run (kept in --out as `track_controller.json`, so a later `scr track` with the
    /// same --out goes on from them), and plans and re-plans through it.
    #[arg(long, conflicts_with_all = ["open_loop", "actuator"])]
    camera_only: bool,
    /// The twin variant for in-process runs (TOML, see static/twin/default.toml); with
    /// `--rig model:`, the model rig's `[pressure]` loop and `pixel_noise`.
    #[arg(long, conflicts_with = "bridge")]
    twin_config: Option<PathBuf>,
    /// The in-process rig: `twin`, or `model:FILE.scrmodel` (a rig made from a model: a
    /// learned model of a robot, not the robot).
    #[arg(long, default_value = "twin", conflicts_with = "bridge")]
    rig: crate::rig_spec::RigSpec,
    /// Seed of the planner's initial noise and of the twin.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A speeds file (`scr fit-speed`): plan with the model at the speed fitted for it.
    #[arg(long)]
    model_speeds: Option<PathBuf>,
    /// Output folder: `track.json` (one score per trajectory) and each run's figures.
    #[arg(long)]
    out: PathBuf,
}

/// Runs every chosen trajectory and prints and writes its score.
pub fn run(args: TrackArgs) -> anyhow::Result<()> {
    out_dir(&args.out)?;
    let common = Common {
        models: vec![args.model.clone()],
        out: args.out.clone(),
        targets: vec![args.targets.clone()],
        recording: PathBuf::new(),
        quick: false,
        seed: args.seed,
        twin_config: args.twin_config.clone(),
        actuator: args.actuator.clone(),
        model_speeds: args.model_speeds.clone(),
        rig: args.rig.clone(),
    };
    let named = load_models(&common.models)?.pop().context("no model")?;
    let model = named
        .model
        .clone()
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.model.display()))?;
    let set = chosen_set(&args)?;
    let closed = (!args.open_loop)
        .then(|| tracker_config(args.tracker.as_deref()))
        .transpose()?;
    let mut rig: Box<dyn PlanRunner> = match &args.bridge {
        Some(url) => Box::new(BridgeRunner::connect(url)?),
        None => common.in_process_rig()?,
    };
    crate::evaluate::check_formats(std::slice::from_ref(&named), rig.format(), &rig.describe())?;
    let rest = crate::evaluate::rest_for(&model, &common.rest_image()?);
    let learn = closed.is_some() && !args.camera_only;
    let mut controller =
        control::rig_controller(&common, &rig.limits(), learn, &args.out.join("track_controller.json"))?;
    if let Some(said) = controller.warm_up(rig.as_mut())? {
        println!("{said}");
    }
    let speed = crate::inputs::speed_of(common.model_speeds()?.as_ref(), &named.name, &named.digest);
    println!(
        "{} on {}, {} trajectories of {}, {}",
        named.name,
        rig.describe(),
        set.library.trajectories.len(),
        set.name,
        if closed.is_some() { "closed loop" } else { "open loop" }
    );
    let mut cells = Vec::new();
    let path = args.out.join("track.json");
    for traj in &set.library.trajectories {
        let job = Job {
            model: &model,
            name: &named.name,
            set: &set,
            traj,
            rest_image: &rest,
            speed,
        };
        let (cell, trace) = match control::cell(&job, rig.as_mut(), &common, &mut controller, closed.as_ref()) {
            Ok(done) => done,
            Err(e) => {
                if !cells.is_empty() {
                    eprintln!(
                        "the scores of the trajectories before it ({}) are in {}",
                        cells.len(),
                        path.display()
                    );
                }
                return Err(e.context(format!("trajectory {}", traj.name)));
            }
        };
        println!("{}", line(&cell));
        report::trace_figures(&args.out, &traj.name, &trace)?;
        cells.push(cell);
        // Written after every trajectory: a set that fails later on (the bridge gone, a
        // target the preset cannot reach) keeps the scores of the runs done.
        fsio::write_atomic(&path, serde_json::to_string_pretty(&cells)?.as_bytes())?;
    }
    println!("scores in {}, figures beside them", path.display());
    Ok(())
}

/// The target set, cut to `--trajectory` and re-preset with `--preset`.
fn chosen_set(args: &TrackArgs) -> anyhow::Result<TargetSet> {
    let mut set = load_sets(std::slice::from_ref(&args.targets))?
        .pop()
        .context("no target set")?;
    if let Some(name) = &args.trajectory {
        let names: Vec<String> = set.library.trajectories.iter().map(|t| t.name.clone()).collect();
        set.library.trajectories.retain(|t| &t.name == name);
        if set.library.trajectories.is_empty() {
            bail!(
                "{} has no trajectory `{name}` (it has {})",
                args.targets.display(),
                names.join(", ")
            );
        }
    }
    if let Some(p) = &args.preset {
        scr_core::control::ControlSettings::preset(p).map_err(|e| anyhow::anyhow!("--preset {p}: {e}"))?;
        for t in &mut set.library.trajectories {
            t.design.preset = p.clone();
        }
    }
    Ok(set)
}

/// One run's summary line: the score against holding rest, and what the loop did.
fn line(c: &ControlCell) -> String {
    let mut s = format!(
        "{}: image MSE {:.3e} (holding rest {:.3e}) over {} frames, {} steps",
        c.trajectory, c.image_mse, c.baseline_mse, c.frames, c.steps
    );
    if let Some(tip) = c.tip_error_mm {
        let _ = write!(s, ", tip error {tip:.1} mm");
    }
    if let Some(l) = &c.closed_loop {
        let _ = write!(
            s,
            "; {} re-plans, {:.1} ms mean, {:.1} ms largest; amendments {} taken, {} late, {} refused; input gain {:.2}",
            l.replans, l.replan_ms.0, l.replan_ms.1, l.amends.applied, l.amends.late, l.amends.refused, l.input_gain
        );
        if let Some(c) = &l.learned_controller {
            let _ = write!(
                s,
                "; through the controller learned from {} runs ({:.0} ms)",
                c.runs,
                c.time_constant * 1e3
            );
        }
    }
    s
}
