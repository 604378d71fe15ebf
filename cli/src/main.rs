//! `scr`: record datasets on the physics twin, train, import, check conformance, design
//! target sets, plan, run the paper's evaluation, and track target sets in closed loop.

use clap::Parser;
use scr_cli::cli::{Cli, Command};
use scr_cli::{design, evaluate, fit_speed, identify, models, plan, record, score, stabilize, track, train};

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
        Command::Score(args) => score::run(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
