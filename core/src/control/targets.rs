//! Latent targets from observations, saved live-simulator states and drawn images. Each model
//! encodes targets with its own encoder.

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use super::ControlError;
use super::problem::LatentTarget;
use crate::model::{LatentModel, params::tensor};

/// A live-simulator state as saved by the browser app (the authors' "save state").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SavedState {
    /// Format version (1).
    pub version: u32,
    /// Model that produced it.
    pub model: String,
    /// Channels, height, width of the images.
    pub shape: [usize; 3],
    /// Decoded observation, `[0, 1]`, C-order.
    pub image: Vec<f32>,
    /// `decode(z - dt z_dot)`.
    pub prev: Vec<f32>,
    /// `decode(step(z, z_dot, u))`.
    pub next: Vec<f32>,
    /// The model's latent state.
    pub z: Vec<f32>,
    /// The model's latent velocity.
    pub z_dot: Vec<f32>,
    /// Applied pressures, bar.
    pub pressures: Vec<f32>,
}

fn check_image(model: &LatentModel, img: &[f32], what: &str) -> Result<(), ControlError> {
    let c = model.config();
    let n = c.channels * c.resolution * c.resolution;
    if img.len() != n {
        return Err(ControlError::Invalid {
            field: what.into(),
            why: format!(
                "{} values, the model expects {}x{}x{} = {n}",
                img.len(),
                c.channels,
                c.resolution,
                c.resolution
            ),
        });
    }
    if let Some(v) = img.iter().find(|v| !v.is_finite()) {
        return Err(ControlError::Invalid {
            field: what.into(),
            why: format!("non-finite pixel {v}"),
        });
    }
    Ok(())
}

/// A target from an observation `image` (`[0, 1]`, C-order); with the neighbouring frames the
/// velocity is the encoder JVP along `(next - prev) / (2 dt)`, else zero.
pub fn target_from_observation(
    model: &LatentModel,
    image: &[f32],
    neighbours: Option<(&[f32], &[f32])>,
    device: &Device,
) -> Result<LatentTarget, ControlError> {
    check_image(model, image, "target image")?;
    let c = model.config();
    let shape = [1, c.channels, c.resolution, c.resolution];
    let x = tensor(image.to_vec(), shape, device);
    let (z, z_dot) = match neighbours {
        Some((prev, next)) => {
            check_image(model, prev, "previous frame")?;
            check_image(model, next, "next frame")?;
            let scale = 1.0 / (2.0 * c.dt as f32);
            let v: Vec<f32> = next.iter().zip(prev).map(|(n, p)| (n - p) * scale).collect();
            let (mu, mu_dot) = model.encode_with_velocity(x, tensor(v, shape, device))?;
            (mu, mu_dot)
        }
        None => {
            let (mu, _) = model.encode(x)?;
            let zeros = mu.zeros_like();
            (mu, zeros)
        }
    };
    let to_vec = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap_or_default();
    Ok(LatentTarget {
        z: to_vec(z),
        z_dot: to_vec(z_dot),
    })
}

/// A target from a saved live-simulator state: this model encodes the saved decoded image,
/// with the velocity from its previous and next decoded frames.
pub fn target_from_saved_state(
    model: &LatentModel,
    state: &SavedState,
    device: &Device,
) -> Result<LatentTarget, ControlError> {
    target_from_observation(model, &state.image, Some((&state.prev, &state.next)), device)
}

/// A target from a drawn image (static: zero velocity). An empty drawing is an error.
pub fn target_from_drawing(model: &LatentModel, image: &[f32], device: &Device) -> Result<LatentTarget, ControlError> {
    check_image(model, image, "drawing")?;
    let (lo, hi) = image
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
    if hi - lo < 1e-3 {
        return Err(ControlError::Invalid {
            field: "drawing".into(),
            why: "the drawing is empty (a uniform image)".into(),
        });
    }
    target_from_observation(model, image, None, device)
}
