//! The low-level pressure controller of the rig: one proportional valve loop per input.
//!
//! Each input follows its command through a first-order lag (time constant `time_constant`),
//! limited to `rate_limit` bar/s and saturated to `0..=max_pressure`. The sensor reads the
//! chamber pressure plus a small offset and Gaussian noise. This lag is why fast "upswing"
//! plans fail on the real robot: the models are trained on measured pressures and the
//! optimiser does not know the controller.

use rand::Rng;
use rand_distr::{Distribution, Normal};

/// Number of pressure inputs p1..p4 = (segment 1 A, segment 1 B, segment 2 A, segment 2 B).
pub const INPUTS: usize = 4;

/// Parameters of the pressure loop. Pressures in bar, times in s.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
// A twin-config file names only what it changes; anything else keeps today's value.
#[serde(default, deny_unknown_fields)]
pub struct PressureParams {
    /// First-order lag time constant, in s (default: 0.08).
    pub time_constant: f64,
    /// Maximum rate of change of chamber pressure, in bar/s (default: 1.5).
    pub rate_limit: f64,
    /// Saturation of the valves (physically allowed maximum), in bar (default: 2.0).
    pub max_pressure: f64,
    /// Standard deviation of the pressure sensor noise, in bar (default: 0.003).
    pub sensor_noise: f64,
    /// Constant sensor offset, in bar (the real rig reads about 0.001 bar at rest) (default: 0.001).
    pub sensor_offset: f64,
}

impl Default for PressureParams {
    fn default() -> Self {
        Self {
            time_constant: 0.08,
            rate_limit: 1.5,
            max_pressure: 2.0,
            sensor_noise: 0.003,
            sensor_offset: 0.001,
        }
    }
}

/// A bad command or parameter for the pressure loop.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PressureError {
    /// A commanded pressure is NaN or infinite.
    #[error("commanded pressure p{channel} = {value} is not a finite number (bar)")]
    NotFinite {
        /// 1-based input index (p1..p4).
        channel: usize,
        /// The offending value.
        value: f64,
    },
    /// A parameter is out of range.
    #[error("pressure-loop parameter `{name}` = {value} is invalid: {why}")]
    InvalidParameter {
        /// Field of [`PressureParams`].
        name: &'static str,
        /// The offending value.
        value: f64,
        /// Valid range.
        why: &'static str,
    },
}

impl PressureParams {
    /// Checks all parameters.
    pub fn validate(&self) -> Result<(), PressureError> {
        let check = |name, value: f64, ok: bool, why| {
            if ok && value.is_finite() {
                Ok(())
            } else {
                Err(PressureError::InvalidParameter { name, value, why })
            }
        };
        check(
            "time_constant",
            self.time_constant,
            self.time_constant > 0.0,
            "must be > 0",
        )?;
        check("rate_limit", self.rate_limit, self.rate_limit > 0.0, "must be > 0")?;
        check(
            "max_pressure",
            self.max_pressure,
            self.max_pressure > 0.0,
            "must be > 0",
        )?;
        check(
            "sensor_noise",
            self.sensor_noise,
            self.sensor_noise >= 0.0,
            "must be >= 0",
        )?;
        check("sensor_offset", self.sensor_offset, true, "must be finite")?;
        Ok(())
    }
}

/// State of the four pressure loops.
#[derive(Clone, Debug)]
pub struct PressureController {
    params: PressureParams,
    commanded: [f64; INPUTS],
    chamber: [f64; INPUTS],
    noise: Normal<f64>,
}

impl PressureController {
    /// All chambers vented (0 bar), commands 0.
    pub fn new(params: PressureParams) -> Result<Self, PressureError> {
        params.validate()?;
        let noise = Normal::new(0.0, params.sensor_noise).map_err(|_| PressureError::InvalidParameter {
            name: "sensor_noise",
            value: params.sensor_noise,
            why: "must be >= 0",
        })?;
        Ok(Self {
            params,
            commanded: [0.0; INPUTS],
            chamber: [0.0; INPUTS],
            noise,
        })
    }

    /// The loop parameters.
    pub fn params(&self) -> &PressureParams {
        &self.params
    }

    /// Sets new setpoints in bar. Values outside `0..=max_pressure` are saturated by the valves
    /// (the stored command is the one that was sent); non-finite values are rejected and leave
    /// the previous command in place.
    pub fn command(&mut self, p: [f64; INPUTS]) -> Result<(), PressureError> {
        if let Some((i, v)) = p.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(PressureError::NotFinite {
                channel: i + 1,
                value: *v,
            });
        }
        self.commanded = p;
        Ok(())
    }

    /// The last command sent, in bar.
    pub fn commanded(&self) -> [f64; INPUTS] {
        self.commanded
    }

    /// True chamber pressures, in bar.
    pub fn chamber(&self) -> [f64; INPUTS] {
        self.chamber
    }

    /// One sensor reading of all chambers, in bar.
    pub fn measure(&self, rng: &mut impl Rng) -> [f64; INPUTS] {
        let mut out = [0.0; INPUTS];
        for (o, c) in out.iter_mut().zip(&self.chamber) {
            let noise = if self.params.sensor_noise > 0.0 {
                self.noise.sample(rng)
            } else {
                0.0
            };
            *o = c + self.params.sensor_offset + noise;
        }
        out
    }

    /// Advances the loops by `dt` seconds.
    pub fn step(&mut self, dt: f64) {
        let p = &self.params;
        // Exact discretisation of the first-order lag, then the slew limit and saturation.
        let gain = 1.0 - (-dt / p.time_constant).exp();
        let max_change = p.rate_limit * dt;
        for (c, cmd) in self.chamber.iter_mut().zip(&self.commanded) {
            let target = cmd.clamp(0.0, p.max_pressure);
            let change = ((target - *c) * gain).clamp(-max_change, max_change);
            *c = (*c + change).clamp(0.0, p.max_pressure);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_nan_and_keeps_previous_command() {
        let mut pc = PressureController::new(PressureParams::default()).unwrap();
        pc.command([0.1, 0.2, 0.3, 0.4]).unwrap();
        let err = pc.command([0.0, f64::NAN, 0.0, 0.0]).unwrap_err();
        assert!(matches!(err, PressureError::NotFinite { channel: 2, .. }));
        assert!(err.to_string().contains("p2"));
        assert_eq!(pc.commanded(), [0.1, 0.2, 0.3, 0.4]);
    }

    #[test]
    fn rejects_bad_parameters() {
        let err = PressureController::new(PressureParams {
            time_constant: 0.0,
            ..PressureParams::default()
        })
        .unwrap_err();
        assert!(err.to_string().contains("time_constant"));
    }
}
