//! `scr import-torch` and `scr conformance`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use burn::prelude::*;
use clap::{Args, ValueEnum};
use scr_core::model::conformance::{Measure, check_conformance};
use scr_core::model::file::{load_model, save_model};
use scr_core::model::import::{CodeVariant, model_from_torch};
use scr_core::model::{DecoderConfig, DynamicsConfig, LatentModel};

use crate::{fsio, torch};

/// Which version of the authors' code wrote the checkpoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Variant {
    /// The RA-L paper's code (the published checkpoints).
    Ral,
    /// The control paper's code.
    Control,
}

/// Arguments of `scr import-torch`.
#[derive(Args, Debug)]
#[command(
    after_help = "Example:\n  scr import-torch --checkpoint run/model_checkpoint.pt --config run/config.json --out von.scrmodel"
)]
pub struct ImportArgs {
    /// The authors' `model_checkpoint.pt`.
    #[arg(long)]
    checkpoint: PathBuf,
    /// The run's `config.json`.
    #[arg(long)]
    config: PathBuf,
    /// Code version (default: inferred from config.json; control-paper configs have `use_linear_control`).
    #[arg(long, value_enum)]
    variant: Option<Variant>,
    /// Output model file (written atomically).
    #[arg(long)]
    out: PathBuf,
}

/// Arguments of `scr conformance`.
#[derive(Args, Debug)]
pub struct ConformanceArgs {
    /// Model file.
    #[arg(long)]
    model: PathBuf,
    /// `reference_outputs.npz` computed with the authors' PyTorch code.
    #[arg(long)]
    reference: PathBuf,
}

/// Arguments of `scr init-model`.
#[derive(Args, Debug)]
pub struct InitArgs {
    /// Model preset (koopman, koopman_abcd, mlp, mlp_abcd, oscillator, von, von_ablation1..7).
    #[arg(long)]
    preset: String,
    /// Seed of the initialisation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output model file.
    #[arg(long)]
    out: PathBuf,
}

/// `scr init-model`: an untrained model with the authors' initialisation.
pub fn init(args: InitArgs) -> anyhow::Result<()> {
    let device = Device::flex();
    let cfg = scr_core::model::ModelConfig::preset(&args.preset)?;
    let model = LatentModel::new(cfg, args.seed, &device)?;
    fsio::write_atomic(&args.out, &save_model(&model)?)?;
    println!(
        "wrote {} (untrained)\n  {}",
        args.out.display(),
        describe(&model)
    );
    Ok(())
}

/// Reads a model file.
pub fn read_model(path: &Path, device: &Device) -> anyhow::Result<LatentModel> {
    let bytes = fsio::read(path)?;
    load_model(&bytes, device).with_context(|| format!("cannot load model {}", path.display()))
}

/// One line describing a model.
pub fn describe(model: &LatentModel) -> String {
    let c = model.config();
    let dynamics = match &c.dynamics {
        DynamicsConfig::Koopman { .. } => "Koopman".to_string(),
        DynamicsConfig::Mlp { .. } => "MLP".to_string(),
        DynamicsConfig::Oscillator {
            node_dim,
            damping,
            integrator,
            ..
        } => {
            format!("oscillator ({node_dim}-D nodes, {damping:?} damping, {integrator:?})")
        }
    };
    let decoder = match &c.decoder {
        DecoderConfig::Deconv => "deconv decoder".to_string(),
        DecoderConfig::Abcd(a) => format!("ABCD ({} maps)", c.latent_dim / a.dims_per_map),
    };
    format!(
        "{}: {dynamics}, {decoder}, L = {}, {}x{}x{} images, {} inputs x {} delays, dt = {} s, {} parameters",
        c.name,
        c.latent_dim,
        c.channels,
        c.resolution,
        c.resolution,
        c.actuation_dim,
        c.actuation_delays,
        c.dt,
        model.num_params()
    )
}

/// `scr import-torch`.
pub fn import(args: ImportArgs) -> anyhow::Result<()> {
    let device = Device::flex();
    let map = torch::read_checkpoint(&args.checkpoint)?;
    let json = String::from_utf8(fsio::read(&args.config)?)
        .with_context(|| format!("{} is not UTF-8 text", args.config.display()))?;
    let variant = args.variant.map(|v| match v {
        Variant::Ral => CodeVariant::Ral,
        Variant::Control => CodeVariant::Control,
    });
    let model = model_from_torch(map, &json, variant, &device).with_context(|| {
        format!(
            "cannot convert {} with {}",
            args.checkpoint.display(),
            args.config.display()
        )
    })?;
    fsio::write_atomic(&args.out, &save_model(&model)?)?;
    println!("wrote {}", args.out.display());
    println!("  {}", describe(&model));
    Ok(())
}

/// `scr conformance`: prints the error per key; fails above tolerance.
pub fn conformance(args: ConformanceArgs) -> anyhow::Result<()> {
    let device = Device::flex();
    let model = read_model(&args.model, &device)?;
    let reference = fsio::read(&args.reference)?;
    let reports = check_conformance(&model, &reference, &device)
        .with_context(|| format!("cannot check against {}", args.reference.display()))?;
    println!("{}", describe(&model));
    println!(
        "{:<18} {:<10} {:>12} {:>10}  result",
        "key", "measure", "error", "tolerance"
    );
    let mut failed = Vec::new();
    for r in &reports {
        let measure = match r.measure {
            Measure::Absolute => "max abs",
            Measure::Relative => "relative",
        };
        println!(
            "{:<18} {:<10} {:>12.3e} {:>10.0e}  {}",
            r.key,
            measure,
            r.error,
            r.tolerance,
            if r.passed() { "ok" } else { "FAIL" }
        );
        if !r.passed() {
            failed.push(r.key.clone());
        }
    }
    if !failed.is_empty() {
        anyhow::bail!(
            "{} of {} outputs exceed tolerance: {}",
            failed.len(),
            reports.len(),
            failed.join(", ")
        );
    }
    println!("all {} outputs within tolerance", reports.len());
    Ok(())
}
