//! The `scr` command line: its arguments, one subcommand per module of this crate. In the
//! library so that tests can parse every command the docs show.

use clap::{Parser, Subcommand};

use crate::{design, evaluate, fit_speed, identify, models, plan, record, score, stabilize, track, train};

/// Soft continuum robot: learned latent dynamics and open-loop control.
#[derive(Parser, Debug)]
#[command(name = "scr", version, about, propagate_version = true)]
pub struct Cli {
    /// Log more (-v: debug, -vv: trace). RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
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
    /// The score of a recorded run from the file alone (a bridge recording of a plan made in
    /// the page carries its targets, scored steps and rule): prints the page's number.
    Score(score::ScoreArgs),
}
