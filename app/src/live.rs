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

use crate::backend::{Backend, read, ready_now};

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
///
/// The model runs on one backend (the CPU, or a copy on WebGPU: [`LiveModel::move_to`]); each
/// frame is [`LiveModel::advance`] (the dynamics steps, no readback), then [`LiveModel::readout`]
/// (the decode and overlay, as tensors), [`Readout::read`] (asynchronous readback) and
/// [`LiveModel::apply`]; [`LiveModel::sync`] does the last three at once on the CPU.
pub struct LiveModel {
    /// Name (file stem).
    pub name: String,
    /// The model on the CPU backend (saved states are computed here, read synchronously).
    pub model: LatentModel,
    /// The backend the frame loop runs on.
    pub backend: Backend,
    runner: LatentModel,
    device: Device,
    z: Tensor<2>,
    z_dot: Tensor<2>,
    rest: (Vec<f32>, Vec<f32>),
    /// What the robot looks like at rest for this model (its own rest frame), `[0, 1]`: where
    /// it starts, and the rest observation of its plans.
    pub rest_image: Vec<f32>,
    /// Decoded image of the current state, `[0, 1]`, row-major.
    pub image: Vec<f32>,
    /// Current latent state `z` (for the plot).
    pub latent: Vec<f32>,
    /// Current latent velocity `z_dot`.
    pub latent_velocity: Vec<f32>,
    /// Pressure history for delay-stacked inputs (oldest first).
    history: Vec<Vec<f32>>,
    /// The last [`LATENT_HISTORY`] latent states, oldest first.
    pub trail: VecDeque<Vec<f32>>,
    /// Latent states stepped since the last readout, not yet read back.
    unread: Vec<Tensor<2>>,
    /// The overlay of the current image (ABCD models with 2-D nodes).
    overlay: Option<Overlay>,
    /// The worst [`Health`] since the last reset or restored state: a model that left its
    /// envelope stays flagged even when its state swings back in (a growing oscillation
    /// crosses the bound twice a period).
    alarm: Health,
    /// Steps taken since the last reset or restored state.
    steps: u64,
    /// Simulated time handed to the model and not yet stepped (less than one step), s.
    pending_s: f64,
}

/// How far from rest, in the model's latent standard deviations (`TrainedStats::latent_std`,
/// the spread of the static validation states), a latent state may be before the page says
/// the model has left its training envelope: the bound `scr eval-model`'s stability probe
/// reports against (a proxy: the model files carry no per-latent training range).
pub use scr_core::train::ENVELOPE_STDS;

/// Whether a live model's state is still one it was trained on.
#[derive(Clone, Debug, PartialEq)]
pub enum Health {
    /// Within [`ENVELOPE_STDS`] of rest.
    Ok,
    /// Farther from rest than [`ENVELOPE_STDS`]: its images are no longer to be trusted.
    Outside {
        /// The largest latent distance from rest, in latent standard deviations.
        stds: f64,
    },
    /// A latent is NaN or infinite: the model has diverged.
    NonFinite,
}

impl Health {
    /// What the page says, if anything.
    pub fn warning(&self) -> Option<String> {
        match self {
            Health::Ok => None,
            Health::Outside { stds } => Some(format!(
                "left its training envelope ({stds:.0} latent stds from rest): its image is not to be trusted; reset"
            )),
            Health::NonFinite => Some("diverged (a latent is not finite): reset".into()),
        }
    }
}

/// The tensors of one frame, taken from a [`LiveModel`] so they can be read back without
/// holding it (a WebGPU readback awaits).
pub struct Readout {
    image: Tensor<4>,
    z: Tensor<2>,
    z_dot: Tensor<2>,
    steps: Option<Tensor<2>>,
    centres: Option<Tensor<3>>,
    forces: Option<Tensor<3>>,
}

/// The values of a [`Readout`].
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    image: Vec<f32>,
    z: Vec<f32>,
    z_dot: Vec<f32>,
    steps: Vec<f32>,
    centres: Vec<f32>,
    forces: Vec<f32>,
    has_overlay: bool,
}

impl Readout {
    /// Reads everything back in one transfer (one buffer mapping on WebGPU, where each
    /// readback waits for the queue; ready at once on the CPU backend).
    pub async fn read(self) -> Result<Frame, String> {
        let has_overlay = self.centres.is_some();
        fn flat<const D: usize>(t: Tensor<D>) -> Tensor<1> {
            let n = t.shape().num_elements();
            t.reshape([n])
        }
        let optional = [self.steps.map(flat), self.centres.map(flat), self.forces.map(flat)];
        let mut parts = vec![flat(self.image), flat(self.z), flat(self.z_dot)];
        parts.extend(optional.iter().flatten().filter(|t| t.dims()[0] > 0).cloned());
        let mut sizes: Vec<usize> = parts[..3].iter().map(|t| t.dims()[0]).collect();
        sizes.extend(optional.iter().map(|t| t.as_ref().map_or(0, |t| t.dims()[0])));
        let all = read(Tensor::cat(parts, 0)).await?;
        if all.len() != sizes.iter().sum::<usize>() {
            return Err(format!(
                "read back {} values, expected {}",
                all.len(),
                sizes.iter().sum::<usize>()
            ));
        }
        let mut at = 0;
        let mut take = |n: usize| {
            let v = all[at..at + n].to_vec();
            at += n;
            v
        };
        Ok(Frame {
            image: take(sizes[0]),
            z: take(sizes[1]),
            z_dot: take(sizes[2]),
            steps: take(sizes[3]),
            centres: take(sizes[4]),
            forces: take(sizes[5]),
            has_overlay,
        })
    }
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    ready_now(read(t)).and_then(Result::ok).unwrap_or_default()
}

impl LiveModel {
    /// Starts at the encoded rest observation `rest_image` (`C * H * W` in `[0, 1]`) with
    /// zero latent velocity, on the CPU backend (`model` must be on the CPU).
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
        let latent = to_vec(z.clone());
        let delays = cfg.actuation_delays;
        let mut live = Self {
            name: name.to_owned(),
            runner: model.clone(),
            model,
            backend: Backend::Cpu,
            device,
            rest: (latent.clone(), vec![0.0; latent.len()]),
            rest_image: rest_image.to_vec(),
            z,
            z_dot,
            image: Vec::new(),
            latent_velocity: vec![0.0; latent.len()],
            latent,
            history: vec![vec![REST_PRESSURE; cfg.actuation_dim]; delays],
            trail: VecDeque::new(),
            unread: Vec::new(),
            overlay: None,
            alarm: Health::Ok,
            steps: 0,
            pending_s: 0.0,
        };
        live.sync()?;
        Ok(live)
    }

    /// Runs the frame loop on `backend` from now on (`device` is its device: a copy of the model
    /// is made there), keeping the current state. Nothing is read back until the next readout.
    pub fn move_to(&mut self, backend: Backend, device: &Device) {
        self.runner = if backend == Backend::Cpu {
            self.model.clone()
        } else {
            self.model.clone().to_device(device)
        };
        self.backend = backend;
        self.device = device.clone();
        let l = self.latent.len();
        self.z = tensor(self.latent.clone(), [1, l], device);
        self.z_dot = tensor(self.latent_velocity.clone(), [1, l], device);
        self.unread.clear();
    }

    /// Updates and returns the flag the page shows: the worst [`Self::health`] since the last
    /// reset or restored state (a non-finite state outranks any distance, a farther one a
    /// nearer).
    pub fn check_health(&mut self) -> &Health {
        let now = self.health();
        let worse = match (&self.alarm, &now) {
            (Health::NonFinite, _) => false,
            (_, Health::NonFinite) => true,
            (Health::Ok, Health::Outside { .. }) => true,
            // Only when it has doubled: a diverging model would otherwise change the
            // page's text every frame.
            (Health::Outside { stds: a }, Health::Outside { stds: b }) => *b > 2.0 * a,
            _ => false,
        };
        if worse {
            self.alarm = now;
        }
        &self.alarm
    }

    /// Whether the current state is inside the training envelope (read back: the state of
    /// the last readout).
    pub fn health(&self) -> Health {
        if self.latent.iter().chain(&self.latent_velocity).any(|v| !v.is_finite()) {
            return Health::NonFinite;
        }
        let std = self.model.config().trained.as_ref().map_or(0.0, |t| t.latent_std);
        if !(std.is_finite() && std > 0.0) {
            return Health::Ok;
        }
        let far = self
            .latent
            .iter()
            .zip(&self.rest.0)
            .map(|(z, r)| (z - r).abs() as f64)
            .fold(0.0, f64::max);
        if far / std > ENVELOPE_STDS {
            Health::Outside { stds: far / std }
        } else {
            Health::Ok
        }
    }

    /// Back to rest (shown after the next readout).
    pub fn reset(&mut self) {
        let (z, zd) = self.rest.clone();
        self.put_state(z, zd);
    }

    fn put_state(&mut self, z: Vec<f32>, z_dot: Vec<f32>) {
        let l = z.len();
        self.z = tensor(z.clone(), [1, l], &self.device);
        self.z_dot = tensor(z_dot.clone(), [1, l], &self.device);
        self.latent = z;
        self.latent_velocity = z_dot;
        self.unread.clear();
        self.trail.clear();
        self.alarm = Health::Ok;
        self.steps = 0;
    }

    /// How many of its steps `elapsed_s` more simulated seconds make, at the model's own dt,
    /// the remainder kept for the next call.
    pub fn steps_due(&mut self, elapsed_s: f64) -> usize {
        let dt = self.model.config().dt;
        self.pending_s += elapsed_s.max(0.0);
        let n = (self.pending_s / dt + 1e-9).floor();
        self.pending_s = (self.pending_s - n * dt).max(0.0);
        n as usize
    }

    /// Simulated seconds since the last reset or restored state.
    pub fn simulated_s(&self) -> f64 {
        self.steps as f64 * self.model.config().dt
    }

    /// Restores a saved latent state (`z`, `z_dot`); shown after the next readout.
    pub fn set_state(&mut self, z: &[f32], z_dot: &[f32]) -> Result<(), String> {
        let l = self.model.config().latent_dim;
        if z.len() != l || z_dot.len() != l {
            return Err(format!(
                "{}: the state has {} latents, the model {l}",
                self.name,
                z.len()
            ));
        }
        self.put_state(z.to_vec(), z_dot.to_vec());
        Ok(())
    }

    /// `steps` dynamics steps under `pressures` (bar) on the model's backend, no readback.
    pub fn advance(&mut self, pressures: &[f64], steps: usize) -> Result<(), String> {
        let cfg = self.model.config();
        let m = cfg.actuation_dim;
        if pressures.len() != m {
            return Err(format!("{}: {} pressures for {m} inputs", self.name, pressures.len()));
        }
        for _ in 0..steps {
            self.history.remove(0);
            self.history.push(pressures.iter().map(|&p| p as f32).collect());
            let u: Vec<f32> = self.history.iter().flatten().copied().collect();
            let n = u.len();
            let (z, zd) = self
                .runner
                .step(self.z.clone(), self.z_dot.clone(), tensor(u, [1, n], &self.device))
                .map_err(|e| format!("{}: {e}", self.name))?;
            self.z = z;
            self.z_dot = zd;
            self.unread.push(self.z.clone());
            self.steps += 1;
        }
        Ok(())
    }

    /// The decode (and overlay) of the current state and the unread steps, as tensors.
    pub fn readout(&mut self) -> Readout {
        let (image, maps) = self.runner.decode_with_attention(self.z.clone());
        let steps = (!self.unread.is_empty()).then(|| Tensor::cat(std::mem::take(&mut self.unread), 0));
        let (mut centres, mut forces) = (None, None);
        if let (Some(abcd), Some(maps)) = (self.runner.decoder.abcd(), maps) {
            let c = attention_centres(maps);
            let [_, n, _] = c.dims();
            if let Some(osc) = self.runner.dynamics.oscillator()
                && self.model.config().latent_dim == 2 * n
            {
                let u: Vec<f32> = self.history.iter().flatten().copied().collect();
                let w = u.len();
                let f = osc.input_map.forward(tensor(u, [1, w], &self.device));
                forces = Some(abcd.node_positions(f.reshape([1, n, 2]), false));
            }
            centres = Some(c);
        }
        Readout {
            image,
            z: self.z.clone(),
            z_dot: self.z_dot.clone(),
            steps,
            centres,
            forces,
        }
    }

    /// Takes a frame's values.
    pub fn apply(&mut self, f: Frame) {
        let l = self.model.config().latent_dim.max(1);
        for z in f.steps.chunks(l) {
            if self.trail.len() == LATENT_HISTORY {
                self.trail.pop_front();
            }
            self.trail.push_back(z.to_vec());
        }
        self.image = f.image;
        self.latent = f.z;
        self.latent_velocity = f.z_dot;
        self.overlay = f.has_overlay.then(|| {
            let centres = f.centres.chunks(2).map(|p| (p[0], p[1])).collect();
            let max = f.forces.chunks(2).map(|p| p[0].hypot(p[1])).fold(1e-12f32, f32::max);
            let forces = f.forces.chunks(2).map(|p| (p[0] / max, p[1] / max)).collect();
            Overlay { centres, forces }
        });
    }

    /// Readout, readback and apply at once (the CPU backend; an error on WebGPU, which reads
    /// asynchronously).
    pub fn sync(&mut self) -> Result<(), String> {
        // Never start a WebGPU readback only to drop it: a buffer left mapping breaks the next.
        if self.backend != Backend::Cpu {
            return Err(format!(
                "{}: the {} reads back asynchronously",
                self.name,
                self.backend.label()
            ));
        }
        let frame = ready_now(self.readout().read())
            .ok_or_else(|| format!("{}: the {} reads back asynchronously", self.name, self.backend.label()))??;
        self.apply(frame);
        Ok(())
    }

    /// The overlay of an ABCD model with 2-D oscillator nodes (oscillator positions and, for
    /// the oscillator dynamics, the input forces); None for other models.
    pub fn overlay(&self) -> Option<&Overlay> {
        self.overlay.as_ref()
    }

    /// The current state as the authors' "save state": the decoded image, the decoded frames
    /// one step before (`z - dt z_dot`) and after (one more step under the last pressures),
    /// the latent state and the pressures. Computed on the CPU copy of the model from the
    /// last values read back.
    pub fn save_state(&self) -> Result<SavedState, String> {
        let cfg = self.model.config();
        let device = Device::flex();
        let l = cfg.latent_dim;
        let z = tensor(self.latent.clone(), [1, l], &device);
        let z_dot = tensor(self.latent_velocity.clone(), [1, l], &device);
        let dt = cfg.dt as f32;
        let now = to_vec(self.model.decode(z.clone()));
        let prev = to_vec(self.model.decode(z.clone() - z_dot.clone().mul_scalar(dt)));
        let u: Vec<f32> = self.history.iter().flatten().copied().collect();
        let n = u.len();
        let (zn, _) = self
            .model
            .step(z, z_dot, tensor(u, [1, n], &device))
            .map_err(|e| format!("{}: {e}", self.name))?;
        let next = to_vec(self.model.decode(zn));
        let clamp = |v: Vec<f32>| v.iter().map(|v| v.clamp(0.0, 1.0)).collect();
        Ok(SavedState {
            version: 1,
            model: self.name.clone(),
            shape: [cfg.channels, cfg.resolution, cfg.resolution],
            image: clamp(now),
            prev: clamp(prev),
            next: clamp(next),
            z: self.latent.clone(),
            z_dot: self.latent_velocity.clone(),
            pressures: self.history.last().cloned().unwrap_or_default(),
        })
    }
}

/// RGBA pixels of a frame of `channels` planes (1 gray, 3 RGB; C-order, `[0, 1]`), tinted blue
/// where the motion envelope (one value per channel and pixel, the brightest over training)
/// is bright: the range of motion seen in the data.
pub fn frame_rgba(image: &[f32], channels: usize, envelope: Option<&[u8]>) -> Vec<u8> {
    let u8s: Vec<u8> = image
        .iter()
        .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect();
    let mut out = frame_rgba_u8(&u8s, channels);
    if let Some(e) = envelope {
        let n = image.len() / channels.max(1);
        for i in 0..n {
            let lit = (0..channels).any(|c| e.get(c * n + i).is_some_and(|&v| v > 80));
            if lit {
                let px = &mut out[4 * i..4 * i + 3];
                let g = ((px[0] as u16 + px[1] as u16 + px[2] as u16) / 3) as u8;
                px.copy_from_slice(&[g / 2, g / 2 + 30, (g / 2).saturating_add(110)]);
            }
        }
    }
    out
}

/// RGBA pixels of a uint8 frame of `channels` planes (1 gray, 3 RGB; C-order).
pub fn frame_rgba_u8(px: &[u8], channels: usize) -> Vec<u8> {
    let n = px.len() / channels.max(1);
    (0..n)
        .flat_map(|i| match channels {
            3 => [px[i], px[n + i], px[2 * n + i], 255],
            _ => [px[i], px[i], px[i], 255],
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canvas_mapping_and_envelope_tint() {
        // Pixel centres: -1 is the centre of pixel 0, +1 of pixel 31.
        assert_eq!(to_canvas(-1.0, 32, 6.0), 3.0);
        assert_eq!(to_canvas(1.0, 32, 6.0), 31.5 * 6.0);
        let px = frame_rgba(&[0.0, 1.0], 1, Some(&[255, 0]));
        assert_eq!(&px[4..], &[255, 255, 255, 255], "outside the envelope: gray");
        assert_eq!(&px[..4], &[0, 30, 110, 255], "inside: tinted");
        // RGB planes (C-order) become RGBA pixels.
        let rgb = frame_rgba(&[1.0, 0.0, 0.0, 1.0, 0.0, 0.0], 3, None);
        assert_eq!(rgb, [255, 0, 0, 255, 0, 255, 0, 255]);
    }

    use scr_core::model::ModelConfig;
    use scr_core::twin::{Twin, TwinConfig};

    fn live_stds(m: &LiveModel) -> f64 {
        match m.health() {
            Health::Outside { stds } => stds,
            _ => 0.0,
        }
    }

    #[test]
    fn a_state_far_from_rest_or_not_finite_is_flagged() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../static/models/koopman.scrmodel");
        let model = scr_core::model::file::load_model(&std::fs::read(path).unwrap(), &Device::flex()).unwrap();
        let std = model.config().trained.as_ref().unwrap().latent_std as f32;
        let mut live = LiveModel::new("koopman", model, &vec![0.1f32; 1024]).unwrap();
        assert_eq!(live.health(), Health::Ok, "at rest");
        let (rest, still) = (live.latent.clone(), vec![0.0f32; live.latent.len()]);
        let moved = |d: f32| {
            let mut z = rest.clone();
            z[3] += d * std;
            z
        };
        live.set_state(&moved(39.0), &still).unwrap();
        assert_eq!(live.health(), Health::Ok, "39 latent stds from rest is still inside");
        live.set_state(&moved(-45.0), &still).unwrap();
        match live.health() {
            Health::Outside { stds } => assert!((stds - 45.0).abs() < 1e-3, "{stds}"),
            other => panic!("{other:?}"),
        }
        assert!(live.health().warning().unwrap().contains("45 latent stds from rest"));
        // The page's flag stays up when the state swings back in (a growing oscillation),
        // until a reset or a restored state.
        let stds = live_stds(&live);
        assert_eq!(*live.check_health(), Health::Outside { stds });
        live.latent = rest.clone();
        assert_eq!(live.health(), Health::Ok);
        assert!(matches!(live.check_health(), Health::Outside { .. }), "latched");
        live.set_state(&moved(1.0), &still).unwrap();
        assert_eq!(*live.check_health(), Health::Ok, "a restored state clears it");
        let mut bad = rest.clone();
        bad[0] = f32::NAN;
        live.set_state(&bad, &still).unwrap();
        assert_eq!(live.health(), Health::NonFinite);
        live.reset();
        assert_eq!(live.health(), Health::Ok, "reset recovers");
    }

    /// No false alarm: every shipped model held 5 s at the corners of the training pressures
    /// (the robot settles in about 2 s) stays inside the envelope. Held longer, the plain MLP
    /// drifts on (42 stds after 10 s: its static-holding failure of the stress test), and
    /// then the flag is right.
    #[test]
    fn shipped_models_in_the_training_range_are_not_flagged() {
        let mut twin = Twin::new(TwinConfig::default(), 0).unwrap();
        let rest: Vec<f32> = twin.observe().image.iter().map(|&v| v as f32 / 255.0).collect();
        for name in crate::shipped::SHIPPED {
            let path = format!("{}/../static/models/{name}.scrmodel", env!("CARGO_MANIFEST_DIR"));
            let model = scr_core::model::file::load_model(&std::fs::read(path).unwrap(), &Device::flex()).unwrap();
            let mut live = LiveModel::new(name, model, &rest).unwrap();
            for p in [
                [0.86, 0.0, 0.86, 0.0],
                [0.0, 0.86, 0.0, 0.86],
                [0.86, 0.86, 0.0, 0.0],
                [0.43; 4],
            ] {
                live.reset();
                for _ in 0..10 {
                    live.advance(&p, 25).unwrap();
                    live.sync().unwrap();
                    assert_eq!(live.health(), Health::Ok, "{name} at {p:?}");
                }
            }
        }
    }

    /// The authors' real-robot models run at their own 60 Hz beside the twin's at 50 Hz: one
    /// second of the page's time is 60 steps of one and 50 of the other, whatever the frame
    /// lengths the browser hands over; and they start from their own rest frame, in colour.
    #[test]
    fn each_model_steps_at_its_own_rate_from_its_own_rest() {
        let load = |path: &str| {
            scr_core::model::file::load_model(
                &std::fs::read(format!("{}/../{path}", env!("CARGO_MANIFEST_DIR"))).unwrap(),
                &Device::flex(),
            )
            .unwrap()
        };
        let real = load("static/models/real/ral_koopman_abcd.scrmodel");
        let (rest, _) = scr_core::model::rest::rest_frame(real.config()).unwrap();
        assert_eq!(rest.len(), 3 * 32 * 32);
        let mut ral = LiveModel::new("ral_koopman_abcd", real, &rest).unwrap();
        let twin = load("static/models/von.scrmodel");
        let (gray, _) = scr_core::model::rest::rest_frame(twin.config()).unwrap();
        let mut von = LiveModel::new("von", twin, &gray).unwrap();
        let (mut a, mut b) = (0, 0);
        // Frames of 16.9 ms and 7 ms, alternating: one simulated second in all.
        let frames: [f64; 2] = [0.0169, 0.007];
        let mut t = 0.0f64;
        let mut k = 0;
        while t < 1.0 - 1e-9 {
            let dt = frames[k % 2].min(1.0 - t);
            a += ral.steps_due(dt);
            b += von.steps_due(dt);
            t += dt;
            k += 1;
        }
        assert_eq!((a, b), (59, 50), "60 Hz (dt 0.01667 s: 59 full steps in 1 s) and 50 Hz");
        // Its first frame is its rest frame, drawn in colour.
        ral.sync().unwrap();
        let mse = ral.image.iter().zip(&rest).map(|(x, y)| (x - y).powi(2)).sum::<f32>() / rest.len() as f32;
        assert!(mse < 2e-4, "{mse}");
        let rgba = frame_rgba(&ral.image, 3, None);
        assert!(rgba.chunks(4).any(|p| p[0].abs_diff(p[2]) > 8), "not gray");
    }

    #[test]
    fn models_step_under_pressure_and_reset_to_rest() {
        let mut twin = Twin::new(TwinConfig::default(), 0).unwrap();
        let rest: Vec<f32> = twin.observe().image.iter().map(|&v| v as f32 / 255.0).collect();
        for preset in ["koopman", "von"] {
            let model = LatentModel::new(ModelConfig::preset(preset).unwrap(), 1, &Device::flex()).unwrap();
            let mut live = LiveModel::new(preset, model, &rest).unwrap();
            let at_rest = live.latent.clone();
            live.advance(&[0.0, 0.8, 0.0, 0.8], 25).unwrap();
            assert_eq!(live.latent, at_rest, "nothing is read back before the readout");
            live.sync().unwrap();
            assert_ne!(live.latent, at_rest, "{preset}: pressure moves the latent state");
            assert_eq!(frame_rgba(&live.image, 1, None).len(), 32 * 32 * 4);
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
            live.sync().unwrap();
            assert_eq!(live.latent, z);
            assert_eq!(live.latent_velocity, zd);
            let clamped: Vec<f32> = live.image.iter().map(|v| v.clamp(0.0, 1.0)).collect();
            assert_eq!(clamped, s.image, "the saved image is the decode of the restored state");
            assert!(live.set_state(&z[..3], &zd).unwrap_err().contains("3 latents"));
            live.reset();
            live.sync().unwrap();
            assert_eq!(live.latent, at_rest);
            assert!(
                live.advance(&[0.1], 1)
                    .unwrap_err()
                    .contains("1 pressures for 4 inputs")
            );
        }
    }
}
