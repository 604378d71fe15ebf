//! `scr identify-actuator`: a model of the rig's pressure controller from commanded against
//! measured pressures (`scr_core::actuator`), from a recording, or from an excitation plan
//! run on the twin in-process or on a running bridge (any rig, within its limits). Prints
//! the fit per channel, writes `actuator.json` and a plot of commanded, measured and the
//! model's prediction.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use scr_core::actuator::ActuatorModel;
use scr_core::actuator::excitation;
use scr_core::actuator::identify::{IdentifyOptions, identify};
use scr_core::data::Recording;

use crate::evaluate::figures::{self, Panel, Series};
use crate::evaluate::runner::{BridgeRunner, PlanRunner, TwinRunner};
use crate::{fsio, twin_config};

/// Where the commanded and measured pressures come from.
#[derive(Args, Debug)]
#[command(
    after_help = "Examples:\n  scr identify-actuator --twin --out actuator.json\n  scr identify-actuator --bridge 'http://127.0.0.1:8080/?token=...' --out lab-actuator.json\n  scr identify-actuator --recording recordings/1797000000-0-p1.npz --out actuator.json"
)]
pub struct IdentifyArgs {
    /// A recording with commanded pressures (`commanded_p*`): the bridge's or `scr record`'s.
    #[arg(long, conflicts_with_all = ["twin", "bridge"])]
    pub recording: Option<PathBuf>,
    /// Run the excitation plan on the physics twin in-process (see --twin-config).
    #[arg(long, conflicts_with = "bridge")]
    pub twin: bool,
    /// A twin variant for --twin (TOML, keys as in static/twin/default.toml).
    #[arg(long, requires = "twin")]
    pub twin_config: Option<PathBuf>,
    /// Run the excitation plan on a running scr-bridge (the URL it printed), within its
    /// limits, and identify from the bridge's own recording of the run.
    #[arg(long)]
    pub bridge: Option<String>,
    /// Length of the excitation plan, s.
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
    /// Seed of the excitation plan (and of the twin's sensor noise).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Longest dead time tried, in 20 ms steps.
    #[arg(long, default_value_t = 5)]
    pub max_dead_time: usize,
    /// The model file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// The figure's stem (`.png` and `.svg`); default: next to --out.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

/// Runs the command.
pub fn run(args: IdentifyArgs) -> anyhow::Result<()> {
    let (u, y, source, dt) = pressures(&args)?;
    let options = IdentifyOptions {
        max_dead_time: args.max_dead_time,
        ..Default::default()
    };
    let mut model = identify(&u, &y, 4, dt, &options)?;
    model.source = source;
    print_fit(&model);
    fsio::write_atomic(&args.out, model.to_json().as_bytes())?;
    let stem = args.plot.clone().unwrap_or_else(|| args.out.with_extension(""));
    plot(&model, &u, &y, &stem)?;
    println!("wrote {} and {}.png/.svg", args.out.display(), stem.display());
    Ok(())
}

/// Row-major commanded and measured pressures and a description of where they came from.
/// The commanded and measured pressures, where they came from, and their step (s).
fn pressures(args: &IdentifyArgs) -> anyhow::Result<(Vec<f64>, Vec<f64>, String, f64)> {
    if let Some(path) = &args.recording {
        let rec = Recording::from_npz(&fsio::read(path)?)
            .with_context(|| format!("cannot read the recording {}", path.display()))?;
        let Some(cmd) = rec.commanded.clone() else {
            bail!(
                "{} has no commanded pressures (`commanded_p1..p4`): record with the bridge or `scr record`, whose recordings carry them",
                path.display()
            );
        };
        if rec.actuation_dim != 4 {
            bail!(
                "{} has {} pressure channels; the rig has 4",
                path.display(),
                rec.actuation_dim
            );
        }
        return Ok((
            cmd,
            rec.pressure.clone(),
            format!("recording {}", path.display()),
            rec.dt,
        ));
    }
    if !(args.seconds.is_finite() && args.seconds >= 5.0) {
        bail!("--seconds {} is too short: the fit needs at least 5 s", args.seconds);
    }
    let (mut rig, what): (Box<dyn PlanRunner>, String) = if let Some(url) = &args.bridge {
        let rig = BridgeRunner::connect(url)?;
        let what = rig.describe();
        (Box::new(rig), what)
    } else if args.twin {
        let config = twin_config::load(args.twin_config.as_deref())?;
        let rig = TwinRunner::new(config, args.seed);
        let what = rig.describe();
        (Box::new(rig), what)
    } else {
        bail!("say where the pressures come from: --recording FILE, --twin or --bridge URL");
    };
    let limits = rig.limits();
    let (rows, max) = excitation::for_rig(&limits, args.seconds, args.seed);
    println!(
        "exciting {what}: {} steps ({:.0} s) up to {max:.2} bar, at most {} bar per step",
        rows.len(),
        rows.len() as f64 * limits.dt,
        limits.max_step_change
    );
    let run = rig.run("sysid", &rows)?;
    let (u, y) = run.controller_series();
    Ok((
        u,
        y,
        format!("excitation of {:.0} s (seed {}) on {what}", args.seconds, args.seed),
        limits.dt,
    ))
}

fn print_fit(m: &ActuatorModel) {
    println!(
        "channel  dead time  time constant  rise rate     fall rate     saturation  offset    RMSE free  one-step"
    );
    // A rate the recording never saw limiting is the fastest the chamber moved, marked.
    let rate = |r: f64, seen: bool| format!("{:>6.0}{} kPa/s", r * 100.0, if seen { ' ' } else { '*' });
    let mut unseen = false;
    for (c, ch) in m.channels.iter().enumerate() {
        let f = m.fit.as_ref().and_then(|f| f.get(c));
        let (rise_seen, fall_seen) = f.map_or((true, true), |f| (f.rise_rate_reached, f.fall_rate_reached));
        unseen |= !(rise_seen && fall_seen);
        println!(
            "p{}       {:>5.0} ms   {:>7.1} ms     {} {} {:>10}  {:>5.2} kPa {:>6.2} kPa {:>6.2} kPa",
            c + 1,
            ch.dead_time_steps as f64 * m.dt * 1e3,
            ch.time_constant * 1e3,
            rate(ch.rise_rate, rise_seen),
            rate(ch.fall_rate, fall_seen),
            ch.max_pressure
                .map_or("not reached".to_string(), |p| format!("{:.0} kPa", p * 100.0)),
            ch.offset * 100.0,
            f.map_or(f64::NAN, |f| f.rmse_free_kpa),
            f.map_or(f64::NAN, |f| f.rmse_one_step_kpa),
        );
    }
    if unseen {
        println!(
            "* not reached: the recording never moved fast enough to meet this limit; the rate is the fastest the chamber moved (a lower bound), so plans never count on a faster valve. Excite faster moves to identify it."
        );
    }
}

/// Commanded, measured and the model's free run, the first 20 s of each channel, in kPa.
fn plot(m: &ActuatorModel, u: &[f64], y: &[f64], stem: &Path) -> anyhow::Result<()> {
    let n = (u.len() / 4).min((20.0 / m.dt) as usize);
    let panels: Vec<Panel> = m
        .channels
        .iter()
        .enumerate()
        .map(|(c, ch)| {
            let col = |v: &[f64]| v.iter().skip(c).step_by(4).copied().collect::<Vec<f64>>();
            let (uc, yc) = (col(u), col(y));
            let sim = ch.simulate(&uc, yc[0] - ch.offset, m.dt);
            let pts = |v: &[f64]| {
                v.iter()
                    .take(n)
                    .enumerate()
                    .map(|(k, p)| (k as f64 * m.dt, p * 100.0))
                    .collect()
            };
            Panel {
                title: format!(
                    "p{}: time constant {:.0} ms, rise {:.0} / fall {:.0} kPa/s",
                    c + 1,
                    ch.time_constant * 1e3,
                    ch.rise_rate * 100.0,
                    ch.fall_rate * 100.0
                ),
                x: "time (s)".into(),
                y: "pressure (kPa)".into(),
                log_y: false,
                series: vec![
                    Series {
                        label: "commanded".into(),
                        points: pts(&uc),
                        colour: 0,
                        dashed: false,
                    },
                    Series {
                        label: "measured".into(),
                        points: pts(&yc),
                        colour: 1,
                        dashed: true,
                    },
                    Series {
                        label: "model (free run)".into(),
                        points: pts(&sim),
                        colour: 2,
                        dashed: false,
                    },
                ],
            }
        })
        .collect();
    let dir = stem
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = stem.file_name().and_then(|s| s.to_str()).unwrap_or("actuator");
    figures::lines(dir, name, &panels)
}
