//! `scr train` and `scr eval-model`: train a preset on a recording with progress, loss
//! history (CSV, PNG, SVG), atomic checkpoints and exact resume; evaluate any model file.
//!
//! A run directory holds:
//!
//! | file | content |
//! |---|---|
//! | `train.json` | the training settings (written at the start) |
//! | `checkpoint.scrckpt` | the last completed epoch: model, optimiser state, history |
//! | `history.csv` | per epoch: horizon, lr, every training loss term, validation total |
//! | `loss.png`, `loss.svg` | the loss history |
//! | `model.scrmodel` | the trained model with its statistics (latent std, ranges) |
//! | `eval.csv`, `eval.json` | the evaluation table |

use std::fmt::Write as _;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use burn::prelude::*;
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use scr_core::data::{Recording, StaticSetParams, derive_static_set};
use scr_core::model::file::save_model;
use scr_core::model::{LatentModel, ModelConfig, TrainedStats};
use scr_core::train::Dataset;
use scr_core::train::{EpochRecord, EvalReport, EvalSettings, LossValues, TrainConfig, Trainer, evaluate};

use crate::{fsio, models::read_model, plot, stability};

/// Compute backend.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Backend {
    /// burn's pure-Rust CPU backend (multi-threaded).
    Flex,
    /// burn's wgpu backend (Vulkan, Metal, DX12; needs a build with `--features wgpu`).
    Wgpu,
}

/// Arguments of `scr train`.
#[derive(Args, Debug)]
#[command(
    after_help = "Examples:\n  scr train --preset von --data data/twin_smooth.npz --val data/twin_steps.npz --out runs/von\n  scr train --preset von --data data/twin_smooth.npz --val data/twin_steps.npz --out runs/von --resume\n  scr train --preset koopman_abcd@paper --data smooth.npz --out runs/kabcd --backend wgpu\n\nPresets: <model>[@cpu|@paper|@tiny]; <model> is koopman, koopman_abcd, mlp, mlp_abcd, oscillator,\nvon or von_ablation1..7. @cpu (the default) fits one model in under 45 min on a 2-core CPU;\n@paper is the paper's 500-epoch protocol (175 for ablations)."
)]
pub struct TrainArgs {
    /// Training preset, e.g. `von`, `von@paper`, `koopman_abcd@cpu`.
    #[arg(long)]
    preset: String,
    /// Training recording (npz, the authors' layout).
    #[arg(long)]
    data: PathBuf,
    /// Validation recording (e.g. the step recording). Without it the last 20 % of --data.
    #[arg(long)]
    val: Option<PathBuf>,
    /// Static set for the hold test and the latent std (default: derived from --val).
    #[arg(long = "static")]
    static_set: Option<PathBuf>,
    /// Run directory.
    #[arg(long)]
    out: PathBuf,
    /// Continue from the run directory's last checkpoint.
    #[arg(long)]
    resume: bool,
    /// Compute backend.
    #[arg(long, value_enum, default_value_t = Backend::Flex)]
    backend: Backend,
    /// Seed (initialisation and noise).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Override the preset's number of epochs (with --resume: extend a finished or running run).
    #[arg(long)]
    epochs: Option<usize>,
    /// Write a checkpoint every N epochs (default: the preset's; always at the end).
    #[arg(long)]
    checkpoint_every: Option<usize>,
    /// Stop after this many epochs in this invocation (the run stays resumable).
    #[arg(long)]
    max_epochs_now: Option<usize>,
    /// Autodiff graphs a step's loss is spread over, run at once (default: the preset's 2 on
    /// the CPU, 1 with --backend wgpu; 1 = one graph). More can help on more cores. It changes
    /// the gradients' rounding, not the losses; on --resume it applies from here on.
    #[arg(long)]
    lanes: Option<usize>,
}

/// Arguments of `scr eval-model`.
#[derive(Args, Debug)]
#[command(
    after_help = "Example:\n  scr eval-model --model static/models/von.scrmodel --data data/twin_steps.npz --out von_eval.csv"
)]
pub struct EvalArgs {
    /// Model file.
    #[arg(long)]
    model: PathBuf,
    /// Validation recording (all of it is used).
    #[arg(long)]
    data: PathBuf,
    /// Static set (default: derived from --data when it is a step recording).
    #[arg(long = "static")]
    static_set: Option<PathBuf>,
    /// Write the table as CSV here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Minutes of the stability probe: hold rest that long, and return to rest after 5 s at
    /// each corner of the slider box (-100..200 kPa per channel) and at each channel's ends
    /// alone; 0 skips it.
    #[arg(long, default_value_t = 10.0)]
    hold_minutes: f64,
    /// Write the probe's table (`stability.csv`) and figure (`stability.png`, `.svg`) here.
    #[arg(long)]
    stability_out: Option<PathBuf>,
    /// Fail (exit status 1) when the model does not pass the probe: a model that cannot
    /// hold still is not to be shipped.
    #[arg(long)]
    require_stable: bool,
}

fn device(backend: Backend) -> anyhow::Result<Device> {
    match backend {
        Backend::Flex => Ok(Device::flex()),
        #[cfg(feature = "wgpu")]
        Backend::Wgpu => Ok(Device::wgpu(Default::default())),
        #[cfg(not(feature = "wgpu"))]
        Backend::Wgpu => {
            bail!("this build has no wgpu backend; rebuild with `cargo build --release -p scr-cli --features wgpu`")
        }
    }
}

fn read_recording(path: &Path) -> anyhow::Result<Recording> {
    Recording::from_npz(&fsio::read(path)?).with_context(|| format!("cannot load recording {}", path.display()))
}

fn static_from(steps: &Recording, model: &ModelConfig, what: &Path) -> Option<Dataset> {
    let (set, _) = derive_static_set(steps, StaticSetParams::at(steps.dt)).ok()?;
    let mut set = set;
    set.dt = steps.dt;
    Dataset::new(&set, model, &what.display().to_string()).ok()
}

/// Keeps this process's freed tensor memory for reuse: the training step allocates and frees
/// the same large buffers every step, and glibc would otherwise return them to the kernel
/// and page-fault them back in (measured: about 5 % of a step).
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only tunes the allocator; called before any training allocation.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}

fn history_csv(history: &[EpochRecord]) -> String {
    let mut s = String::from("epoch,horizon,lr,steps");
    for n in LossValues::NAMES {
        let _ = write!(s, ",train_{n}");
    }
    s.push_str(",val_total,val_recon_dyn\n");
    for r in history {
        let _ = write!(s, "{},{},{:e},{}", r.epoch, r.horizon, r.lr, r.steps);
        for v in r.train.to_array() {
            let _ = write!(s, ",{v:e}");
        }
        match r.val {
            Some(v) => {
                let _ = writeln!(s, ",{:e},{:e}", v.total, v.recon_dyn);
            }
            None => s.push_str(",,\n"),
        }
    }
    s
}

/// The evaluation table as CSV (one row per model).
pub fn eval_csv(reports: &[EvalReport]) -> String {
    let mut s = String::from(
        "model,windows,mse_0.5s,mse_1s,reconstruction,hold_states,hold_latent_drift,hold_image_mse,hold_image_mse_start,latent_std\n",
    );
    for r in reports {
        let at = |n: usize| r.multi_step.iter().find(|(h, _)| *h == n).map_or(f64::NAN, |(_, v)| *v);
        let _ = writeln!(
            s,
            "{},{},{:e},{:e},{:e},{},{:e},{:e},{:e},{:e}",
            r.model,
            r.windows,
            at(25),
            at(50),
            r.reconstruction,
            r.hold_states,
            r.hold_latent_drift,
            r.hold_image_mse,
            r.hold_image_mse_start,
            r.latent_std
        );
    }
    s
}

/// The evaluation of a model of step `dt` (s).
fn print_report(r: &EvalReport, dt: f64) {
    println!(
        "evaluation of {} ({} validation windows, {} static states):",
        r.model, r.windows, r.hold_states
    );
    for (n, v) in &r.multi_step {
        println!("  multi-step image MSE, {:>4.2} s ({n} steps): {v:.3e}", *n as f64 * dt);
    }
    println!("  reconstruction of the start frames:  {:.3e}", r.reconstruction);
    println!(
        "  static hold 500 steps: latent drift {:.3} latent std, image MSE {:.3e} (at start {:.3e})",
        r.hold_latent_drift, r.hold_image_mse, r.hold_image_mse_start
    );
    println!("  latent std (for planning): {:.4}", r.latent_std);
}

/// A run directory (see the module docs for its files).
struct RunDir {
    out: PathBuf,
}

impl RunDir {
    fn create(out: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        Ok(Self { out: out.to_path_buf() })
    }

    fn path(&self, file: &str) -> PathBuf {
        self.out.join(file)
    }

    fn checkpoint(&self) -> PathBuf {
        self.path("checkpoint.scrckpt")
    }

    /// After an epoch: the checkpoint when due (and at the end), the history and its plots.
    fn save_epoch(&self, trainer: &Trainer) -> anyhow::Result<()> {
        if trainer.epochs_done().is_multiple_of(trainer.config.checkpoint_every) || trainer.finished() {
            fsio::write_atomic(&self.checkpoint(), &trainer.checkpoint()?)?;
        }
        fsio::write_atomic(&self.path("history.csv"), history_csv(trainer.history()).as_bytes())?;
        let title = format!("{} loss", trainer.config.name);
        plot::loss_history(
            trainer.history(),
            &title,
            &self.path("loss.png"),
            &self.path("loss.svg"),
        )
    }

    /// The trained model and its evaluation.
    fn save_final(&self, model: &LatentModel, report: &EvalReport) -> anyhow::Result<()> {
        fsio::write_atomic(&self.path("model.scrmodel"), &save_model(model)?)?;
        fsio::write_atomic(
            &self.path("eval.csv"),
            eval_csv(std::slice::from_ref(report)).as_bytes(),
        )?;
        fsio::write_atomic(
            &self.path("eval.json"),
            serde_json::to_string_pretty(report)?.as_bytes(),
        )?;
        Ok(())
    }
}

/// What a run trains and validates on, loaded and checked before any training.
struct Inputs {
    data: Dataset,
    train_range: Range<usize>,
    /// A separate validation recording (else the end of `data`).
    val_data: Option<Dataset>,
    val_range: Range<usize>,
    static_set: Option<Dataset>,
}

impl Inputs {
    /// The recordings, checked against `model_cfg`; a preset (written for the twin's gray
    /// 32x32 at 50 Hz) is first made for the training recording's frames, rate and inputs
    /// (said on the terminal). Returns the model config the data was checked against.
    fn load(args: &TrainArgs, cfg: &TrainConfig, model_cfg: &ModelConfig) -> anyhow::Result<(Self, ModelConfig)> {
        let rec = read_recording(&args.data)?;
        let mut model_cfg = model_cfg.clone();
        if model_cfg.format() != rec.format() {
            model_cfg = model_cfg
                .for_format(&rec.format())
                .with_context(|| format!("the model for {}", args.data.display()))?;
            if !args.resume {
                println!(
                    "model `{}` made for the data: {}",
                    model_cfg.name,
                    rec.format().describe()
                );
            }
        }
        let model_cfg = &model_cfg;
        let data = Dataset::new(&rec, model_cfg, &args.data.display().to_string())?;
        let (val_data, val_range, train_range, val_rec) = match &args.val {
            Some(p) => {
                let vr = read_recording(p)?;
                let vd = Dataset::new(&vr, model_cfg, &p.display().to_string())?;
                let n = vd.len;
                (Some(vd), 0..n, 0..data.len, Some(vr))
            }
            None => {
                let split = (data.len as f64 * cfg.train_fraction) as usize;
                (None, split..data.len, 0..split, None)
            }
        };
        let static_set = match (&args.static_set, &val_rec) {
            (Some(p), _) => Some(Dataset::new(&read_recording(p)?, model_cfg, &p.display().to_string())?),
            (None, Some(vr)) => static_from(vr, model_cfg, args.val.as_deref().unwrap_or(Path::new("val"))),
            (None, None) => None,
        };
        if let Some(vd) = &val_data
            && vd.len < EvalSettings::default().horizons.iter().max().copied().unwrap_or(50) + 3
        {
            let name = args.val.as_ref().map_or(String::new(), |p| p.display().to_string());
            bail!("{name}: {} frames is too short for the evaluation horizon", vd.len);
        }
        Ok((
            Self {
                data,
                train_range,
                val_data,
                val_range,
                static_set,
            },
            model_cfg.clone(),
        ))
    }

    /// The validation data and range (a separate recording or the end of the training data).
    fn validation(&self) -> (&Dataset, Range<usize>) {
        (self.val_data.as_ref().unwrap_or(&self.data), self.val_range.clone())
    }
}

/// The preset with the command line's overrides.
fn settings(args: &TrainArgs) -> anyhow::Result<(TrainConfig, ModelConfig)> {
    let (mut cfg, model_cfg) = TrainConfig::preset(&args.preset)?;
    cfg.seed = args.seed;
    if let Some(e) = args.epochs {
        if e == 0 {
            bail!("--epochs must be > 0");
        }
        cfg.epochs = e;
    }
    if let Some(n) = args.checkpoint_every {
        if n == 0 {
            bail!("--checkpoint-every must be > 0");
        }
        cfg.checkpoint_every = n;
    }
    match args.lanes {
        Some(n) if !(1..=64).contains(&n) => bail!("--lanes {n}: must be in 1..=64"),
        Some(n) => cfg.lanes = n,
        // The GPU runs each kernel across its cores already; a second graph only adds copies.
        None if matches!(args.backend, Backend::Wgpu) => cfg.lanes = 1,
        None => {}
    }
    Ok((cfg, model_cfg))
}

/// A fresh run (refusing a directory that holds one), or the checkpoint's with `--resume`.
fn open_trainer(
    args: &TrainArgs,
    run: &RunDir,
    cfg: &TrainConfig,
    model_cfg: &ModelConfig,
    ad: &Device,
) -> anyhow::Result<Trainer> {
    let ckpt = run.checkpoint();
    if !args.resume {
        if ckpt.exists() {
            bail!(
                "{} already holds a run; pass --resume to continue it or choose another --out",
                args.out.display()
            );
        }
        fsio::write_atomic(&run.path("train.json"), serde_json::to_string_pretty(cfg)?.as_bytes())?;
        return Ok(Trainer::new(cfg.clone(), model_cfg.clone(), ad)?);
    }
    let bytes = fsio::read(&ckpt).context("--resume needs the run directory's checkpoint")?;
    let mut t = Trainer::from_checkpoint(&bytes, Some(&cfg.name), ad)
        .with_context(|| format!("cannot resume from {}", ckpt.display()))?;
    // `--epochs` on resume extends (or shortens) the run; the rest of the settings are the
    // checkpoint's.
    if let Some(e) = args.epochs {
        if e < t.epochs_done() {
            bail!("--epochs {e} is below the {} epochs already done", t.epochs_done());
        }
        t.config.epochs = e;
    }
    if args.lanes.is_some() {
        t.config.lanes = cfg.lanes;
    }
    tracing::info!(
        "resuming {} at epoch {}/{} (step {})",
        t.config.name,
        t.epochs_done(),
        t.config.epochs,
        t.steps()
    );
    Ok(t)
}

/// Trains epoch after epoch with a progress bar, saving after each, until the run is done or
/// `--max-epochs-now` epochs were trained in this call.
fn run_epochs(
    trainer: &mut Trainer,
    inputs: &Inputs,
    run: &RunDir,
    max_now: Option<usize>,
    ad: &Device,
) -> anyhow::Result<()> {
    let epochs = trainer.config.epochs;
    let total_steps: usize = (trainer.epochs_done()..epochs)
        .map(|e| trainer.epoch_batches(&inputs.data, inputs.train_range.clone(), e).len())
        .sum();
    let bar = ProgressBar::new(total_steps as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} steps, ETA {eta} {msg}")
            .expect("progress template"),
    );
    let mut this_call = 0;
    while !trainer.finished() && max_now.is_none_or(|m| this_call < m) {
        let h = trainer.config.horizon(trainer.epochs_done());
        let record = trainer.run_epoch(
            &inputs.data,
            inputs.train_range.clone(),
            Some(inputs.validation()),
            ad,
            &mut |s| {
                bar.inc(1);
                bar.set_message(format!(
                    "epoch {}/{epochs} H={h} loss {:.4e}",
                    s.epoch + 1,
                    s.loss.total
                ));
            },
        )?;
        this_call += 1;
        bar.println(format!(
            "epoch {:>3}/{epochs} H={:>2} lr {:.1e}: train {:.4e} (static {:.3e}, dyn img {:.3e}, latent {:.3e}) val {:.4e}",
            record.epoch + 1,
            record.horizon,
            record.lr,
            record.train.total,
            record.train.recon_static,
            record.train.recon_dyn,
            record.train.dynamics,
            record.val.map_or(f64::NAN, |v| v.total)
        ));
        run.save_epoch(trainer)?;
    }
    bar.finish_and_clear();
    Ok(())
}

/// Evaluates the trained model on the CPU (where `evaluate` builds its inputs, whatever the
/// training backend), records the statistics in it, saves it.
fn finish(trainer: &Trainer, inputs: &Inputs, run: &RunDir) -> anyhow::Result<()> {
    let model = trainer.inference_model(&Device::flex())?;
    let (eval_data, eval_range) = inputs.validation();
    let report = evaluate(
        &model,
        eval_data,
        eval_range,
        inputs.static_set.as_ref(),
        &EvalSettings::default(),
    )?;
    print_report(&report, model.config().dt);
    let stats = TrainedStats {
        latent_std: report.latent_std,
        pressure_range: inputs.data.pressure_range(inputs.train_range.clone()),
        motion_envelope: inputs.data.motion_envelope(inputs.train_range.clone()),
        train_preset: trainer.config.name.clone(),
        epochs: trainer.epochs_done(),
        stabilized: 0,
    };
    // What the robot looks like at rest: the training recording's first frame (its leading
    // rest; every recording we make starts vented and settled).
    let rest = &inputs.data.frames[..inputs.data.frame_len];
    run.save_final(&model.with_trained(stats)?.with_rest_frame(rest)?, &report)?;
    println!("model: {}", run.path("model.scrmodel").display());
    Ok(())
}

/// `scr train`: every bad input is reported before any training, then epochs with progress,
/// checkpoints and plots, then the evaluated model.
pub fn train(args: TrainArgs) -> anyhow::Result<()> {
    keep_freed_memory();
    let (cfg, model_cfg) = settings(&args)?;
    let ad = device(args.backend)?.autodiff();
    let (inputs, model_cfg) = Inputs::load(&args, &cfg, &model_cfg)?;
    let run = RunDir::create(&args.out)?;
    let mut trainer = open_trainer(&args, &run, &cfg, &model_cfg, &ad)?;
    trainer.check_data(&inputs.data, inputs.train_range.clone())?;
    let start = Instant::now();
    run_epochs(&mut trainer, &inputs, &run, args.max_epochs_now, &ad)?;
    let secs = start.elapsed().as_secs_f64();
    if !trainer.finished() {
        fsio::write_atomic(&run.checkpoint(), &trainer.checkpoint()?)?;
        println!(
            "stopped after epoch {}/{} ({secs:.0} s); continue with the same command and --resume",
            trainer.epochs_done(),
            trainer.config.epochs
        );
        return Ok(());
    }
    tracing::info!("trained {} in {secs:.0} s", trainer.config.name);
    finish(&trainer, &inputs, &run)
}

/// `scr eval-model`.
pub fn eval_model(args: EvalArgs) -> anyhow::Result<()> {
    let device = Device::flex();
    let model = read_model(&args.model, &device)?;
    let rec = read_recording(&args.data)?;
    let data = Dataset::new(&rec, model.config(), &args.data.display().to_string())?;
    let static_set = match &args.static_set {
        Some(p) => Some(Dataset::new(
            &read_recording(p)?,
            model.config(),
            &p.display().to_string(),
        )?),
        None => static_from(&rec, model.config(), &args.data),
    };
    let report = evaluate(
        &model,
        &data,
        0..data.len,
        static_set.as_ref(),
        &EvalSettings::default(),
    )?;
    print_report(&report, model.config().dt);
    if let Some(out) = &args.out {
        fsio::write_atomic(out, eval_csv(std::slice::from_ref(&report)).as_bytes())?;
    }
    if args.hold_minutes > 0.0 {
        let stable = stability::run(&model, &data, args.hold_minutes, args.stability_out.as_deref())?;
        if args.require_stable && !stable {
            bail!(
                "{} does not hold still (see above); do not ship it as is",
                args.model.display()
            );
        }
    } else if args.require_stable {
        bail!("--require-stable needs the probe (--hold-minutes above 0)");
    }
    Ok(())
}
