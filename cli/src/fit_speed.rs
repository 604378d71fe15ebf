//! `scr fit-speed`: how fast the robot of a recording moves against each model
//! (`scr_core::train::speed`). Rolls each model out on the recording's measured pressures at a
//! grid of speeds, prints the image MSE per speed and the best, writes a speeds file that
//! `scr evaluate control --model-speeds` and `scr plan --model-speeds` plan with, and a plot of
//! the MSE against the speed.
//!
//! Why a command and not a training step: the speed is a property of a model and a robot
//! together (the same model on a worn robot runs at another speed), measured on any recording
//! of that robot, like `scr identify-actuator` measures the controller.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use scr_core::data::Recording;
use scr_core::train::{Dataset, ModelSpeeds, SPEEDS_VERSION, SpeedFit, SpeedFitSettings, fit_speed_on};

use crate::evaluate::figures::{self, Panel, Series};
use crate::fsio;
use crate::inputs::{files_in, load_models};

/// Arguments of `scr fit-speed`.
#[derive(Args, Debug)]
#[command(
    after_help = "Example:\n  scr fit-speed --models static/models --recording recordings/ --out speeds.json   # a bridge's recordings of a few plans' runs\n  scr evaluate control --models static/models --model-speeds speeds.json --out report/speeds"
)]
pub struct FitSpeedArgs {
    /// Model files (`.scrmodel`), or folders of them.
    #[arg(long, num_args = 1.., required = true)]
    pub models: Vec<PathBuf>,
    /// Recordings of the robot (the authors' npz layout: frames and measured pressures), or
    /// folders of them (e.g. a bridge's recordings of a few plans' runs, whose motions the
    /// plans will make again).
    #[arg(long, num_args = 1.., required = true)]
    pub recording: Vec<PathBuf>,
    /// Lowest candidate speed.
    #[arg(long, default_value_t = 0.7, allow_negative_numbers = true)]
    pub min: f64,
    /// Highest candidate speed.
    #[arg(long, default_value_t = 1.3, allow_negative_numbers = true)]
    pub max: f64,
    /// Grid step of the candidates.
    #[arg(long, default_value_t = 0.05, allow_negative_numbers = true)]
    pub step: f64,
    /// Steps per rollout window (50: 1 s).
    #[arg(long, default_value_t = 50)]
    pub horizon: usize,
    /// Windows, evenly spaced over each recording, shared out among the recordings.
    #[arg(long, default_value_t = 100)]
    pub windows: usize,
    /// The speeds file to write (versioned JSON).
    #[arg(long)]
    pub out: PathBuf,
    /// The figure's stem (`.png` and `.svg`); default: next to --out.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

/// Runs the command.
pub fn run(args: FitSpeedArgs) -> anyhow::Result<()> {
    let settings = SpeedFitSettings {
        speeds: grid(args.min, args.max, args.step)?,
        horizon: args.horizon,
        windows: args.windows,
    };
    settings.validate()?;
    let recordings = read_recordings(&args.recording)?;
    let models = load_models(&args.models)?;
    let bar = ProgressBar::new((models.len() * settings.speeds.len()) as u64);
    if let Ok(style) = ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} rollouts, ETA {eta}") {
        bar.set_style(style.progress_chars("=> "));
    }
    let what: Vec<String> = recordings.iter().map(|(p, _)| p.display().to_string()).collect();
    let mut file = ModelSpeeds {
        version: SPEEDS_VERSION,
        recording: what.join(", "),
        models: Default::default(),
    };
    for m in &models {
        let model = m.model.as_ref().map_err(|e| anyhow::anyhow!("{e}"))?;
        let mut sets = Vec::with_capacity(recordings.len());
        for (path, rec) in &recordings {
            let data = Dataset::new(rec, model.config(), &path.display().to_string())
                .with_context(|| format!("the recording does not fit model {}", m.name))?;
            sets.push(data);
        }
        let parts: Vec<(&Dataset, std::ops::Range<usize>)> = sets.iter().map(|d| (d, 0..d.len)).collect();
        bar.set_message(m.name.clone());
        let mut fit = fit_speed_on(model, &parts, &settings, &mut |_| bar.inc(1))
            .with_context(|| format!("speed fit of {}", m.name))?;
        fit.model = Some(m.digest.clone());
        tracing::info!("{}: speed {:.3}", m.name, fit.speed);
        file.models.insert(m.name.clone(), fit);
    }
    bar.finish_and_clear();
    print_fits(&file);
    fsio::write_atomic(&args.out, file.to_json().as_bytes())?;
    let stem = args.plot.clone().unwrap_or_else(|| args.out.with_extension(""));
    plot(&file, &stem)?;
    println!("wrote {} and {}.png/.svg", args.out.display(), stem.display());
    Ok(())
}

/// The recordings of `paths` (folders give their `.npz` files, sorted), each read.
fn read_recordings(paths: &[PathBuf]) -> anyhow::Result<Vec<(PathBuf, Recording)>> {
    let files = files_in(paths, "npz", "recording")?;
    if files.is_empty() {
        bail!(
            "--recording {} holds no .npz recordings",
            paths
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(" ")
        );
    }
    files
        .into_iter()
        .map(|p| {
            let rec = Recording::from_npz(&fsio::read(&p)?)
                .with_context(|| format!("cannot read the recording {}", p.display()))?;
            Ok((p, rec))
        })
        .collect()
}

/// The candidate speeds `min, min + step, ..` up to `max` (included when on the grid).
fn grid(min: f64, max: f64, step: f64) -> anyhow::Result<Vec<f64>> {
    if !(step.is_finite() && step > 0.0) {
        bail!("--step {step} must be a positive speed step");
    }
    if !(min.is_finite() && max.is_finite() && min <= max) {
        bail!("--min {min} and --max {max} must be speeds with --min <= --max");
    }
    let n = ((max - min) / step + 1e-9).floor() as usize + 1;
    if n > 200 {
        bail!("--min {min} to --max {max} in steps of {step} is {n} candidates; at most 200");
    }
    // Rounded to 1e-9 so that 1.0 is exactly a candidate when it is on the grid.
    Ok((0..n).map(|i| ((min + step * i as f64) * 1e9).round() / 1e9).collect())
}

/// One line per model: the fit, the MSE at its learned speed and at the fit's best candidate;
/// a note where the best is at an end of the grid (the speed may lie beyond it).
fn print_fits(file: &ModelSpeeds) {
    println!("model           speed   image MSE at 1.0   at the best candidate   windows x steps");
    for (name, fit) in &file.models {
        let best = fit.table.iter().map(|x| x.1).fold(f64::INFINITY, f64::min);
        let one = fit.at_one().map_or("-".to_string(), |e| format!("{e:.3e}"));
        println!(
            "{name:<15} {:>5.3}   {one:>16}   {best:>21.3e}   {} x {}",
            fit.speed, fit.windows, fit.horizon
        );
    }
    for (name, fit) in &file.models {
        let (first, last) = (fit.table.first().map(|x| x.0), fit.table.last().map(|x| x.0));
        if Some(fit.speed) == first || Some(fit.speed) == last {
            println!(
                "note: {name}'s best speed {:.2} is an end of the grid; widen --min/--max to see past it",
                fit.speed
            );
        }
    }
}

/// The image MSE against the speed, one line per model, normalised by its MSE at 1.0 so that
/// models of different accuracy share the axis.
fn plot(file: &ModelSpeeds, stem: &Path) -> anyhow::Result<()> {
    let series = file
        .models
        .iter()
        .enumerate()
        .map(|(k, (name, fit))| Series {
            label: format!("{name} ({:.2})", fit.speed),
            points: normalised(fit),
            colour: k,
            dashed: false,
        })
        .collect();
    let panel = Panel {
        title: format!("rollout image MSE against model speed, {}", source(&file.recording)),
        x: "model speed (1: as learned)".into(),
        y: "image MSE / MSE at 1".into(),
        log_y: false,
        series,
    };
    let dir = stem
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = stem.file_name().and_then(|s| s.to_str()).unwrap_or("speeds");
    figures::lines(dir, name, &[panel])
}

/// The recordings, for a title: one by name, several by their count.
fn source(recording: &str) -> String {
    match recording.split(", ").count() {
        1 => recording.to_owned(),
        n => format!("{n} recordings"),
    }
}

fn normalised(fit: &SpeedFit) -> Vec<(f64, f64)> {
    let one = fit.at_one().unwrap_or(1.0);
    fit.table.iter().map(|(r, e)| (*r, e / one)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_holds_its_ends_and_one() {
        let g = grid(0.7, 1.3, 0.05).unwrap();
        assert_eq!(g.len(), 13);
        assert_eq!(g[0], 0.7);
        assert_eq!(g[12], 1.3);
        assert!(g.contains(&1.0));
        assert!(grid(1.0, 0.9, 0.05).unwrap_err().to_string().contains("--min"));
        assert!(grid(0.9, 1.1, 0.0).unwrap_err().to_string().contains("--step"));
        assert!(grid(0.3, 4.0, 0.001).unwrap_err().to_string().contains("at most 200"));
    }
}
