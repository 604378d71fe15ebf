//! `scr`: record datasets on the physics twin, train, import, check conformance, design
//! target sets, plan, run the paper's evaluation, and track target sets in closed loop.

use clap::{Parser, Subcommand};
use scr_cli::{design, evaluate, fit_speed, identify, models, plan, record, stabilize, track, train};

/// Soft continuum robot: learned latent dynamics and open-loop control.
#[derive(Parser, Debug)]
#[command(name = "scr", version, about, propagate_version = true)]
struct Cli {
    /// Log more (-v: debug, -vv: trace). RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Record a dataset on the physics twin, or derive the static set from a step recording.
    Record(record::RecordArgs),
    /// Convert an authors' PyTorch checkpoint (model_checkpoint.pt + config.json) to a model file.
    ImportTorch(models::ImportArgs),
    /// Check a model against PyTorch reference outputs; fails above tolerance.
    Conformance(models::ConformanceArgs),
    /// Write an untrained model of a preset (a starting point, and for tests).
    InitModel(models::InitArgs),
    /// Train a model preset on a recording (progress, loss plots, checkpoints, --resume).
    Train(train::TrainArgs),
    /// Evaluate a model on a recording: multi-step image MSE, static-hold drift, latent std.
    EvalModel(train::EvalArgs),
    /// Optimise an open-loop pressure plan for target observations (optionally run it on the twin).
    Plan(plan::PlanArgs),
    /// Fine-tune a trained model's dynamics to hold rest and return to it after any slider
    /// excursion (the ten-minute probe of eval-model before and after).
    Stabilize(stabilize::StabilizeArgs),
    /// Make a target set the paper's way (model states under a pressure schedule, or recorded frames).
    Design(design::DesignArgs),
    /// The paper's evaluation: open-loop control on a rig, the ablation, the stress tests, a report.
    Evaluate(evaluate::EvaluateArgs),
    /// Identify the rig's pressure controller (dead time, lag, rate limits, saturation) from a
    /// recording, or from an excitation plan run on the twin or a bridge.
    IdentifyActuator(identify::IdentifyArgs),
    /// How fast the robot of a recording moves against each model: the speed each plans with
    /// (`scr evaluate control --model-speeds`, `scr plan --model-speeds`).
    FitSpeed(fit_speed::FitSpeedArgs),
    /// Closed-loop control of one model on a target set, on a running bridge or the twin:
    /// re-plans from the camera while each plan runs; scores and figures per trajectory.
    Track(track::TrackArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let level = match cli.verbose {
        0 => "info",
        1 => "debug",
        _ => "trace",
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level)),
        )
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
    let result = match cli.command {
        Command::Record(args) => record::run(args),
        Command::ImportTorch(args) => models::import(args),
        Command::Conformance(args) => models::conformance(args),
        Command::Plan(args) => plan::run(args),
        Command::InitModel(args) => models::init(args),
        Command::Train(args) => train::train(args),
        Command::EvalModel(args) => train::eval_model(args),
        Command::Design(args) => design::run(args),
        Command::Stabilize(args) => stabilize::run(args),
        Command::Evaluate(args) => evaluate::run(args),
        Command::IdentifyActuator(args) => identify::run(args),
        Command::FitSpeed(args) => fit_speed::run(args),
        Command::Track(args) => track::run(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
