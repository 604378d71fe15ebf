//! `scr record`: smooth and step recordings on the twin, a replay of another recording's
//! commands on the twin, and the static set.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use scr_core::data::{Recording, StaticSetParams, derive_static_set};
use scr_core::twin::recorder::{RecordSpec, RecordingKind, film, record};

use crate::fsio;

/// What to record.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Kind {
    /// Smooth random excitation (sinusoids and ramps, <= 2 Hz, 0..0.86 bar), after 5 s rest.
    Smooth,
    /// Random setpoints held 18 s each, after 17.64 s rest.
    Steps,
    /// The static set derived from a step recording (needs --from).
    Static,
    /// The commanded pressures of another recording (needs --from; e.g. a bridge's
    /// recording of a plan) replayed on the twin from rest, with its time base.
    Replay,
}

/// Arguments of `scr record`.
#[derive(Args, Debug)]
#[command(after_help = "Examples:\n  \
    scr record --kind smooth --minutes 15 --seed 1 --out data/smooth.npz\n  \
    scr record --kind steps  --minutes 15 --seed 2 --out data/steps.npz\n  \
    scr record --kind static --from data/steps.npz --out data/static.npz\n  \
    scr record --kind replay --from recordings/run.npz --seed 3 --out data/replayed.npz")]
pub struct RecordArgs {
    /// Recording kind.
    #[arg(long, value_enum)]
    kind: Kind,
    /// Duration in minutes (smooth and steps).
    #[arg(long, default_value_t = 15.0, allow_negative_numbers = true)]
    minutes: f64,
    /// Seed for the excitation and all sensor noise (same seed, same file).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Step recording to derive the static set from (static), or whose commanded pressures
    /// to replay (replay).
    #[arg(long)]
    from: Option<PathBuf>,
    /// First setpoint frame of the static set (default: the authors' 1782 at 50 Hz, the same
    /// 35.64 s at another rate).
    #[arg(long)]
    offset: Option<usize>,
    /// Frames between setpoints of the static set (default: 18 s, 900 at 50 Hz).
    #[arg(long)]
    spacing: Option<usize>,
    /// Frames averaged before each setpoint (default: 1 s, 50 at 50 Hz).
    #[arg(long)]
    window: Option<usize>,
    /// Where to record: `twin`, or `model:FILE.scrmodel` (a rig made from a model, at the
    /// model's rate and frames: a learned model of a robot, not the robot; --twin-config
    /// then sets its `[pressure]` loop and `pixel_noise`).
    #[arg(long, default_value = "twin")]
    rig: crate::rig_spec::RigSpec,
    /// Output .npz file (written atomically).
    #[arg(long)]
    out: PathBuf,
    /// A twin variant (TOML; keys as in static/twin/default.toml; a partial file overrides
    /// only what it names).
    #[arg(long)]
    twin_config: Option<PathBuf>,
}

/// `scr record`.
pub fn run(args: RecordArgs) -> anyhow::Result<()> {
    if matches!(args.kind, Kind::Replay | Kind::Static) && args.rig != crate::rig_spec::RigSpec::Twin {
        bail!(
            "--rig is for --kind smooth and --kind steps (a replay runs on the twin; a static set is derived from a file)"
        );
    }
    let rec = match args.kind {
        Kind::Static => static_set(&args)?,
        Kind::Replay => replay(&args)?,
        kind => {
            if args.from.is_some() {
                bail!("--from is only for --kind static and --kind replay");
            }
            let kind = if kind == Kind::Smooth {
                RecordingKind::Smooth
            } else {
                RecordingKind::Steps
            };
            match &args.rig {
                crate::rig_spec::RigSpec::Twin => record_on_twin(&args, kind)?,
                crate::rig_spec::RigSpec::Model(path) => record_on_model(&args, kind, path)?,
            }
        }
    };
    let bytes = rec.to_npz()?;
    fsio::write_atomic(&args.out, &bytes)?;
    summarise(&args, &rec, bytes.len());
    Ok(())
}

/// The authors' static set of `--from` (a step recording).
fn static_set(args: &RecordArgs) -> anyhow::Result<Recording> {
    let Some(from) = &args.from else {
        bail!("--kind static needs --from <steps.npz>");
    };
    let steps = Recording::from_npz(&fsio::read(from)?).with_context(|| format!("cannot load {}", from.display()))?;
    let at = StaticSetParams::at(steps.dt);
    let params = StaticSetParams {
        offset: args.offset.unwrap_or(at.offset),
        spacing: args.spacing.unwrap_or(at.spacing),
        window: args.window.unwrap_or(at.window),
    };
    let (set, sel) = derive_static_set(&steps, params)
        .with_context(|| format!("cannot derive the static set from {}", from.display()))?;
    let shown: Vec<String> = sel.setpoints.iter().take(4).map(|i| i.to_string()).collect();
    let more = if sel.setpoints.len() > 4 { ", ..." } else { "" };
    tracing::info!(
        "{} static states at setpoint frames {}{more}",
        sel.setpoints.len(),
        shown.join(", ")
    );
    Ok(set)
}

/// A recording of the twin (a variant with `--twin-config`), with a progress bar.
/// The twin under the commands of `--from`: the recording's `commanded_p*` (or, in a
/// recording without them, its measured pressures, which is what a plan asked for when the
/// rig's controller is fast) and its `trajectory_time`.
fn replay(args: &RecordArgs) -> anyhow::Result<Recording> {
    let Some(from) = &args.from else {
        bail!("--kind replay needs --from <recording.npz> (the run whose commands to replay)");
    };
    let source = Recording::from_npz(&fsio::read(from)?).with_context(|| format!("cannot load {}", from.display()))?;
    let k = source.actuation_dim;
    if k != scr_core::twin::INPUTS {
        bail!(
            "{}: {k} pressure channels, the twin has {}",
            from.display(),
            scr_core::twin::INPUTS
        );
    }
    let flat = source.commanded.as_ref().unwrap_or(&source.pressure);
    let commands: Vec<[f64; scr_core::twin::INPUTS]> =
        flat.chunks_exact(k).map(|c| std::array::from_fn(|i| c[i])).collect();
    let time = source
        .trajectory_time
        .clone()
        .unwrap_or_else(|| (0..commands.len()).map(|i| i as f64 * source.dt).collect());
    let twin = crate::twin_config::load(args.twin_config.as_deref())?;
    let rec = film(&twin, args.seed, &commands, time, &mut |_, _| {})
        .with_context(|| format!("cannot replay {}", from.display()))?;
    tracing::info!("replayed {} commands of {} on the twin", commands.len(), from.display());
    Ok(rec)
}

fn progress(frames: usize, what: &str) -> anyhow::Result<ProgressBar> {
    let bar = ProgressBar::new(frames as u64).with_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} frames ({per_sec}, ETA {eta})")
            .map_err(|e| anyhow::anyhow!("{e}"))?
            .progress_chars("=> "),
    );
    bar.set_message(what.to_owned());
    Ok(bar)
}

/// A recording on the rig made from the model at `path`, at its rate and frames.
fn record_on_model(args: &RecordArgs, kind: RecordingKind, path: &std::path::Path) -> anyhow::Result<Recording> {
    let plant = crate::rig_spec::load_plant(path)?;
    let config = crate::rig_spec::model_rig_config(args.twin_config.as_deref())?;
    let mut rig = scr_core::model_rig::ModelRig::new(plant, config, args.seed)
        .with_context(|| format!("--rig model:{}", path.display()))?;
    let spec = RecordSpec::minutes_at(kind, args.minutes, args.seed, rig.format().dt).context("bad --minutes")?;
    let bar = progress(spec.frames, "recording on the model rig")?;
    let start = Instant::now();
    let (commands, time) = spec.commands();
    let rec = scr_core::model_rig::film(&mut rig, &commands, time, &mut |done, _| bar.set_position(done as u64))
        .with_context(|| format!("the model rig {} ({})", path.display(), scr_core::model_rig::LABEL))?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    tracing::info!(
        "simulated {:.1} s of {} in {secs:.1} s: {}",
        spec.frames as f64 * rec.dt,
        rig.format().describe(),
        scr_core::model_rig::LABEL
    );
    Ok(rec)
}

fn record_on_twin(args: &RecordArgs, kind: RecordingKind) -> anyhow::Result<Recording> {
    let spec = RecordSpec::minutes(kind, args.minutes, args.seed).context("bad --minutes")?;
    let bar = progress(spec.frames, "recording")?;
    let start = Instant::now();
    let twin = crate::twin_config::load(args.twin_config.as_deref())?;
    let rec = record(&twin, &spec, &mut |done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    let simulated = spec.frames as f64 * rec.dt;
    tracing::info!(
        "simulated {simulated:.1} s in {secs:.1} s ({:.0}x real time)",
        simulated / secs.max(1e-9)
    );
    Ok(rec)
}

/// What was written: length, pressure ranges, leading rest.
fn summarise(args: &RecordArgs, rec: &Recording, bytes: usize) {
    let k = rec.actuation_dim;
    if rec.trajectory_time.is_some() {
        println!(
            "wrote {} ({} frames, {:.1} s at {:.0} Hz, {:.1} MB)",
            args.out.display(),
            rec.len(),
            rec.len() as f64 * rec.dt,
            1.0 / rec.dt,
            bytes as f64 / 1e6
        );
    } else {
        println!("wrote {} ({} frames, static set)", args.out.display(), rec.len());
    }
    for c in 0..k {
        let (lo, hi) = (0..rec.len())
            .map(|i| rec.pressure[i * k + c])
            .fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
        println!("  p{}: {:.3} .. {:.3} bar", c + 1, lo, hi);
    }
    if rec.rest_frames() > 0 {
        println!("  leading rest: {} frames (trajectory_time == 0)", rec.rest_frames());
    }
}
