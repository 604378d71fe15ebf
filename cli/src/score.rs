//! `scr score RECORDING.npz`: the score of a recorded run from the file alone. A bridge
//! recording of a run the page planned carries what it is scored against (the plan, its model
//! and file digest, the target images and the scored steps, the rule:
//! `scr_core::data::scoring`), so this prints the page's number again, and a notebook can
//! recompute it from the same arrays.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use scr_core::data::{FrameData, Recording};

use crate::fsio;

/// Arguments of `scr score`.
#[derive(Args, Debug)]
#[command(after_help = "Example:\n  scr score recordings/1798100000-0-von-1798100000.npz")]
pub struct ScoreArgs {
    /// The recording: a bridge's `.npz` of a run planned in the page.
    pub recording: PathBuf,
}

/// What `scr score` found.
#[derive(Debug, PartialEq)]
pub struct Score {
    /// Image MSE to the targets over the scored frames the camera gave.
    pub mse: Option<f64>,
    /// What holding the rest image would score there.
    pub rest: Option<f64>,
    /// Scored frames the recording has.
    pub scored: usize,
    /// Scored frames the plan names.
    pub pairs: usize,
}

/// Scores a recording by the scoring it carries.
pub fn score(rec: &Recording, name: &str) -> anyhow::Result<Score> {
    let Some(sc) = &rec.scoring else {
        anyhow::bail!(
            "{name} carries no scoring: it is not a run the page planned (a run of `scr record` or \
             `scr evaluate`, of a bridge before recordings carried it, or one recovered after a crash)"
        );
    };
    let FrameData::U8(px) = &rec.frames.data else {
        anyhow::bail!("{name} has float frames; a run's camera frames are uint8");
    };
    let l = rec.frames.frame_len();
    let frame = |j: usize| {
        let ok = rec.frame_ok.as_ref().is_none_or(|o| o.get(j) == Some(&1));
        (ok && j < rec.len()).then(|| &px[j * l..(j + 1) * l])
    };
    let scored = sc.scoring.pairs.iter().filter(|(j, _)| frame(*j).is_some()).count();
    Ok(Score {
        mse: sc.scoring.score(frame),
        rest: sc.scoring.rest_score(frame),
        scored,
        pairs: sc.scoring.pairs.len(),
    })
}

/// `scr score`.
pub fn run(args: ScoreArgs) -> anyhow::Result<()> {
    let name = args.recording.display().to_string();
    let rec =
        Recording::from_npz(&fsio::read(&args.recording)?).with_context(|| format!("{name} is not a recording"))?;
    let s = score(&rec, &name)?;
    let Some(sc) = &rec.scoring else {
        unreachable!("score() refused it")
    };
    let info = &sc.scoring;
    match (s.mse, s.rest) {
        (Some(m), Some(r)) => println!(
            "image MSE to the targets {m:.3e} (holding rest would score {r:.3e}) over {} of {} scored frames",
            s.scored, s.pairs
        ),
        _ => println!("no scored frame was recorded (0 of {} scored frames)", s.pairs),
    }
    println!(
        "plan {} ({} steps) of model {} ({}), {} targets, rule {}",
        sc.plan_id,
        sc.planned.len() / rec.actuation_dim.max(1),
        info.model,
        info.model_digest,
        info.targets.len(),
        info.rule
    );
    Ok(())
}
