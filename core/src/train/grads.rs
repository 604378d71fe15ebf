//! Moving gradients between gradient sets: the lanes' gradients meet the model graph's, and
//! the model's gradients are split into the optimiser groups (each with its own learning
//! rate).

use burn::module::ParamId;
use burn::optim::GradientsParams;

/// Moves the gradient of parameter `id` (rank `rank`) from `from` to `to`, scaled by
/// `scale`, and adds it to what `to` already holds for `id` (the optimiser groups start
/// empty; the lanes' gradients meet the model graph's).
pub(super) fn move_grad(from: &mut GradientsParams, to: &mut GradientsParams, id: ParamId, rank: usize, scale: f64) {
    fn mv<const D: usize>(from: &mut GradientsParams, to: &mut GradientsParams, id: ParamId, scale: f64) {
        if let Some(g) = from.remove::<D>(id) {
            let g = if scale == 1.0 { g } else { g.mul_scalar(scale) };
            let sum = match to.remove::<D>(id) {
                Some(held) => held + g,
                None => g,
            };
            to.register(id, sum);
        }
    }
    match rank {
        1 => mv::<1>(from, to, id, scale),
        2 => mv::<2>(from, to, id, scale),
        3 => mv::<3>(from, to, id, scale),
        _ => mv::<4>(from, to, id, scale),
    }
}
