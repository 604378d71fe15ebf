//! `scr stabilize`: the stability fine-tune of a trained model's dynamics
//! (`scr_core::train::stabilize`), with progress, a loss table and the stability probe of
//! `scr eval-model` before and after.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use burn::prelude::*;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use scr_core::data::Recording;
use scr_core::model::file::save_model;
use scr_core::train::{Dataset, StabilizeConfig, Stabilizer};

use crate::evaluate::figures::{Panel, Series, lines};
use crate::{fsio, models::read_model, stability};

/// Arguments of `scr stabilize`.
#[derive(Args, Debug)]
pub struct StabilizeArgs {
    /// The trained model.
    #[arg(long)]
    model: PathBuf,
    /// The training recording (its first frames at rest; the first 80 % are used, as in training).
    #[arg(long)]
    data: PathBuf,
    /// The fine-tuned model.
    #[arg(long)]
    out: PathBuf,
    /// Settings: a TOML file of `StabilizeConfig` fields, missing ones keep their defaults
    /// (listed by --help).
    #[arg(long, conflicts_with = "preset", long_help = config_help())]
    config: Option<PathBuf>,
    /// Named settings instead of `--config`: `stability` (the defaults) or `long-horizon`
    /// (50-step data rollouts, 1500 steps, rest terms at 0.3: the models predict better over
    /// the seconds a plan runs; docs/training.md).
    #[arg(long, value_enum)]
    preset: Option<StabilizePreset>,
    /// Override the number of optimiser steps.
    #[arg(long)]
    iterations: Option<usize>,
    /// Write the loss per step as CSV here, and its figure next to it (same stem, `.png` and
    /// `.svg`).
    #[arg(long)]
    history: Option<PathBuf>,
}

/// `--config`'s long help, its defaults written from `StabilizeConfig::default()`.
pub fn config_help() -> String {
    crate::help::settings_help(
        "Settings: a TOML file of `StabilizeConfig` fields (docs: \
         scr_core::train::stabilize::StabilizeConfig); missing fields keep their defaults.",
        &scr_core::train::stabilize::StabilizeConfig::default(),
    )
}

/// The named settings of `scr stabilize --preset`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum StabilizePreset {
    /// The stability fine-tune (models that hold rest): the defaults.
    Stability,
    /// `StabilizeConfig::long_horizon`.
    LongHorizon,
}

fn settings(args: &StabilizeArgs) -> anyhow::Result<StabilizeConfig> {
    let mut cfg = match (&args.config, args.preset) {
        (Some(p), _) => toml::from_str(&String::from_utf8(fsio::read(p)?).context("the settings are not UTF-8")?)
            .with_context(|| format!("cannot read the settings {}", p.display()))?,
        (None, Some(StabilizePreset::LongHorizon)) => StabilizeConfig::long_horizon(),
        (None, _) => StabilizeConfig::default(),
    };
    if let Some(n) = args.iterations {
        cfg.iterations = n;
    }
    cfg.validate()?;
    Ok(cfg)
}

/// Runs the fine-tune and writes the model (atomically).
pub fn run(args: StabilizeArgs) -> anyhow::Result<()> {
    let cfg = settings(&args)?;
    let plain = Device::flex();
    let model = read_model(&args.model, &plain)?;
    let rec = Recording::from_npz(&fsio::read(&args.data)?)
        .with_context(|| format!("cannot load recording {}", args.data.display()))?;
    let data = Dataset::new(&rec, model.config(), &args.data.display().to_string())?;
    let train = 0..(data.len as f64 * 0.8) as usize;
    println!("before:");
    stability::run(&model, &data, 10.0, None)?;
    let mut tuner = Stabilizer::new(&model, &data, train, cfg.clone(), &plain.clone().autodiff())?;
    let bar = ProgressBar::new(cfg.iterations as u64).with_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} steps, {elapsed} (eta {eta}) {msg}")
            .expect("a fixed template"),
    );
    while !tuner.finished() {
        let r = tuner.step()?;
        bar.set_message(format!(
            "data {:.3} hold {:.3} back {:.3} ({} steps)",
            r.data, r.hold, r.back, r.rollout_steps
        ));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let (first, last) = (tuner.history()[0], *tuner.history().last().expect("at least one step"));
    println!(
        "fine-tune, {} steps: data {:.4} -> {:.4}, hold {:.4} -> {:.4}, return {:.4} -> {:.4} (latent stds squared, log(1 + d^2))",
        cfg.iterations, first.data, last.data, first.hold, last.hold, first.back, last.back
    );
    let mut stats = model
        .config()
        .trained
        .clone()
        .context("the model has no training statistics")?;
    stats.stabilized += cfg.iterations;
    let tuned = tuner.model(&plain)?.with_trained(stats)?;
    println!("after:");
    stability::run(&tuned, &data, 10.0, None)?;
    fsio::write_atomic(&args.out, &save_model(&tuned)?)?;
    if let Some(h) = &args.history {
        if let Some(dir) = h.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        }
        let mut s = String::from("iteration,rollout_steps,data,hold,back\n");
        for r in tuner.history() {
            let _ = writeln!(
                s,
                "{},{},{:e},{:e},{:e}",
                r.iteration, r.rollout_steps, r.data, r.hold, r.back
            );
        }
        fsio::write_atomic(h, s.as_bytes())?;
        figure(h, tuner.history())?;
    }
    println!("model: {}", args.out.display());
    Ok(())
}

/// The three terms over the steps, log scale, next to the history CSV.
fn figure(csv: &std::path::Path, history: &[scr_core::train::StabilizeRecord]) -> anyhow::Result<()> {
    let dir = csv
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(std::path::Path::new("."));
    let stem = csv
        .file_stem()
        .map_or("stabilize".into(), |s| s.to_string_lossy().into_owned());
    let term = |label: &str, colour: usize, f: fn(&scr_core::train::StabilizeRecord) -> f64| Series {
        label: label.into(),
        points: history.iter().map(|r| (r.iteration as f64 + 1.0, f(r))).collect(),
        colour,
        dashed: false,
    };
    let panel = Panel {
        title: "stability fine-tune".into(),
        x: "step".into(),
        y: "loss (latent stds)".into(),
        log_y: true,
        series: vec![
            term("data (squared error)", 0, |r| r.data),
            term("hold rest (log(1 + d^2))", 1, |r| r.hold),
            term("return to rest (log(1 + d^2))", 2, |r| r.back),
        ],
    };
    lines(dir, &stem, &[panel])
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: StabilizeArgs,
    }

    fn parse(extra: &[&str]) -> Result<StabilizeArgs, clap::Error> {
        let base = ["scr", "--model", "m.scrmodel", "--data", "d.npz", "--out", "o.scrmodel"];
        Cli::try_parse_from(base.iter().chain(extra)).map(|c| c.args)
    }

    #[test]
    fn a_preset_names_its_settings_and_excludes_a_settings_file() {
        assert_eq!(settings(&parse(&[]).unwrap()).unwrap(), StabilizeConfig::default());
        let long = settings(&parse(&["--preset", "long-horizon"]).unwrap()).unwrap();
        assert_eq!((long.horizon, long.iterations, long.stability_weight), (50, 1500, 0.3));
        let fewer = settings(&parse(&["--preset", "long-horizon", "--iterations", "7"]).unwrap()).unwrap();
        assert_eq!(
            (fewer.horizon, fewer.iterations),
            (50, 7),
            "--iterations still overrides"
        );
        let e = parse(&["--preset", "long-horizon", "--config", "s.toml"])
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("--config") && e.contains("--preset"), "{e}");
        let e = parse(&["--preset", "longer"]).err().unwrap().to_string();
        assert!(e.contains("long-horizon"), "the error lists the presets: {e}");
    }
}
