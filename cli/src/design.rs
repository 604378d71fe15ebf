//! `scr design`: target sets made the paper's way (Sec. V-A, Table I), reproducibly from a
//! small spec file: the command-line twin of the page's "save state".
//!
//! A spec (TOML) names the preset the set is planned with, how many trajectories, a seed, and
//! a generator:
//!
//! * `static_frames`: frames of the static set of a step recording (`--recording`), with the
//!   pressures that produced them and the true tip where the recording has it (setpoint normal);
//! * `setpoints`: random setpoint pressures (some channels `beyond` the training range for
//!   extrapolated sets); each target is a model state after a cosine ramp from rest and a settle;
//! * `keyframes`: random pressures every `every_s` seconds, cosine-interpolated; states saved at
//!   the preset's waypoint times (dynamic normal, fast, long);
//! * `swing`: a cosine excitation near resonance from rest; states saved at the preset's
//!   waypoint times (upswing: beyond the static range of motion, reached by swinging).
//!
//! The output is a library file (the app imports it): one entry per target, one trajectory per
//! design, each with its provenance (model, seed, pressures and times). Same spec, model and
//! seed: the same bytes.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use burn::prelude::*;
use clap::Args;
use rand::Rng;
use scr_core::control::{ControlSettings, DT, problem::waypoint_steps};
use scr_core::data::{Recording, StaticSetParams, derive_static_set};
use scr_core::evaluation::design::design_states;
use scr_core::evaluation::schedule::{self, Range, Schedule};
use scr_core::library::{Design, DesignItem, EntryKind, Library, Provenance, Trajectory};
use scr_core::model::LatentModel;
use scr_core::twin::{Twin, TwinConfig};
use serde::{Deserialize, Serialize};

use crate::{fsio, models::read_model};

/// Arguments of `scr design`.
#[derive(Args, Debug)]
#[command(
    after_help = "Example:\n  scr design --spec static/targets/dynamic_fast.toml --model static/models/koopman.scrmodel --out static/targets/dynamic_fast.json"
)]
pub struct DesignArgs {
    /// Spec file (TOML; see `cli/src/design.rs` and static/targets/*.toml).
    #[arg(long)]
    pub spec: PathBuf,
    /// The model that is run to design the states (the paper: Koopman, the VON for `long`).
    /// Not needed for `static_frames`.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The step recording whose static set `static_frames` takes its frames from.
    #[arg(long)]
    pub recording: Option<PathBuf>,
    /// Output library file (JSON, written atomically).
    #[arg(long)]
    pub out: PathBuf,
}

/// A target-set spec.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// The control preset the trajectories are planned with (one of the six).
    pub preset: String,
    /// Trajectory name prefix (default: the preset).
    #[serde(default)]
    pub name: Option<String>,
    /// Number of trajectories.
    pub count: usize,
    /// Seed of the generator.
    #[serde(default)]
    pub seed: u64,
    /// How the targets are made.
    pub generate: Generator,
}

/// How a spec's targets are made.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Generator {
    /// Frames of a step recording's static set.
    StaticFrames {
        /// Targets per trajectory.
        targets: usize,
    },
    /// Random setpoint pressures held until the model settles.
    Setpoints {
        /// Targets per trajectory.
        targets: usize,
        /// Pressure range of the ordinary channels, bar.
        range: Range,
        /// How many channels are drawn from `beyond` instead.
        #[serde(default)]
        extrapolated: usize,
        /// Pressure range of the extrapolated channels, bar.
        #[serde(default = "no_range")]
        beyond: Range,
        /// Cosine ramp from rest, s.
        ramp_s: f64,
        /// Hold after the ramp before the state is saved, s.
        settle_s: f64,
    },
    /// Random keyframes, states saved at the preset's waypoint times.
    Keyframes {
        /// A new random pressure every this many seconds.
        every_s: f64,
        /// Pressure range, bar.
        range: Range,
    },
    /// A cosine excitation from rest of one chamber per segment (a segment bends with the
    /// difference of its two chambers, so exciting both would cancel), states saved at the
    /// waypoint times.
    Swing {
        /// Excitation frequency range, Hz.
        freq_hz: Range,
        /// Amplitude range, bar.
        amplitude: Range,
        /// How many segments swing (chosen at random; chambers `2s` and `2s + 1` are segment
        /// `s`'s).
        segments: usize,
    },
}

fn no_range() -> Range {
    Range { low: 0.0, high: 0.0 }
}

/// The rest observation of the default twin (what the camera sees at rest), `[0, 1]`.
pub fn rest_image(seed: u64) -> anyhow::Result<Vec<f32>> {
    let mut twin = Twin::new(TwinConfig::default(), seed)?;
    Ok(twin.observe().image.iter().map(|&v| v as f32 / 255.0).collect())
}

/// `scr design`.
pub fn run(args: DesignArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.spec).with_context(|| format!("cannot read {}", args.spec.display()))?;
    let spec: Spec = toml::from_str(&text).with_context(|| format!("{} is not a valid spec", args.spec.display()))?;
    let device = Device::flex();
    let model = match &args.model {
        Some(p) => Some((read_model(p, &device)?, model_name(p))),
        None => None,
    };
    let recording = match &args.recording {
        Some(p) => Some(
            Recording::from_npz(&fsio::read(p)?).with_context(|| format!("cannot read recording {}", p.display()))?,
        ),
        None => None,
    };
    let source = args.recording.as_deref().map(file_name).unwrap_or_default();
    let lib = make_set(
        &spec,
        model.as_ref().map(|(m, n)| (m, n.as_str())),
        recording.as_ref(),
        &source,
    )?;
    fsio::write_atomic(&args.out, lib.to_json().as_bytes())?;
    println!(
        "wrote {}: {} trajectories of `{}`, {} targets",
        args.out.display(),
        lib.trajectories.len(),
        spec.preset,
        lib.entries.len()
    );
    Ok(())
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// A model's name: its file stem (`static/models/koopman.scrmodel` is `koopman`).
pub fn model_name(p: &Path) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Makes the target set of `spec` (pure: no files).
pub fn make_set(
    spec: &Spec,
    model: Option<(&LatentModel, &str)>,
    recording: Option<&Recording>,
    source: &str,
) -> anyhow::Result<Library> {
    // The model's step, else the recording's: the waypoint times stay in s.
    let dt = model
        .map(|(m, _)| m.config().dt)
        .or(recording.map(|r| r.dt))
        .unwrap_or(DT);
    let settings = ControlSettings::preset_at(&spec.preset, dt)?;
    if spec.count == 0 {
        bail!("`count` must be at least 1");
    }
    let prefix = spec.name.clone().unwrap_or_else(|| spec.preset.clone());
    let mut rng = schedule::rng(spec.seed);
    let mut lib = Library::new();
    // Static states already used by an earlier trajectory (each frame once while they last).
    let mut used = Vec::new();
    for k in 0..spec.count {
        let name = format!("{prefix}_{}", k + 1);
        let (targets, how, model_used) = match &spec.generate {
            Generator::StaticFrames { targets } => {
                let rec = recording.context("`static_frames` needs --recording (a step recording)")?;
                (
                    static_frames(rec, source, *targets, &mut rng, &mut used)?,
                    format!("static set of {source}"),
                    String::new(),
                )
            }
            other => {
                let (m, mname) = model.context("this generator runs a model: give --model")?;
                let (t, how) = designed(other, &settings, m, mname, spec.seed, &mut rng)?;
                (t, how, mname.to_owned())
            }
        };
        let mut items = Vec::with_capacity(targets.len());
        for (i, (kind, time_s)) in targets.into_iter().enumerate() {
            let id = lib
                .add(&format!("{name} target {}", i + 1), 0.0, kind)
                .map_err(anyhow::Error::msg)?;
            items.push(DesignItem { entry: id, time_s });
        }
        lib.trajectories.push(Trajectory {
            name,
            design: Design {
                preset: spec.preset.clone(),
                items,
                duration_s: None,
            },
            designed: Provenance {
                model: model_used,
                seed: spec.seed,
                how,
            },
        });
    }
    // The file must read back as the app reads it.
    Library::from_json(&lib.to_json()).map_err(anyhow::Error::msg)?;
    Ok(lib)
}

type Targets = Vec<(EntryKind, Option<f64>)>;

fn static_frames(
    rec: &Recording,
    source: &str,
    n: usize,
    rng: &mut rand_chacha::ChaCha8Rng,
    used: &mut Vec<usize>,
) -> anyhow::Result<Targets> {
    let (set, sel) =
        derive_static_set(rec, StaticSetParams::at(rec.dt)).context("cannot derive the static set of the recording")?;
    if set.len() < n || n == 0 {
        bail!(
            "the static set has {} states; {n} targets per trajectory asked",
            set.len()
        );
    }
    let [c, h, w] = [set.frames.channels, set.frames.height, set.frames.width];
    let m = set.actuation_dim;
    let mut out = Vec::with_capacity(n);
    let mut mine: Vec<usize> = Vec::new();
    while out.len() < n {
        if used.len() + n > set.len() {
            // Every state was used once: start over (never twice within a trajectory).
            used.clear();
        }
        let i = rng.random_range(0..set.len());
        if used.contains(&i) || mine.contains(&i) {
            continue;
        }
        used.push(i);
        mine.push(i);
        let frame = sel.frames[i];
        let tip_xy = rec.tip.as_ref().map(|t| [t[2 * frame], t[2 * frame + 1]]);
        out.push((
            EntryKind::Observation {
                shape: [c, h, w],
                image: set.frames.frame_f32(i),
                pressures: set.pressure[i * m..(i + 1) * m].iter().map(|&p| p as f32).collect(),
                tip_xy,
                source: format!("{source} frame {frame} (static state {i})"),
            },
            None,
        ));
    }
    Ok(out)
}

/// The waypoint times (s) of a dynamic preset's targets: the even spacing of Table I, without
/// the rest at both ends.
fn waypoint_times(settings: &ControlSettings, dt: f64) -> Vec<f64> {
    let steps = waypoint_steps(settings.waypoints, settings.horizon);
    steps[1..steps.len() - 1].iter().map(|&s| (s + 1) as f64 * dt).collect()
}

fn designed(
    generator: &Generator,
    settings: &ControlSettings,
    model: &LatentModel,
    name: &str,
    seed: u64,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> anyhow::Result<(Targets, String)> {
    let m = model.config().actuation_dim;
    let dt = model.config().dt;
    // The model's own rest frame; a twin-trained file without one: the twin's at rest.
    let rest = match model.config().rest_frame_f32() {
        Some(own) => own,
        None => rest_image(seed)?,
    };
    let state = |s: &Schedule, times: &[f64]| -> anyhow::Result<Vec<EntryKind>> {
        let steps: Vec<usize> = times.iter().map(|t| (t / dt).round() as usize).collect();
        let n = steps.last().copied().unwrap_or(0);
        let states = design_states(model, name, &rest, &s.sample_at(n, dt), &steps)?;
        Ok(states.into_iter().map(EntryKind::State).collect())
    };
    let describe = |s: &Schedule| serde_json::to_string(s).unwrap_or_default();
    match generator {
        Generator::Setpoints {
            targets,
            range,
            extrapolated,
            beyond,
            ramp_s,
            settle_s,
        } => {
            if !settings.setpoint {
                bail!("`setpoints` makes setpoint sets; `{}` is dynamic", settings.name);
            }
            let mut out = Vec::new();
            let mut how = Vec::new();
            for _ in 0..*targets {
                let p = schedule::random_setpoint(rng, m, *range, *extrapolated, *beyond)?;
                let s = schedule::cosine_ramp(&p, *ramp_s);
                how.push(describe(&s));
                let kind = state(&s, &[ramp_s + settle_s])?.remove(0);
                out.push((kind, None));
            }
            Ok((
                out,
                format!(
                    "from rest, cosine ramp over {ramp_s} s, saved after {settle_s} s more: {}",
                    how.join("; ")
                ),
            ))
        }
        Generator::Keyframes { every_s, range } => {
            let times = dynamic_times(settings, "keyframes", dt)?;
            let duration = settings.horizon as f64 * dt;
            let s = schedule::random_keyframes(rng, m, duration, *every_s, *range)?;
            let kinds = state(&s, &times)?;
            Ok((
                kinds.into_iter().zip(times.iter().map(|&t| Some(t))).collect(),
                format!("saved at {times:?} s under {}", describe(&s)),
            ))
        }
        Generator::Swing {
            freq_hz,
            amplitude,
            segments,
        } => {
            let times = dynamic_times(settings, "swing", dt)?;
            let n_seg = m / 2;
            if *segments == 0 || *segments > n_seg {
                bail!("`segments` {segments} must be in 1..={n_seg}");
            }
            let f = rng.random_range(freq_hz.low..=freq_hz.high.max(freq_hz.low));
            let mut amp = vec![0.0; m];
            let mut order: Vec<usize> = (0..n_seg).collect();
            for i in 0..n_seg {
                order.swap(i, rng.random_range(i..n_seg));
            }
            for &seg in &order[..*segments] {
                let chamber = 2 * seg + rng.random_range(0..2);
                amp[chamber] = rng.random_range(amplitude.low..=amplitude.high.max(amplitude.low));
            }
            let end = times.last().copied().unwrap_or(0.0);
            let s = schedule::cosine_excitation(&amp, f, end, false);
            let kinds = state(&s, &times)?;
            Ok((
                kinds.into_iter().zip(times.iter().map(|&t| Some(t))).collect(),
                format!("cosine excitation {f:.3} Hz, amplitudes {amp:?} bar from rest, saved at {times:?} s"),
            ))
        }
        Generator::StaticFrames { .. } => bail!("`static_frames` takes recorded frames, no model run"),
    }
}

fn dynamic_times(settings: &ControlSettings, what: &str, dt: f64) -> anyhow::Result<Vec<f64>> {
    if settings.setpoint {
        bail!("`{what}` makes dynamic sets; `{}` is a setpoint preset", settings.name);
    }
    Ok(waypoint_times(settings, dt))
}
