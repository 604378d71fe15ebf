//! Conformance against reference outputs computed with the authors' PyTorch code
//! (`reference_outputs.npz` beside each checkpoint in `tests/fixtures/torch/`): decoded images, attention and
//! background maps, encoder mean and log-variance, the JVP latent velocity, one dynamics step,
//! and a 50-step rollout with its decoded frames.
//!
//! Tolerances: images and maps by maximum absolute error (at most 1e-5); latents and
//! velocities by maximum absolute error relative to the largest reference magnitude of that
//! key (at most 1e-4), so that near-zero entries do not make the measure meaningless.

use burn::prelude::*;

use super::{LatentModel, ModelError};
use crate::data::{ArrayData, NpzReader};

/// Tolerance on images and maps (max abs error).
pub const IMAGE_TOL: f64 = 1e-5;
/// Tolerance on latents and velocities (max abs error / max abs reference).
pub const LATENT_TOL: f64 = 1e-4;

/// How one key is compared.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Measure {
    /// Maximum absolute error.
    Absolute,
    /// Maximum absolute error over the largest reference magnitude.
    Relative,
}

/// The comparison of one output.
#[derive(Clone, Debug, PartialEq)]
pub struct KeyReport {
    /// Reference key.
    pub key: String,
    /// Measure used.
    pub measure: Measure,
    /// The error by that measure.
    pub error: f64,
    /// Maximum absolute error.
    pub max_abs: f64,
    /// Tolerance for this key.
    pub tolerance: f64,
}

impl KeyReport {
    /// Whether the error is within tolerance.
    pub fn passed(&self) -> bool {
        self.error <= self.tolerance
    }
}

fn array(r: &mut NpzReader, key: &str) -> Result<(Vec<usize>, Vec<f32>), ModelError> {
    let a = r.read(key).map_err(|e| ModelError::File(format!("reference: {e}")))?;
    let data = match a.data {
        ArrayData::F32(v) => v,
        ArrayData::F64(v) => v.into_iter().map(|x| x as f32).collect(),
        ArrayData::U8(_) => {
            return Err(ModelError::File(format!("reference `{key}` is uint8, expected float")));
        }
    };
    Ok((a.shape, data))
}

fn t2(shape: &[usize], data: Vec<f32>, device: &Device) -> Result<Tensor<2>, ModelError> {
    match shape {
        [a, b] => Ok(super::params::tensor(data, [*a, *b], device)),
        _ => Err(ModelError::Input(format!(
            "reference array has shape {shape:?}, expected 2-D"
        ))),
    }
}

fn t4(shape: &[usize], data: Vec<f32>, device: &Device) -> Result<Tensor<4>, ModelError> {
    match shape {
        [a, b, c, d] => Ok(super::params::tensor(data, [*a, *b, *c, *d], device)),
        _ => Err(ModelError::Input(format!(
            "reference array has shape {shape:?}, expected 4-D"
        ))),
    }
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap_or_default()
}

fn compare(key: &str, got: Vec<f32>, want: &[f32], measure: Measure) -> KeyReport {
    let max_abs = if got.len() != want.len() {
        f64::INFINITY
    } else {
        got.iter()
            .zip(want)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .fold(0.0, f64::max)
    };
    let (error, tolerance) = match measure {
        Measure::Absolute => (max_abs, IMAGE_TOL),
        Measure::Relative => {
            let scale = want.iter().map(|v| v.abs() as f64).fold(0.0, f64::max).max(1e-12);
            (max_abs / scale, LATENT_TOL)
        }
    };
    KeyReport {
        key: key.to_owned(),
        measure,
        error: if error.is_nan() { f64::INFINITY } else { error },
        max_abs,
        tolerance,
    }
}

/// Runs the model on the reference inputs and compares every reference output.
pub fn check_conformance(model: &LatentModel, reference: &[u8], device: &Device) -> Result<Vec<KeyReport>, ModelError> {
    let mut r = NpzReader::new(reference).map_err(|e| ModelError::File(format!("reference: {e}")))?;
    let mut reports = decoder_reports(model, &mut r, device)?;
    reports.extend(encoder_reports(model, &mut r, device)?);
    reports.extend(dynamics_reports(model, &mut r, device)?);
    Ok(reports)
}

/// Decoded images (and the ABCD's attention and background maps) of the reference latents.
fn decoder_reports(model: &LatentModel, r: &mut NpzReader, device: &Device) -> Result<Vec<KeyReport>, ModelError> {
    let (zs, z) = array(r, "z")?;
    let z = t2(&zs, z, device)?;
    let (_, decoded) = array(r, "decoded")?;
    let mut reports = vec![compare(
        "decoded",
        values(model.decode(z.clone())),
        &decoded,
        Measure::Absolute,
    )];
    if r.contains("attention") {
        let attention = model
            .attention(z)
            .ok_or_else(|| ModelError::Input("the reference has attention maps but the model has no ABCD".into()))?;
        let (_, maps) = array(r, "attention")?;
        let (_, bg) = array(r, "background")?;
        reports.push(compare("attention", values(attention.maps), &maps, Measure::Absolute));
        reports.push(compare(
            "background",
            values(attention.background),
            &bg,
            Measure::Absolute,
        ));
    }
    Ok(reports)
}

/// Mean, log-variance and JVP velocity of the reference observations.
fn encoder_reports(model: &LatentModel, r: &mut NpzReader, device: &Device) -> Result<Vec<KeyReport>, ModelError> {
    let (xs, x) = array(r, "encoder_input")?;
    let x = t4(&xs, x, device)?;
    let (mu, logvar) = model.encode(x.clone())?;
    let (_, mu_ref) = array(r, "mu")?;
    let (_, logvar_ref) = array(r, "logvar")?;
    let (ds, o_dot) = array(r, "o_dot")?;
    let (_, mu_dot) = model.encode_with_velocity(x, t4(&ds, o_dot, device)?)?;
    let (_, jvp_ref) = array(r, "z_dot_jvp")?;
    Ok(vec![
        compare("mu", values(mu), &mu_ref, Measure::Relative),
        compare("logvar", values(logvar), &logvar_ref, Measure::Relative),
        compare("z_dot_jvp", values(mu_dot), &jvp_ref, Measure::Relative),
    ])
}

/// One step, and a rollout with its decoded frames, from the reference state and inputs.
fn dynamics_reports(model: &LatentModel, r: &mut NpzReader, device: &Device) -> Result<Vec<KeyReport>, ModelError> {
    let (ss, sz) = array(r, "step_z")?;
    let (_, szd) = array(r, "step_z_dot")?;
    let (us, su) = array(r, "step_u")?;
    let (zn, zdn) = model.step(
        t2(&ss, sz.clone(), device)?,
        t2(&ss, szd.clone(), device)?,
        t2(&us, su, device)?,
    )?;
    let (_, zn_ref) = array(r, "step_z_next")?;
    let (_, zdn_ref) = array(r, "step_z_dot_next")?;
    let mut reports = vec![
        compare("step_z_next", values(zn), &zn_ref, Measure::Relative),
        compare("step_z_dot_next", values(zdn), &zdn_ref, Measure::Relative),
    ];
    let (rs, ru) = array(r, "rollout_u")?;
    let l = ss[1];
    let steps = rs[0];
    let u = super::params::tensor(ru, [steps, 1, rs[1]], device);
    let z0 = super::params::tensor(sz[..l].to_vec(), [1, l], device);
    let zd0 = super::params::tensor(szd[..l].to_vec(), [1, l], device);
    let (zr, zdr) = model.rollout(z0, zd0, u)?;
    let (_, zr_ref) = array(r, "rollout_z")?;
    let (_, zdr_ref) = array(r, "rollout_z_dot")?;
    let (_, dec_ref) = array(r, "rollout_decoded")?;
    let zr2: Tensor<2> = zr.reshape([steps, l]);
    reports.push(compare("rollout_z", values(zr2.clone()), &zr_ref, Measure::Relative));
    reports.push(compare(
        "rollout_z_dot",
        values(zdr.reshape([steps, l])),
        &zdr_ref,
        Measure::Relative,
    ));
    reports.push(compare(
        "rollout_decoded",
        values(model.decode(zr2)),
        &dec_ref,
        Measure::Absolute,
    ));
    Ok(reports)
}
