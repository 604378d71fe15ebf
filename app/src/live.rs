//! The live simulator's engine: every loaded model steps its latent state under the slider
//! pressures at 50 Hz and decodes its image; plain Rust on `scr-core`, so it is tested
//! natively and runs unchanged in the page.

use burn::prelude::*;
use scr_core::model::LatentModel;
use scr_core::model::params::tensor;

/// One model in the live view.
pub struct LiveModel {
    /// Name (file stem).
    pub name: String,
    /// The model.
    pub model: LatentModel,
    z: Tensor<2>,
    z_dot: Tensor<2>,
    rest: (Tensor<2>, Tensor<2>),
    /// Decoded image of the current state, `[0, 1]`, row-major.
    pub image: Vec<f32>,
    /// Current latent state `z` (for the plot).
    pub latent: Vec<f32>,
    /// Pressure history for delay-stacked inputs (oldest first).
    history: Vec<Vec<f32>>,
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap_or_default()
}

impl LiveModel {
    /// Starts at the encoded rest observation `rest_image` (`C * H * W` in `[0, 1]`) with
    /// zero latent velocity.
    pub fn new(name: &str, model: LatentModel, rest_image: &[f32]) -> Result<Self, String> {
        let device = Device::flex();
        let cfg = model.config().clone();
        let side = cfg.resolution;
        if rest_image.len() != cfg.channels * side * side {
            return Err(format!(
                "{name}: the model expects {}x{side}x{side} images",
                cfg.channels
            ));
        }
        let x = tensor(rest_image.to_vec(), [1, cfg.channels, side, side], &device);
        let (z, _) = model.encode(x).map_err(|e| format!("{name}: {e}"))?;
        let z_dot = z.zeros_like();
        let image = to_vec(model.decode(z.clone()));
        let latent = to_vec(z.clone());
        let delays = cfg.actuation_delays;
        Ok(Self {
            name: name.to_owned(),
            model,
            rest: (z.clone(), z_dot.clone()),
            z,
            z_dot,
            image,
            latent,
            history: vec![vec![0.001; cfg.actuation_dim]; delays],
        })
    }

    /// Back to rest.
    pub fn reset(&mut self) {
        self.z = self.rest.0.clone();
        self.z_dot = self.rest.1.clone();
        self.latent = to_vec(self.z.clone());
        self.image = to_vec(self.model.decode(self.z.clone()));
    }

    /// `steps` dynamics steps under `pressures` (bar), then one decode.
    pub fn advance(&mut self, pressures: &[f64], steps: usize) -> Result<(), String> {
        let cfg = self.model.config();
        let m = cfg.actuation_dim;
        if pressures.len() != m {
            return Err(format!(
                "{}: {} pressures for {m} inputs",
                self.name,
                pressures.len()
            ));
        }
        let device = Device::flex();
        for _ in 0..steps {
            self.history.remove(0);
            self.history
                .push(pressures.iter().map(|&p| p as f32).collect());
            let u: Vec<f32> = self.history.iter().flatten().copied().collect();
            let n = u.len();
            let (z, zd) = self
                .model
                .step(
                    self.z.clone(),
                    self.z_dot.clone(),
                    tensor(u, [1, n], &device),
                )
                .map_err(|e| format!("{}: {e}", self.name))?;
            self.z = z;
            self.z_dot = zd;
        }
        self.latent = to_vec(self.z.clone());
        self.image = to_vec(self.model.decode(self.z.clone()));
        Ok(())
    }

    /// The decoded image as RGBA bytes (grayscale), for a canvas.
    pub fn rgba(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.image.len() * 4);
        for v in &self.image {
            let g = (v.clamp(0.0, 1.0) * 255.0).round() as u8;
            out.extend_from_slice(&[g, g, g, 255]);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use scr_core::model::ModelConfig;
    use scr_core::twin::{Twin, TwinConfig};

    #[test]
    fn models_step_under_pressure_and_reset_to_rest() {
        let mut twin = Twin::new(TwinConfig::default(), 0).unwrap();
        let rest: Vec<f32> = twin
            .observe()
            .image
            .iter()
            .map(|&v| v as f32 / 255.0)
            .collect();
        for preset in ["koopman", "von"] {
            let model =
                LatentModel::new(ModelConfig::preset(preset).unwrap(), 1, &Device::flex()).unwrap();
            let mut live = LiveModel::new(preset, model, &rest).unwrap();
            let at_rest = live.latent.clone();
            live.advance(&[0.0, 0.8, 0.0, 0.8], 25).unwrap();
            assert_ne!(
                live.latent, at_rest,
                "{preset}: pressure moves the latent state"
            );
            assert_eq!(live.rgba().len(), 32 * 32 * 4);
            live.reset();
            assert_eq!(live.latent, at_rest);
            assert!(
                live.advance(&[0.1], 1)
                    .unwrap_err()
                    .contains("1 pressures for 4 inputs")
            );
        }
    }
}
