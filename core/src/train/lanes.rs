//! A training step's loss on several autodiff graphs at once, one per core.
//!
//! Why: burn runs a backward pass on one thread and its CPU backend's element-wise kernels are
//! single-threaded, so a step on one graph left one of two cores idle (only the
//! matrix products used both). Most of a step is decoding, for the static reconstruction, the
//! multi-step rollout and the attention terms, and each of those [`Part`]s depends on the
//! encoder only through a few latent tensors. So the step becomes:
//!
//! 1. the [`Front`] on the model's own graph: encoder (with its tangent), KL, rollout of the
//!    dynamics (a few ms);
//! 2. the parts shared out over lanes. A lane copies the model onto fresh leaves (same values,
//!    same parameter ids, a graph of its own), takes its parts' inputs as leaves too, and runs
//!    forward and backward. It hands back its values, the gradients of its parameters (keyed
//!    by id) and the gradient `g` of the total with respect to each input;
//! 3. the front's backward through `total + sum <input, g>`: the surrogate's gradient with
//!    respect to each input is `g`, so the encoder and the dynamics get exactly the gradient
//!    the single graph gives them; then every lane's parameter gradients are added.
//!
//! The values are the single graph's (the same kernels on the same inputs, summed in the same
//! order); the gradients agree to float rounding. A test checks both against [`losses`].
//!
//! [`losses`]: super::loss::losses

use burn::module::{ModuleMapper, Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;

use super::config::LossWeights;
use super::data::Batch;
use super::grads::move_grad;
use super::loss::{Front, LossTensors, Noise, Part, Term};
use crate::model::LatentModel;

/// Gives every parameter a fresh leaf with the same value and id, so that a copy of a module
/// builds a graph of its own and its gradients are keyed by the original ids.
struct FreshLeaves;

impl ModuleMapper for FreshLeaves {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, value, _) = param.consume();
        Param::initialized(id, value.detach().require_grad())
    }
}

/// The losses of one step computed on `lanes` graphs, and the gradients of their total.
pub(crate) struct LaneLosses {
    /// Every term, with the values of [`super::loss::losses`].
    pub tensors: LossTensors,
    /// Gradients of the total for every parameter, keyed by the model's parameter ids.
    pub grads: GradientsParams,
}

/// What a lane hands back.
struct LaneDone {
    /// Per part (in the lane's order): its values, without autodiff.
    values: Vec<Vec<(Term, Tensor<1>)>>,
    /// Per part: `d total / d input` for each of its inputs, without autodiff.
    input_grads: Vec<Vec<Tensor<2>>>,
    /// `d total / d parameter` for the parameters this lane used.
    grads: GradientsParams,
}

/// Evaluates the loss on `lanes` graphs (the front plus one per lane) and back-propagates it.
/// `ids` lists every parameter of `model` with its rank (for adding the lanes' gradients).
#[allow(clippy::too_many_arguments)]
pub(crate) fn losses_in_lanes(
    model: &LatentModel,
    ids: &[(ParamId, usize)],
    batch: &Batch,
    rest: Option<&Batch>,
    horizon: usize,
    w: &LossWeights,
    noise: Noise,
    lanes: usize,
) -> LaneLosses {
    let front = Front::new(model, batch, horizon, noise);
    let plan = share_out(&front.parts, rest, lanes.max(1));
    let steps = front.steps;
    let work: Vec<Vec<usize>> = plan.iter().filter(|l| !l.is_empty()).cloned().collect();
    let done = run_lanes(&work, |parts: &[usize]| {
        run_lane(model, parts.iter().map(|&i| &front.parts[i]), batch, rest, w, steps)
    });
    // Values back in part order; the surrogate and the lanes' gradients.
    let mut values: Vec<Vec<(Term, Tensor<1>)>> = (0..front.parts.len()).map(|_| Vec::new()).collect();
    let mut surrogate: Option<Tensor<1>> = None;
    let mut lane_grads = Vec::with_capacity(done.len());
    for (parts, lane) in work.iter().zip(done) {
        for ((&i, v), g) in parts.iter().zip(lane.values).zip(lane.input_grads) {
            values[i] = v;
            for (input, g) in front.parts[i].inputs().into_iter().zip(g) {
                let s = (input.clone() * g).sum();
                surrogate = Some(match surrogate {
                    Some(acc) => acc + s,
                    None => s,
                });
            }
        }
        lane_grads.push(lane.grads);
    }
    let tensors = front.assemble(values, w);
    let backward = match surrogate {
        Some(s) => tensors.total.clone() + s,
        None => tensors.total.clone(),
    };
    let mut grads = GradientsParams::from_grads(backward.backward(), model);
    for mut lane in lane_grads {
        for &(id, rank) in ids {
            move_grad(&mut lane, &mut grads, id, rank, 1.0);
        }
    }
    LaneLosses { tensors, grads }
}

/// One lane: its parts on a fresh copy of the model, forward and backward.
fn run_lane<'a>(
    model: &LatentModel,
    parts: impl Iterator<Item = &'a Part>,
    batch: &Batch,
    rest: Option<&Batch>,
    w: &LossWeights,
    steps: usize,
) -> LaneDone {
    let copy = model.clone().map(&mut FreshLeaves);
    let parts: Vec<Part> = parts.map(Part::detached).collect();
    let values: Vec<Vec<(Term, Tensor<1>)>> = parts.iter().map(|p| p.evaluate(&copy, batch, rest, w)).collect();
    let total = values
        .iter()
        .flatten()
        .map(|(term, v)| v.clone().mul_scalar(term.weight(w, steps)))
        .reduce(|a, b| a + b);
    // No terms (every weight of these parts is zero): nothing flows back.
    let mut grads = total.map(|t| t.backward());
    let input_grads = parts
        .iter()
        .map(|p| {
            p.inputs()
                .into_iter()
                .map(|t| {
                    grads
                        .as_mut()
                        .and_then(|g| t.grad_remove(g))
                        .unwrap_or_else(|| t.zeros_like().inner())
                })
                .collect()
        })
        .collect();
    let values = values
        .into_iter()
        .map(|v| v.into_iter().map(|(t, x)| (t, x.inner())).collect())
        .collect();
    let grads = match grads {
        Some(g) => GradientsParams::from_grads(g, &copy),
        None => GradientsParams::new(),
    };
    LaneDone {
        values,
        input_grads,
        grads,
    }
}

/// Shares the parts out over `lanes` so that the lanes' estimated costs are close: the
/// largest part first, each to the least loaded lane (deterministic: ties go to the lower
/// lane, so a step's rounding does not depend on timing).
fn share_out(parts: &[Part], rest: Option<&Batch>, lanes: usize) -> Vec<Vec<usize>> {
    let mut order: Vec<usize> = (0..parts.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(parts[i].cost(rest)));
    let mut load = vec![0usize; lanes];
    let mut out = vec![Vec::new(); lanes];
    for i in order {
        let lane = (0..lanes).min_by_key(|&l| (load[l], l)).unwrap_or(0);
        load[lane] += parts[i].cost(rest);
        out[lane].push(i);
    }
    for lane in &mut out {
        lane.sort_unstable();
    }
    out
}

/// Runs `f` on every lane at once. With the `parallel` feature the lanes are tasks in burn's
/// rayon pool (the matrix products inside them steal from the same pool, so no extra threads
/// compete for the cores); without it, scoped threads; on the browser build (no threads) one
/// after another: same results, no overlap.
fn run_lanes<F>(work: &[Vec<usize>], f: F) -> Vec<LaneDone>
where
    F: Fn(&[usize]) -> LaneDone + Sync,
{
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        work.par_iter().map(|w| f(w)).collect()
    }
    #[cfg(all(not(feature = "parallel"), not(target_family = "wasm")))]
    {
        std::thread::scope(|s| {
            let handles: Vec<_> = work.iter().map(|w| s.spawn(|| f(w))).collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
                .collect()
        })
    }
    #[cfg(all(not(feature = "parallel"), target_family = "wasm"))]
    {
        work.iter().map(|w| f(w)).collect()
    }
}

#[cfg(test)]
mod tests {
    use burn::module::{Module, ModuleVisitor};

    use super::*;
    use crate::train::loss::losses;
    use crate::train::{Dataset, TrainConfig, Trainer};
    use crate::twin::TwinConfig;
    use crate::twin::recorder::{RecordSpec, RecordingKind, record};

    /// Every parameter's gradient as numbers, in visiting order (None: no gradient).
    struct Collect<'a> {
        grads: &'a GradientsParams,
        out: Vec<Option<Vec<f32>>>,
    }

    impl ModuleVisitor for Collect<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let g = self.grads.get::<D>(param.id);
            self.out
                .push(g.map(|g| g.into_data().try_to_vec::<f32>().expect("f32")));
        }
    }

    fn collect(grads: &GradientsParams, model: &LatentModel) -> Vec<Option<Vec<f32>>> {
        let mut c = Collect { grads, out: Vec::new() };
        model.visit(&mut c);
        c.out
    }

    /// The lanes must give what one graph gives: the same eight loss values, and for every
    /// parameter the same gradient up to rounding (a missing surrogate would leave the
    /// encoder and dynamics without the decoders' gradient; a lost lane gradient would leave
    /// the decoder short), for every kind of model and with Gumbel noise on.
    #[test]
    fn lanes_give_the_single_graphs_losses_and_gradients() {
        let spec = RecordSpec::minutes(RecordingKind::Smooth, 0.2, 4).expect("spec");
        let rec = record(&TwinConfig::default(), &spec, &mut |_, _| {}).expect("record");
        let ad = Device::flex().autodiff();
        for preset in ["von@tiny", "koopman@tiny", "mlp_abcd@tiny"] {
            let (cfg, model_cfg) = TrainConfig::preset(preset).expect("preset");
            let data = Dataset::new(&rec, &model_cfg, "twin").expect("data");
            let trainer = Trainer::new(cfg.clone(), model_cfg, &ad).expect("trainer");
            let model = trainer.model();
            let batch = data.batch(200, 32, 1, &ad);
            let rest = data.batch(0, 16, 1, &ad);
            for horizon in [1, 5] {
                let one = losses(
                    model,
                    &batch,
                    Some(&rest),
                    horizon,
                    &cfg.weights,
                    trainer.noise(3, 32, horizon, &ad),
                );
                let want_values = one.values();
                let want = collect(&GradientsParams::from_grads(one.total.backward(), model), model);
                for lanes in [1, 2, 3] {
                    let got = losses_in_lanes(
                        model,
                        trainer.all_ids(),
                        &batch,
                        Some(&rest),
                        horizon,
                        &cfg.weights,
                        trainer.noise(3, 32, horizon, &ad),
                        lanes,
                    );
                    let what = format!("{preset}, horizon {horizon}, {lanes} lanes");
                    let v = got.tensors.values();
                    for ((name, a), b) in super::super::LossValues::NAMES
                        .iter()
                        .zip(v.to_array())
                        .zip(want_values.to_array())
                    {
                        assert!(
                            (a - b).abs() <= 1e-6 * b.abs().max(1e-12),
                            "{what}: {name} {a:e} vs one graph's {b:e}"
                        );
                    }
                    let got = collect(&got.grads, model);
                    assert_eq!(got.len(), want.len());
                    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                        match (g, w) {
                            (Some(g), Some(w)) => {
                                let scale = w.iter().fold(0f32, |m, x| m.max(x.abs()));
                                let diff = g.iter().zip(w).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
                                assert!(
                                    diff <= 1e-5 * scale + 1e-10,
                                    "{what}: parameter {i}: gradient differs by {diff:e} (largest entry {scale:e})"
                                );
                            }
                            (None, None) => {}
                            _ => panic!("{what}: parameter {i}: gradient present in only one of the two"),
                        }
                    }
                }
            }
        }
    }
}
