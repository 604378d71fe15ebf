//! Training data: a recording checked against the model and cut into batches of consecutive
//! frames with observation velocities (as the authors' code: forward difference at a batch's first
//! frame, central inside, backward at the last).

use std::ops::Range;

use burn::prelude::*;

use super::TrainError;
use crate::data::Recording;
use crate::model::params::tensor;
use crate::model::{ModelConfig, stack_delays};

/// A recording as float frames and pressures, checked against a model config.
#[derive(Clone, Debug)]
pub struct Dataset {
    /// Frames `(N, C, H, W)` in `[0, 1]`.
    pub frames: Vec<f32>,
    /// Pressures `(N, m)` in bar.
    pub pressure: Vec<f32>,
    /// Number of frames.
    pub len: usize,
    /// Values per frame.
    pub frame_len: usize,
    /// `[C, H, W]`.
    pub shape: [usize; 3],
    /// Pressure channels.
    pub channels: usize,
    /// Leading rest frames (`trajectory_time == 0`).
    pub rest_frames: usize,
    /// Time step in s.
    pub dt: f64,
}

/// A batch on a device.
#[derive(Clone, Debug)]
pub struct Batch {
    /// Images `(B, C, H, W)`.
    pub images: Tensor<4>,
    /// Observation velocities `(B, C, H, W)` per second.
    pub images_dot: Tensor<4>,
    /// Delay-stacked inputs `(B, m * delays)`; row `i` drives the step from frame `i`.
    pub inputs: Tensor<2>,
}

impl Dataset {
    /// Checks a recording against the model: image size and channels, pressure channels, dt,
    /// finite values. `what` names the file in errors.
    pub fn new(rec: &Recording, model: &ModelConfig, what: &str) -> Result<Self, TrainError> {
        let f = &rec.frames;
        let want = [model.channels, model.resolution, model.resolution];
        let shape = [f.channels, f.height, f.width];
        if shape != want {
            return Err(TrainError::Data(format!(
                "{what}: images are {}x{}x{} (channels x height x width), the model `{}` needs {}x{}x{}",
                shape[0], shape[1], shape[2], model.name, want[0], want[1], want[2]
            )));
        }
        if rec.actuation_dim != model.actuation_dim {
            return Err(TrainError::Data(format!(
                "{what}: {} pressure channels, the model needs {}",
                rec.actuation_dim, model.actuation_dim
            )));
        }
        if (rec.dt - model.dt).abs() > 1e-9 {
            return Err(TrainError::Data(format!(
                "{what}: dt is {} s, the model's is {} s",
                rec.dt, model.dt
            )));
        }
        if let Some(i) = rec.pressure.iter().position(|p| !p.is_finite()) {
            return Err(TrainError::Data(format!(
                "{what}: pressure p{} at frame {} is {} (not a finite number)",
                i % rec.actuation_dim + 1,
                i / rec.actuation_dim,
                rec.pressure[i]
            )));
        }
        let n = rec.len();
        let frame_len = f.frame_len();
        let mut frames = Vec::with_capacity(n * frame_len);
        for i in 0..n {
            frames.extend(f.frame_f32(i));
        }
        if let Some(i) = frames.iter().position(|v| !v.is_finite()) {
            return Err(TrainError::Data(format!(
                "{what}: frame {} has a non-finite pixel",
                i / frame_len
            )));
        }
        Ok(Self {
            frames,
            pressure: rec.pressure.iter().map(|&p| p as f32).collect(),
            len: n,
            frame_len,
            shape,
            channels: rec.actuation_dim,
            rest_frames: rec.rest_frames(),
            dt: rec.dt,
        })
    }

    /// Consecutive non-overlapping batches of `size` frames inside `range`.
    pub fn batch_starts(&self, range: Range<usize>, size: usize) -> Vec<usize> {
        let mut out = Vec::new();
        let mut s = range.start;
        while s + size <= range.end {
            out.push(s);
            s += size;
        }
        out
    }

    /// Frames `start..start+len` as a `(len, C, H, W)` tensor.
    pub fn images(&self, start: usize, len: usize, device: &Device) -> Tensor<4> {
        let [c, h, w] = self.shape;
        let data = self.frames[start * self.frame_len..(start + len) * self.frame_len].to_vec();
        tensor(data, [len, c, h, w], device)
    }

    /// Observation velocities of frames `start..start+len` computed inside that window.
    pub fn velocities(&self, start: usize, len: usize) -> Vec<f32> {
        let n = self.frame_len;
        let dt = self.dt as f32;
        let frame = |i: usize| &self.frames[(start + i) * n..(start + i + 1) * n];
        let mut out = Vec::with_capacity(len * n);
        for i in 0..len {
            let (a, b, scale) = if len == 1 {
                (0, 0, 0.0)
            } else if i == 0 {
                (1, 0, 1.0 / dt)
            } else if i == len - 1 {
                (len - 1, len - 2, 1.0 / dt)
            } else {
                (i + 1, i - 1, 0.5 / dt)
            };
            out.extend(frame(a).iter().zip(frame(b)).map(|(x, y)| (x - y) * scale));
        }
        out
    }

    /// Pressures of frames `start..start+len`, delay-stacked `(len, m * delays)`; the
    /// delays before `start` repeat the first input, as in a batch.
    pub fn inputs(&self, start: usize, len: usize, delays: usize, device: &Device) -> Tensor<2> {
        let m = self.channels;
        let u = &self.pressure[start * m..(start + len) * m];
        tensor(stack_delays(u, m, delays), [len, m * delays], device)
    }

    /// The batch of frames `start..start+len`.
    pub fn batch(&self, start: usize, len: usize, delays: usize, device: &Device) -> Batch {
        let [c, h, w] = self.shape;
        Batch {
            images: self.images(start, len, device),
            images_dot: tensor(self.velocities(start, len), [len, c, h, w], device),
            inputs: self.inputs(start, len, delays, device),
        }
    }

    /// Per channel `[min, max]` pressure over `range`.
    pub fn pressure_range(&self, range: Range<usize>) -> Vec<[f64; 2]> {
        (0..self.channels)
            .map(|c| {
                range.clone().fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], i| {
                    let p = self.pressure[i * self.channels + c] as f64;
                    [lo.min(p), hi.max(p)]
                })
            })
            .collect()
    }

    /// Per pixel maximum over `range` (uint8): the range of motion.
    pub fn motion_envelope(&self, range: Range<usize>) -> Vec<u8> {
        let mut out = vec![0.0f32; self.frame_len];
        for i in range {
            for (o, v) in out
                .iter_mut()
                .zip(&self.frames[i * self.frame_len..(i + 1) * self.frame_len])
            {
                *o = o.max(*v);
            }
        }
        out.iter().map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::Frames;

    #[test]
    fn velocities_are_forward_central_backward_differences() {
        // One-pixel frames with values t^2: forward (1-0)/dt, central (t+1)^2-(t-1)^2 / 2dt = 2t/dt,
        // backward.
        let n = 5;
        let vals: Vec<u8> = (0..n).map(|t| (t * t) as u8).collect();
        let mut rec = Recording::new(Frames::gray_u8(n, 1, 1, vals), 1, vec![0.0; n]).unwrap();
        rec.dt = 0.02;
        let mut cfg = ModelConfig::preset("koopman").unwrap();
        cfg.resolution = 16;
        let err = Dataset::new(&rec, &cfg, "x.npz").unwrap_err().to_string();
        assert!(err.contains("images are 1x1x1"), "{err}");
        let ds = Dataset {
            frames: (0..n).map(|t| (t * t) as f32).collect(),
            pressure: vec![0.0; n],
            len: n,
            frame_len: 1,
            shape: [1, 1, 1],
            channels: 1,
            rest_frames: 0,
            dt: 0.02,
        };
        let v = ds.velocities(0, n);
        let want = [1.0 / 0.02, 2.0 / 0.02, 4.0 / 0.02, 6.0 / 0.02, 7.0 / 0.02];
        for (a, b) in v.iter().zip(want) {
            assert!((a - b).abs() < 1e-3, "{v:?}");
        }
        assert_eq!(ds.batch_starts(1..12, 5), vec![1, 6]);
    }
}
