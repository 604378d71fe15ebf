//! `scr evaluate stress`: the three simulation stress tests of Fig. 6 for every model.
//!
//! * `hold`: the (up to) 50 static states of the step recording, each held at its pressure for
//!   500 steps; image MSE to the initial observation over time;
//! * `ramp`: a 2 s cosine ramp from rest to the pressures of the extrapolated setpoint set's
//!   targets, then held to 10 s; MSE to the designed target and, beyond the paper, to the twin's
//!   own frames under the same pressures;
//! * `release`: cosine excitation inside the training range for 4 s, then rest to 10 s; MSE to
//!   the rest observation (and to the twin's frames).

use anyhow::{Context, bail};
use rand::Rng;
use scr_core::control::DT;
use scr_core::data::Recording;
use scr_core::evaluation::schedule::{self, Schedule};
use scr_core::evaluation::stress::rollout_mse;
use scr_core::model::LatentModel;
use scr_core::twin::{Twin, TwinConfig};
use serde::{Deserialize, Serialize};

use super::cells::{Cells, Outcome};
use super::{Common, load_models, load_sets, out_dir, progress};

/// The three tests, in the paper's order.
pub const TESTS: [&str; 3] = ["hold", "ramp", "release"];

/// One model on one stress test.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StressCell {
    /// Model name.
    pub model: String,
    /// `hold`, `ramp` or `release`.
    pub test: String,
    /// What each MSE series compares against.
    pub references: Vec<String>,
    /// Steps of the samples.
    pub steps: Vec<usize>,
    /// Per reference, the batch-mean MSE at each sample.
    pub mse: Vec<Vec<f64>>,
    /// Items in the batch.
    pub items: usize,
    /// The first item's decoded prediction at the end, `[0, 1]`.
    pub final_image: Vec<f32>,
    /// What it should look like at the end (the first reference of the first item).
    pub expected_image: Vec<f32>,
    /// Whether the rollout turned non-finite.
    pub diverged: bool,
}

/// A test's inputs: start images, pressure sequences, reference frames per kind and item.
struct Inputs {
    references: Vec<String>,
    starts: Vec<Vec<f32>>,
    pressures: Vec<Vec<Vec<f32>>>,
    /// `frames[kind][item]`: one image (constant reference) or one per step (index step - 1).
    frames: Vec<Vec<Vec<Vec<f32>>>>,
}

/// The twin's frames under `pressures` from rest, `[0, 1]`, one per step.
fn twin_frames(pressures: &[Vec<f32>], config: &TwinConfig, seed: u64) -> anyhow::Result<Vec<Vec<f32>>> {
    let mut twin = Twin::new(config.clone(), seed)?;
    pressures
        .iter()
        .map(|p| {
            twin.command(std::array::from_fn(|c| p.get(c).copied().unwrap_or(0.0) as f64))?;
            twin.advance();
            Ok(twin.observe().image.iter().map(|&v| v as f32 / 255.0).collect())
        })
        .collect()
}

fn inputs(test: &str, common: &Common, static_set: &Recording, rest: &[f32]) -> anyhow::Result<Inputs> {
    let steps = if common.quick { 100 } else { 500 };
    let items = if common.quick { 2 } else { 50 };
    match test {
        "hold" => {
            let n = static_set.len().min(items);
            let m = static_set.actuation_dim;
            let starts: Vec<Vec<f32>> = (0..n).map(|i| static_set.frames.frame_f32(i)).collect();
            let pressures = (0..n)
                .map(|i| {
                    vec![
                        static_set.pressure[i * m..(i + 1) * m]
                            .iter()
                            .map(|&p| p as f32)
                            .collect();
                        steps
                    ]
                })
                .collect();
            Ok(Inputs {
                references: vec!["initial observation".into()],
                frames: vec![starts.iter().map(|s| vec![s.clone()]).collect()],
                starts,
                pressures,
            })
        }
        "ramp" => {
            let sets = load_sets(&common.targets)?;
            let set = sets
                .iter()
                .find(|s| s.library.trajectories.iter().any(|t| t.design.preset == "setpoint_extrapolated"))
                .context("the ramp test takes its pressures and targets from a setpoint_extrapolated target set; none among --targets")?;
            let mut targets: Vec<(Vec<f32>, Vec<f64>)> = set
                .library
                .entries
                .iter()
                .filter_map(|e| Some((e.image().to_vec(), e.pressures()?.iter().map(|&p| p as f64).collect())))
                .collect();
            targets.truncate(if common.quick { 2 } else { targets.len() });
            let mut pressures = Vec::new();
            let mut twin = Vec::new();
            for (_, p) in &targets {
                let seq = schedule::cosine_ramp(p, 2.0).sample(steps);
                twin.push(twin_frames(&seq, &common.twin()?, common.seed)?);
                pressures.push(seq);
            }
            Ok(Inputs {
                references: vec!["designed target".into(), "twin under the same pressures".into()],
                starts: vec![rest.to_vec(); targets.len()],
                frames: vec![targets.iter().map(|t| vec![t.0.clone()]).collect(), twin],
                pressures,
            })
        }
        "release" => {
            let mut rng = schedule::rng(common.seed + 7);
            let n = if common.quick { 2 } else { 5 };
            let mut pressures = Vec::new();
            let mut twin = Vec::new();
            for _ in 0..n {
                let amp: Vec<f64> = (0..4)
                    .map(|_| {
                        if rng.random_bool(0.5) {
                            rng.random_range(0.3..0.8)
                        } else {
                            0.0
                        }
                    })
                    .collect();
                let freq = rng.random_range(0.5..2.0);
                let seq = Schedule::sample(
                    &schedule::cosine_excitation(&amp, freq, 4.0_f64.min(steps as f64 * DT / 2.0), true),
                    steps,
                );
                twin.push(twin_frames(&seq, &common.twin()?, common.seed)?);
                pressures.push(seq);
            }
            Ok(Inputs {
                references: vec!["rest observation".into(), "twin under the same pressures".into()],
                starts: vec![rest.to_vec(); n],
                frames: vec![vec![vec![rest.to_vec()]; n], twin],
                pressures,
            })
        }
        other => bail!("unknown stress test `{other}` (tests: {})", TESTS.join(", ")),
    }
}

fn cell(model: &LatentModel, name: &str, test: &str, inp: &Inputs) -> anyhow::Result<StressCell> {
    let stride = 5;
    let curve = rollout_mse(
        model,
        &inp.starts,
        &inp.pressures,
        stride,
        inp.references.len(),
        |kind, item, step| {
            let f = inp.frames.get(kind)?.get(item)?;
            if f.len() == 1 { f.first() } else { f.get(step - 1) }.map(Vec::as_slice)
        },
    )?;
    let expected = inp.frames[0][0].last().cloned().unwrap_or_default();
    Ok(StressCell {
        model: name.to_owned(),
        test: test.to_owned(),
        references: inp.references.clone(),
        steps: curve.steps,
        mse: curve.mse,
        items: inp.starts.len(),
        final_image: curve.final_images.first().cloned().unwrap_or_default(),
        expected_image: expected,
        diverged: curve.diverged,
    })
}

/// `scr evaluate stress`.
pub fn run(common: &Common) -> anyhow::Result<()> {
    out_dir(&common.out)?;
    let models = load_models(&common.models)?;
    let (_, static_set) = common.step_recording()?;
    let rest = common.rest_image()?;
    let cells = Cells::new(&common.out, "stress")?;
    for m in &models {
        let suffix = format!("__{}", super::cells::key_part(&m.name));
        let n = cells.refresh(&m.name, &m.digest, |k| k.ends_with(&suffix))?;
        if n > 0 {
            println!(
                "{}: the model file changed, its {n} cached stress cells are evaluated again",
                m.name
            );
        }
    }
    let bar = progress(models.len() * TESTS.len(), "stress tests");
    for test in TESTS {
        let inp = inputs(test, common, &static_set, &rest);
        for m in &models {
            bar.inc(1);
            let key = format!("{test}__{}", m.name);
            if cells.done::<StressCell>(&key).is_some() {
                continue;
            }
            let result = match (&m.model, &inp) {
                (Err(e), _) => Err(anyhow::anyhow!("the model does not load: {e}")),
                (_, Err(e)) => Err(anyhow::anyhow!("{e:#}")),
                (Ok(model), Ok(inp)) => cell(model, &m.name, test, inp),
            };
            let outcome = match result {
                Ok(c) => Outcome {
                    value: Some(c),
                    failed: None,
                },
                Err(e) => {
                    bar.println(format!("{key}: failed: {e:#}"));
                    Outcome {
                        value: None,
                        failed: Some(format!("{e:#}")),
                    }
                }
            };
            cells.put(&key, &outcome)?;
        }
    }
    bar.finish_and_clear();
    Ok(())
}
