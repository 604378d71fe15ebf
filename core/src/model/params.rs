//! Where a model's parameters come from.
//!
//! Every module is built through a [`ParamSource`] that is asked for each tensor by its
//! **PyTorch name and PyTorch shape** (`encoder.0.weight`, `(32, 1, 4, 4)`) together with the
//! authors' initialisation for it. [`RandomInit`] draws that initialisation (seeded);
//! [`TensorMap`] hands out tensors read from a checkpoint and reports missing, extra and
//! mis-shaped tensors by name. One construction path therefore serves new models and
//! imported ones, and the import mapping is exactly the architecture's definition.

use std::collections::BTreeMap;

use burn::prelude::*;
use burn::tensor::TensorData;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

use super::ModelError;

/// How a parameter is initialised for a new model (the authors' choices).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Init {
    /// Xavier (Glorot) uniform for a PyTorch weight of the requested shape.
    XavierUniform,
    /// PyTorch's default for `nn.Linear` weights and biases: `U(-1/sqrt(fan_in), 1/sqrt(fan_in))`.
    TorchDefault {
        /// Input features of the layer.
        fan_in: usize,
    },
    /// Every element equal to a constant.
    Constant(f32),
    /// Standard normal times `std`.
    Normal {
        /// Standard deviation.
        std: f32,
    },
    /// `diag * I + noise * N(0, 1)` for a square matrix (the Koopman operator).
    NoisyIdentity {
        /// Diagonal value.
        diag: f32,
        /// Noise standard deviation.
        noise: f32,
    },
}

/// Supplies tensors by PyTorch name and shape. Returned data is in PyTorch (C-order) layout.
pub trait ParamSource {
    /// The tensor `name` of `shape`, or an error naming it.
    fn take(&mut self, name: &str, shape: &[usize], init: Init) -> Result<Vec<f32>, ModelError>;
}

/// Fresh parameters from the authors' initialisation, with a seed.
pub struct RandomInit {
    rng: rand_chacha::ChaCha8Rng,
}

impl RandomInit {
    /// A seeded initialiser.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed),
        }
    }
}

fn fans(shape: &[usize]) -> (usize, usize) {
    match shape {
        [] => (1, 1),
        [n] => (*n, *n),
        [out, inp, rest @ ..] => {
            let receptive: usize = rest.iter().product();
            (inp * receptive, out * receptive)
        }
    }
}

impl ParamSource for RandomInit {
    fn take(&mut self, _name: &str, shape: &[usize], init: Init) -> Result<Vec<f32>, ModelError> {
        let n: usize = shape.iter().product();
        let normal = Normal::new(0.0f32, 1.0).expect("unit normal");
        Ok(match init {
            Init::XavierUniform => {
                let (fi, fo) = fans(shape);
                let a = (6.0 / (fi + fo) as f64).sqrt() as f32;
                (0..n).map(|_| self.rng.random_range(-a..=a)).collect()
            }
            Init::TorchDefault { fan_in } => {
                let a = 1.0 / (fan_in.max(1) as f32).sqrt();
                (0..n).map(|_| self.rng.random_range(-a..=a)).collect()
            }
            Init::Constant(c) => vec![c; n],
            Init::Normal { std } => (0..n).map(|_| std * normal.sample(&mut self.rng)).collect(),
            Init::NoisyIdentity { diag, noise } => {
                let side = shape.first().copied().unwrap_or(0);
                (0..n)
                    .map(|i| {
                        let d = if i / side.max(1) == i % side.max(1) { diag } else { 0.0 };
                        d + noise * normal.sample(&mut self.rng)
                    })
                    .collect()
            }
        })
    }
}

/// Named tensors from a checkpoint, handed out once each.
#[derive(Default)]
pub struct TensorMap {
    tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
}

impl TensorMap {
    /// An empty map.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a tensor (PyTorch layout). Non-finite values are rejected here, naming the tensor.
    pub fn insert(&mut self, name: &str, shape: Vec<usize>, data: Vec<f32>) -> Result<(), ModelError> {
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite {
                tensor: name.to_owned(),
                index: i,
            });
        }
        self.tensors.insert(name.to_owned(), (shape, data));
        Ok(())
    }

    /// Shape of a tensor not taken yet.
    pub fn shape_of(&self, name: &str) -> Option<&[usize]> {
        self.tensors.get(name).map(|(s, _)| s.as_slice())
    }

    /// Names not taken yet.
    pub fn remaining(&self) -> Vec<String> {
        self.tensors.keys().cloned().collect()
    }

    /// Fails if any tensor was not used by the model.
    pub fn finish(self) -> Result<(), ModelError> {
        if self.tensors.is_empty() {
            Ok(())
        } else {
            Err(ModelError::ExtraTensors {
                tensors: self
                    .tensors
                    .iter()
                    .map(|(k, (s, _))| format!("{k} {s:?}"))
                    .collect::<Vec<_>>()
                    .join(", "),
            })
        }
    }
}

impl ParamSource for TensorMap {
    fn take(&mut self, name: &str, shape: &[usize], _init: Init) -> Result<Vec<f32>, ModelError> {
        let (found, data) = self.tensors.remove(name).ok_or_else(|| ModelError::MissingTensor {
            tensor: name.to_owned(),
            expected: shape.to_vec(),
        })?;
        // A PyTorch scalar parameter () and a one-element vector (1,) hold the same thing.
        let same = found == shape || (found.iter().product::<usize>() == 1 && shape.iter().product::<usize>() == 1);
        if !same {
            return Err(ModelError::ShapeMismatch {
                tensor: name.to_owned(),
                expected: shape.to_vec(),
                found,
            });
        }
        Ok(data)
    }
}

/// A float tensor from C-order data.
pub fn tensor<const D: usize>(data: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(data, shape), device)
}

/// Transposes a row-major `rows x cols` matrix.
pub fn transpose(data: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut out = vec![0.0; data.len()];
    for r in 0..rows {
        for c in 0..cols {
            out[c * rows + r] = data[r * cols + c];
        }
    }
    out
}

/// Wraps a source and keeps a copy of every tensor handed out, by PyTorch name and shape
/// (e.g. to export freshly initialised weights for a PyTorch baseline).
pub struct Recorder<S> {
    inner: S,
    /// `(name, shape, data)` in the order they were taken.
    pub taken: Vec<(String, Vec<usize>, Vec<f32>)>,
}

impl<S> Recorder<S> {
    /// Records what `inner` supplies.
    pub fn new(inner: S) -> Self {
        Self {
            inner,
            taken: Vec::new(),
        }
    }
}

impl<S: ParamSource> ParamSource for Recorder<S> {
    fn take(&mut self, name: &str, shape: &[usize], init: Init) -> Result<Vec<f32>, ModelError> {
        let data = self.inner.take(name, shape, init)?;
        self.taken.push((name.to_owned(), shape.to_vec(), data.clone()));
        Ok(data)
    }
}
