//! `scr evaluate`: the paper's evaluation (Sec. V) as one command and one report.
//!
//! * `control`: every trajectory of every target set, for each model, planned with its
//!   preset and executed open loop on a rig (the twin in-process, or a running bridge), scored
//!   as the paper (Fig. 4a, Fig. 5);
//! * `ablation`: pressure MAE of planned setpoints against multi-step image MSE for the six
//!   models and the seven ablation VONs (Fig. 4b);
//! * `stress`: the three simulation stress tests (Fig. 6);
//! * `all`: the three, then `report.md`.
//!
//! Every finished cell is cached in the output folder ([`cells`]), so a rerun resumes; a
//! failed cell is stored with its reason, the others go on. `--quick` runs one trajectory per
//! type with few iterations (what CI runs).

pub mod ablation;
pub mod cells;
pub mod control;
pub mod figures;
pub mod model_rig;
pub mod report;
pub mod rig_controller;
pub mod runner;
pub mod stress;

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use scr_core::model::LatentModel;

use crate::fsio;
pub use crate::inputs::{NamedModel, TargetSet, files_in, load_models, load_sets};

/// Arguments of `scr evaluate`.
#[derive(Args, Debug)]
pub struct EvaluateArgs {
    #[command(subcommand)]
    study: Study,
}

#[derive(Subcommand, Debug)]
enum Study {
    /// Open-loop control on a rig: image MSE per model and trajectory type (Fig. 4a, Fig. 5).
    Control(ControlArgs),
    /// Pressure MAE of planned setpoints against multi-step MSE, with the ablations (Fig. 4b).
    Ablation(AblationArgs),
    /// The three simulation stress tests (Fig. 6).
    Stress(Common),
    /// All three studies and the report.
    All(AllArgs),
}

/// What every study takes.
#[derive(Args, Debug, Clone)]
#[command(
    after_help = "Example:\n  scr evaluate all --models static/models --out report/\n  scr evaluate control --models static/models --out report/ --bridge 'http://127.0.0.1:8080/?token=...'"
)]
pub struct Common {
    /// Model files (`.scrmodel`), or folders of them.
    #[arg(long, num_args = 1.., required = true)]
    pub models: Vec<PathBuf>,
    /// Output folder (cells, CSVs, figures, report.md); a rerun resumes from it.
    #[arg(long)]
    pub out: PathBuf,
    /// Target sets (library files from `scr design`), or folders of them.
    #[arg(long, num_args = 1.., default_value = "static/targets")]
    pub targets: Vec<PathBuf>,
    /// The step validation recording (static set, ablation and stress tests).
    #[arg(long, default_value = "data/twin_steps.npz")]
    pub recording: PathBuf,
    /// One trajectory per type, few iterations, short stress tests (CI).
    #[arg(long)]
    pub quick: bool,
    /// Seed of the planner's initial noise and of the twin.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The twin variant plans execute on and the stress tests compare with (TOML, see
    /// static/twin/default.toml); default today's twin. With --bridge the bridge's twin runs.
    #[arg(long)]
    pub twin_config: Option<PathBuf>,
    /// The rig's pressure controller (`scr identify-actuator`): the control study plans its
    /// commands through it. Use another --out than the runs without it.
    #[arg(long)]
    pub actuator: Option<PathBuf>,
    /// A speeds file (`scr fit-speed`): the control study plans with each model at the speed
    /// fitted for it on a recording of the rig (a model it lacks plans at 1). Use another
    /// --out than the runs without it.
    #[arg(long)]
    pub model_speeds: Option<PathBuf>,
    /// The in-process rig plans execute on: `twin`, or `model:FILE.scrmodel` (a rig made from
    /// a model: a learned model of a robot, not the robot; --twin-config then sets its
    /// `[pressure]` loop and `pixel_noise`). With --bridge the bridge's rig runs.
    #[arg(long, default_value = "twin")]
    pub rig: crate::rig_spec::RigSpec,
}

impl Common {
    /// The actuator model of `--actuator`, for a rig of `channels` channels.
    pub fn actuator(&self, channels: usize) -> anyhow::Result<Option<scr_core::actuator::ActuatorModel>> {
        self.actuator
            .as_deref()
            .map(|p| crate::inputs::read_actuator(p, channels))
            .transpose()
    }

    /// The speeds file of `--model-speeds`.
    pub fn model_speeds(&self) -> anyhow::Result<Option<scr_core::train::ModelSpeeds>> {
        self.model_speeds.as_deref().map(crate::inputs::read_speeds).transpose()
    }

    /// The twin of `--twin-config`.
    pub fn twin(&self) -> anyhow::Result<scr_core::twin::TwinConfig> {
        crate::twin_config::load(self.twin_config.as_deref())
    }

    /// The step validation recording (`--recording`) and its static set.
    pub fn step_recording(&self) -> anyhow::Result<(scr_core::data::Recording, scr_core::data::Recording)> {
        use scr_core::data::{Recording, StaticSetParams, derive_static_set};
        let rec = Recording::from_npz(&fsio::read(&self.recording)?)
            .with_context(|| format!("cannot read the step recording {}", self.recording.display()))?;
        let (static_set, _) = derive_static_set(&rec, StaticSetParams::default())
            .context("cannot derive the static set of the step recording")?;
        Ok((rec, static_set))
    }

    /// The in-process rig of `--rig`.
    pub fn in_process_rig(&self) -> anyhow::Result<Box<dyn runner::PlanRunner>> {
        crate::rig_spec::in_process(&self.rig, self.twin_config.as_deref(), self.seed)
    }

    /// What the twin's camera sees at rest, `[0, 1]`: the rest observation of the plans of a
    /// model that carries none of its own ([`rest_for`]).
    pub fn rest_image(&self) -> anyhow::Result<Vec<f32>> {
        let mut twin = scr_core::twin::Twin::new(self.twin()?, self.seed)?;
        Ok(twin.observe().image.iter().map(|&v| v as f32 / 255.0).collect())
    }
}

/// Arguments of `scr evaluate control`.
#[derive(Args, Debug, Clone)]
pub struct ControlArgs {
    #[command(flatten)]
    common: Common,
    /// Execute through a running scr-bridge (the URL it printed, with its token) instead of
    /// the twin in-process.
    #[arg(long)]
    bridge: Option<String>,
    /// Closed loop: re-plan from the camera frames while each plan runs
    /// (`scr_core::control::mpc`), sending the new commands as amendments. Its cells sit
    /// beside the open-loop ones in the same --out, and the report compares the two.
    #[arg(long)]
    closed_loop: bool,
    /// The closed loop's settings: a TOML file of `TrackerConfig` fields, missing ones keep
    /// their defaults (listed by --help). Without --actuator the loop learns the rig's
    /// controller from its runs (see --camera-only).
    #[arg(long, requires = "closed_loop", long_help = tracker_help())]
    tracker: Option<PathBuf>,
    /// The closed loop from the camera alone: without `--actuator`, the loop otherwise learns
    /// the rig's pressure controller, from a 10 s excitation before its first run and then
    /// from the commanded and measured pressures of every run, and plans and re-plans through
    /// it (the state in
    /// `--out`: `control_closed_controller.json`, through a bridge
    /// `control_bridge_closed_controller.json`). Use another --out than the runs without it.
    #[arg(long, requires = "closed_loop", conflicts_with = "actuator")]
    camera_only: bool,
}

impl ControlArgs {
    /// The closed loop's settings, if asked for.
    fn tracker(&self) -> anyhow::Result<Option<scr_core::control::mpc::TrackerConfig>> {
        self.closed_loop
            .then(|| tracker_config(self.tracker.as_deref()))
            .transpose()
    }
}

/// Closed-loop settings: the defaults, or a TOML file of `TrackerConfig` fields (missing
/// ones keep their defaults), validated.
/// `--tracker`'s long help, its defaults written from `TrackerConfig::default()`; each field
/// is documented in `scr_core::control::mpc::TrackerConfig`.
pub fn tracker_help() -> String {
    crate::help::settings_help(
        "The closed loop's settings: a TOML file of `TrackerConfig` fields (docs: \
         scr_core::control::mpc::TrackerConfig); missing fields keep their defaults. Without \
         --actuator the loop learns the rig's controller from its runs (see --camera-only).",
        &scr_core::control::mpc::TrackerConfig::default(),
    )
}

pub fn tracker_config(path: Option<&std::path::Path>) -> anyhow::Result<scr_core::control::mpc::TrackerConfig> {
    let config = match path {
        None => scr_core::control::mpc::TrackerConfig::default(),
        Some(p) => {
            let text = String::from_utf8(fsio::read(p)?).with_context(|| format!("{} is not text", p.display()))?;
            let mut v: toml::Table = toml::from_str(&text).with_context(|| format!("{} is not TOML", p.display()))?;
            let defaults = toml::Table::try_from(scr_core::control::mpc::TrackerConfig::default())?;
            for (k, d) in defaults {
                v.entry(k).or_insert(d);
            }
            toml::Value::Table(v)
                .try_into()
                .with_context(|| format!("{}: not tracker settings", p.display()))?
        }
    };
    config.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(config)
}

/// Arguments of `scr evaluate ablation`.
#[derive(Args, Debug, Clone)]
pub struct AblationArgs {
    #[command(flatten)]
    common: Common,
    /// The ablation VONs (files or folders; `./train_models.sh --ablations` writes them).
    #[arg(long, num_args = 1.., default_value = "static/models/ablations")]
    ablations: Vec<PathBuf>,
}

/// Arguments of `scr evaluate all`.
#[derive(Args, Debug, Clone)]
pub struct AllArgs {
    #[command(flatten)]
    common: Common,
    /// As for `control`.
    #[arg(long)]
    bridge: Option<String>,
    /// As for `ablation`.
    #[arg(long, num_args = 1.., default_value = "static/models/ablations")]
    ablations: Vec<PathBuf>,
}

/// The rest observation a model's plans start from: its own rest frame, else `twin_rest` (a
/// twin-trained file written before models stored one).
pub fn rest_for(model: &LatentModel, twin_rest: &[f32]) -> Vec<f32> {
    model.config().rest_frame_f32().unwrap_or_else(|| twin_rest.to_vec())
}

/// Refuses, before any run, a model that does not fit the rig (frames, rate, inputs): every
/// one of its cells would fail. The message names both sides.
pub fn check_formats(
    models: &[NamedModel],
    rig: Option<scr_core::data::DataFormat>,
    rig_name: &str,
) -> anyhow::Result<()> {
    for m in models {
        if let (Ok(model), Some(rig)) = (&m.model, rig) {
            model
                .config()
                .format()
                .check_against(&rig, &format!("the model `{}`", m.name), rig_name)?;
        }
    }
    Ok(())
}

/// Refuses a trajectory whose target images are not the model's frames (its cell fails with
/// this, the others go on); the message names both.
pub fn check_trajectory(
    name: &str,
    model: &LatentModel,
    set: &TargetSet,
    traj: &scr_core::library::Trajectory,
) -> anyhow::Result<()> {
    // The caller names the trajectory (the cell's key, track's context).
    let shape = model.config().frame_shape();
    let want = [shape.channels, shape.height, shape.width];
    for item in &traj.design.items {
        let Some(e) = set.library.get(item.entry) else { continue };
        if e.shape() != want {
            let [channels, height, width] = e.shape();
            bail!(
                "target `{}` (entry {} of the target set `{}`) is {}, the model `{name}` takes {shape}: design targets for this camera (scr design with a model of it)",
                e.label,
                e.id,
                set.name,
                scr_core::data::FrameShape {
                    channels,
                    height,
                    width
                },
            );
        }
    }
    Ok(())
}

/// A progress bar over `n` cells with an ETA.
pub fn progress(n: usize, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(n as u64);
    if let Ok(style) = ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} cells, {elapsed} elapsed, ETA {eta}")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(what.to_owned());
    bar
}

/// Writes `text` to `out/name` atomically.
pub fn write(out: &Path, name: &str, text: &str) -> anyhow::Result<()> {
    fsio::write_atomic(&out.join(name), text.as_bytes())
}

/// `scr evaluate`. The report is rewritten after each study, so that a later study's failure
/// keeps the earlier ones' report.
pub fn run(args: EvaluateArgs) -> anyhow::Result<()> {
    match args.study {
        Study::Control(a) => {
            control::run(&a.common, a.bridge.as_deref(), a.tracker()?.as_ref(), !a.camera_only)?;
            report::write_all(&a.common.out)
        }
        Study::Ablation(a) => {
            ablation::run(&a.common, &a.ablations)?;
            report::write_all(&a.common.out)
        }
        Study::Stress(c) => {
            stress::run(&c)?;
            report::write_all(&c.out)
        }
        Study::All(a) => {
            control::run(&a.common, a.bridge.as_deref(), None, false)?;
            report::write_all(&a.common.out)?;
            ablation::run(&a.common, &a.ablations)?;
            report::write_all(&a.common.out)?;
            stress::run(&a.common)?;
            report::write_all(&a.common.out)
        }
    }
}

/// Creates the output folder.
pub fn out_dir(out: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))
}
