//! The live simulator's engine: every loaded model steps its latent state under the slider
//! pressures at 50 Hz and decodes its image; plain Rust on `scr-core`, so it is tested
//! natively and runs unchanged in the page.

use std::collections::VecDeque;

use burn::prelude::*;
use scr_core::control::REST_PRESSURE;
use scr_core::control::targets::SavedState;
use scr_core::model::LatentModel;
use scr_core::model::abcd::attention_centres;
use scr_core::model::params::tensor;

/// How many past latent states the live plot shows (5 s at 50 Hz).
pub const LATENT_HISTORY: usize = 250;

/// What is drawn over a VON's image: the oscillators' positions (attention centres of mass)
/// and the input forces acting on them, both as `(y, x)` in the decoder's `[-1, 1]` frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Overlay {
    /// Attention centre of mass per oscillator.
    pub centres: Vec<(f32, f32)>,
    /// Input force per oscillator in image directions, scaled so the largest is 1.
    pub forces: Vec<(f32, f32)>,
}

/// `[-1, 1]` decoder coordinate to a canvas coordinate on `side` pixels drawn at `scale`.
pub fn to_canvas(v: f32, side: usize, scale: f64) -> f64 {
    ((v as f64 + 1.0) / 2.0 * (side as f64 - 1.0) + 0.5) * scale
}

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
    /// The last [`LATENT_HISTORY`] latent states, oldest first.
    pub trail: VecDeque<Vec<f32>>,
    /// The ABCD's attention maps of the current image (same decode pass).
    maps: Option<Tensor<4>>,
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
        if cfg.actuation_dim != 4 {
            return Err(format!(
                "{name}: the model takes {} pressures, the robot has 4 chambers",
                cfg.actuation_dim
            ));
        }
        if rest_image.len() != cfg.channels * side * side {
            return Err(format!(
                "{name}: the model expects {}x{side}x{side} images",
                cfg.channels
            ));
        }
        let x = tensor(rest_image.to_vec(), [1, cfg.channels, side, side], &device);
        let (z, _) = model.encode(x).map_err(|e| format!("{name}: {e}"))?;
        let z_dot = z.zeros_like();
        let (image, maps) = model.decode_with_attention(z.clone());
        let image = to_vec(image);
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
            history: vec![vec![REST_PRESSURE; cfg.actuation_dim]; delays],
            trail: VecDeque::new(),
            maps,
        })
    }

    fn redecode(&mut self) {
        let (image, maps) = self.model.decode_with_attention(self.z.clone());
        self.image = to_vec(image);
        self.maps = maps;
    }

    /// Back to rest.
    pub fn reset(&mut self) {
        self.z = self.rest.0.clone();
        self.z_dot = self.rest.1.clone();
        self.latent = to_vec(self.z.clone());
        self.redecode();
        self.trail.clear();
    }

    /// Restores a saved latent state (`z`, `z_dot`) and decodes it.
    pub fn set_state(&mut self, z: &[f32], z_dot: &[f32]) -> Result<(), String> {
        let l = self.model.config().latent_dim;
        if z.len() != l || z_dot.len() != l {
            return Err(format!(
                "{}: the state has {} latents, the model {l}",
                self.name,
                z.len()
            ));
        }
        let device = Device::flex();
        self.z = tensor(z.to_vec(), [1, l], &device);
        self.z_dot = tensor(z_dot.to_vec(), [1, l], &device);
        self.latent = z.to_vec();
        self.redecode();
        self.trail.clear();
        Ok(())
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
            if self.trail.len() == LATENT_HISTORY {
                self.trail.pop_front();
            }
            self.trail.push_back(to_vec(self.z.clone()));
        }
        self.latent = to_vec(self.z.clone());
        self.redecode();
        Ok(())
    }

    /// The overlay of an ABCD model with 2-D oscillator nodes under `pressures` (bar); None
    /// for other models.
    pub fn overlay(&self) -> Option<Overlay> {
        let abcd = self.model.abcd.as_ref()?;
        let centres = attention_centres(self.maps.clone()?);
        let [_, n, _] = centres.dims();
        let c = to_vec(centres);
        let centres: Vec<(f32, f32)> = c.chunks(2).map(|p| (p[0], p[1])).collect();
        let mut forces = Vec::new();
        if let Some(osc) = self.model.dynamics.oscillator() {
            let l = self.model.config().latent_dim;
            if l == 2 * n {
                let u: Vec<f32> = self.history.iter().flatten().copied().collect();
                let w = u.len();
                let f = osc.input_map.forward(tensor(u, [1, w], &Device::flex()));
                let img = to_vec(abcd.node_positions(f.reshape([1, n, 2]), false));
                let max = img.chunks(2).map(|p| p[0].hypot(p[1])).fold(1e-12f32, f32::max);
                forces = img.chunks(2).map(|p| (p[0] / max, p[1] / max)).collect();
            }
        }
        Some(Overlay { centres, forces })
    }

    /// The current state as the authors' "save state": the decoded image, the decoded frames
    /// one step before (`z - dt z_dot`) and after (one more step under the last pressures),
    /// the latent state and the pressures.
    pub fn save_state(&self) -> Result<SavedState, String> {
        let cfg = self.model.config();
        let device = Device::flex();
        let dt = cfg.dt as f32;
        let prev = to_vec(self.model.decode(self.z.clone() - self.z_dot.clone().mul_scalar(dt)));
        let u: Vec<f32> = self.history.iter().flatten().copied().collect();
        let n = u.len();
        let (zn, _) = self
            .model
            .step(self.z.clone(), self.z_dot.clone(), tensor(u, [1, n], &device))
            .map_err(|e| format!("{}: {e}", self.name))?;
        let next = to_vec(self.model.decode(zn));
        Ok(SavedState {
            version: 1,
            model: self.name.clone(),
            shape: [cfg.channels, cfg.resolution, cfg.resolution],
            image: self.image.iter().map(|v| v.clamp(0.0, 1.0)).collect(),
            prev: prev.iter().map(|v| v.clamp(0.0, 1.0)).collect(),
            next: next.iter().map(|v| v.clamp(0.0, 1.0)).collect(),
            z: self.latent.clone(),
            z_dot: to_vec(self.z_dot.clone()),
            pressures: self.history.last().cloned().unwrap_or_default(),
        })
    }
}

/// Grayscale `[0, 1]` pixels as RGBA bytes; with an `envelope` (uint8 per pixel, the range of
/// motion seen in training) pixels the robot reached in the data are tinted blue.
pub fn gray_rgba(image: &[f32], envelope: Option<&[u8]>) -> Vec<u8> {
    let mut out = Vec::with_capacity(image.len() * 4);
    for (i, v) in image.iter().enumerate() {
        let g = (v.clamp(0.0, 1.0) * 255.0).round() as u8;
        match envelope.and_then(|e| e.get(i)) {
            Some(&e) if e > 80 => {
                out.extend_from_slice(&[g / 2, g / 2 + 30, (g / 2).saturating_add(110), 255])
            }
            _ => out.extend_from_slice(&[g, g, g, 255]),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canvas_mapping_and_envelope_tint() {
        // Pixel centres: -1 is the centre of pixel 0, +1 of pixel 31.
        assert_eq!(to_canvas(-1.0, 32, 6.0), 3.0);
        assert_eq!(to_canvas(1.0, 32, 6.0), 31.5 * 6.0);
        let px = gray_rgba(&[0.0, 1.0], Some(&[255, 0]));
        assert_eq!(&px[4..], &[255, 255, 255, 255], "outside the envelope: gray");
        assert_eq!(&px[..4], &[0, 30, 110, 255], "inside: tinted");
    }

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
            assert_eq!(gray_rgba(&live.image, None).len(), 32 * 32 * 4);
            assert_eq!(live.trail.len(), 25);
            // The saved state's neighbours are decodes one step before and after.
            let s = live.save_state().unwrap();
            assert_eq!(s.pressures, vec![0.0, 0.8, 0.0, 0.8]);
            assert_eq!(s.image.len(), 1024);
            assert_eq!(s.z, live.latent);
            assert_ne!(s.prev, s.next);
            let overlay = live.overlay();
            if preset == "von" {
                let o = overlay.expect("the VON has an overlay");
                assert_eq!(o.centres.len(), 5, "one centre per oscillator");
                assert_eq!(o.forces.len(), 5);
                assert!(o.centres.iter().all(|(y, x)| y.abs() <= 1.0 && x.abs() <= 1.0));
                let longest = o.forces.iter().map(|f| f.0.hypot(f.1)).fold(0.0, f32::max);
                assert!((longest - 1.0).abs() < 1e-5);
            } else {
                assert!(overlay.is_none());
            }
            let (z, zd) = (s.z.clone(), s.z_dot.clone());
            live.reset();
            assert!(live.trail.is_empty());
            live.set_state(&z, &zd).unwrap();
            assert_eq!(live.latent, z);
            let clamped: Vec<f32> = live.image.iter().map(|v| v.clamp(0.0, 1.0)).collect();
            assert_eq!(clamped, s.image, "the saved image is the decode of the restored state");
            assert!(live.set_state(&z[..3], &zd).unwrap_err().contains("3 latents"));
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
