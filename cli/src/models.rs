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
    /// What the robot looks like at rest, stored in the model file (the page and the planner
    /// start from it): an `.npz` whose `images` hold frames of the model's shape (a
    /// recording: its first frame, a rest frame when it starts at rest). `FILE.npz:K` takes
    /// frame K.
    #[arg(long, value_name = "FILE.npz[:K]")]
    rest_from: Option<String>,
    /// Frames of the robot in several states (`images` of the model's shape, e.g. frames the
    /// model decoded): the planner's latent std is measured on them and the live view's motion
    /// envelope taken from them, so the imported model can plan like a trained one. Its
    /// pressure range is then the authors' excitation range, 0-0.86 bar per chamber.
    #[arg(long, value_name = "FILE.npz")]
    states: Option<PathBuf>,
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
    println!("wrote {} (untrained)\n  {}", args.out.display(), describe(&model));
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
    let model = match &args.rest_from {
        Some(spec) => {
            let frame = rest_frame_from(spec, model.config().frame_shape())?;
            model.with_rest_frame(&frame)?
        }
        None => model,
    };
    let model = match &args.states {
        Some(path) => {
            let stats = stats_from_states(&model, path)?;
            println!(
                "  latent std {:.4} over the states of {}",
                stats.latent_std,
                path.display()
            );
            model.with_trained(stats)?
        }
        None => model,
    };
    fsio::write_atomic(&args.out, &save_model(&model)?)?;
    println!("wrote {}", args.out.display());
    println!("  {}", describe(&model));
    if model.config().rest_frame.is_none() {
        println!(
            "  no rest frame stored (--rest-from FRAMES.npz): plans and the page need one for a model not of the twin's format"
        );
    }
    Ok(())
}

/// The pressure range of the authors' excitations (in the authors' data-collection code: 0 to 0.86 bar), per chamber.
const AUTHORS_PRESSURE_RANGE: [f64; 2] = [0.0, 0.86];

/// What training would have measured, from frames of the robot in several states: the latent
/// std of their encodings and their per-pixel maximum.
fn stats_from_states(model: &LatentModel, path: &Path) -> anyhow::Result<scr_core::model::TrainedStats> {
    let frames =
        scr_core::data::read_frames(&fsio::read(path)?).with_context(|| format!("--states {}", path.display()))?;
    let shape = model.config().frame_shape();
    anyhow::ensure!(
        frames.shape() == shape,
        "--states {}: its frames are {}, the model takes {shape}",
        path.display(),
        frames.shape()
    );
    let images: Vec<f32> = (0..frames.count).flat_map(|i| frames.frame_f32(i)).collect();
    let latent_std = scr_core::train::latent_std_of(model, images.clone(), frames.count)
        .with_context(|| format!("--states {}", path.display()))?;
    let mut envelope = vec![0.0f32; shape.len()];
    for f in images.chunks(shape.len()) {
        envelope.iter_mut().zip(f).for_each(|(e, &v)| *e = e.max(v));
    }
    Ok(scr_core::model::TrainedStats {
        latent_std,
        pressure_range: vec![AUTHORS_PRESSURE_RANGE; model.config().actuation_dim],
        motion_envelope: envelope
            .iter()
            .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
            .collect(),
        train_preset: "imported (scr import-torch)".into(),
        epochs: 0,
        stabilized: 0,
    })
}

/// Frame K (default 0) of the `images` of `FILE.npz[:K]`, `[0, 1]`, checked to be of
/// `shape` (the model's).
pub fn rest_frame_from(spec: &str, shape: scr_core::data::FrameShape) -> anyhow::Result<Vec<f32>> {
    let (path, index) = match spec.rsplit_once(':') {
        Some((p, k)) if !k.is_empty() && k.bytes().all(|b| b.is_ascii_digit()) => (p, k.parse::<usize>()?),
        _ => (spec, 0),
    };
    let frames = scr_core::data::read_frames(&fsio::read(Path::new(path))?)
        .with_context(|| format!("--rest-from {path}: no frames to read"))?;
    anyhow::ensure!(
        frames.shape() == shape,
        "--rest-from {path}: its frames are {}, the model takes {}: give frames of the model's camera",
        frames.shape(),
        shape
    );
    anyhow::ensure!(
        index < frames.count,
        "--rest-from {path}:{index}: the file has {} frames",
        frames.count
    );
    Ok(frames.frame_f32(index))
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
