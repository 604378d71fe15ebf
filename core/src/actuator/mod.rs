//! A model of the rig's low-level pressure controller: what measured pressure a commanded
//! pressure produces. The paper's models are trained on *measured* pressures, so a plan
//! optimised without this model asks for pressures the controller cannot follow (the
//! upswing failure, Sec. V-B). Identified from any recording with commanded and measured
//! pressures ([`identify`]), excited by a short plan within a rig's limits ([`excitation`]).
//!
//! Per channel, at each 20 ms step the command of `dead_time_steps` steps ago drives a
//! first-order lag (`time_constant`), limited to `rise_rate` / `fall_rate` bar/s, saturated
//! to `0..=max_pressure`, simulated in [`SUBSTEPS`] substeps; the sensor reads the chamber
//! plus `offset`. Commands are indexed as in recordings and plans: command `k` is the one
//! sent after frame `k` was observed, so measured frame `k` can respond to command `k - 1`
//! at the earliest and a real controller has a dead time of at least one step. The twin's
//! own controller has this form (dead time 1 step, 0.08 s, 1.5 bar/s).

pub mod drive;
pub mod excitation;
pub mod identify;
pub mod learned;

use serde::{Deserialize, Serialize};

/// Version of the actuator file format.
pub const ACTUATOR_VERSION: u32 = 1;
/// Substeps per 20 ms step of the simulated controller (2 ms each, as the twin's physics).
pub const SUBSTEPS: usize = 10;
/// Longest dead time a file may name, in steps (1 s).
pub const MAX_DEAD_TIME: usize = 50;

/// One channel's controller.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelModel {
    /// Steps (20 ms) between a command and its first effect.
    pub dead_time_steps: usize,
    /// First-order lag, s.
    pub time_constant: f64,
    /// Fastest pressure rise, bar/s.
    pub rise_rate: f64,
    /// Fastest pressure fall, bar/s.
    pub fall_rate: f64,
    /// Saturation of the chamber, bar; `None` when the recording never reached it (the
    /// rig's own limit then bounds every plan anyway).
    pub max_pressure: Option<f64>,
    /// Sensor offset, bar (measured = chamber + offset).
    pub offset: f64,
}

/// How well an identified model reproduces its recording, per channel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelFit {
    /// Root-mean-square error of the free run (the model driven by the commands alone from
    /// the first measured pressure), kPa.
    pub rmse_free_kpa: f64,
    /// Root-mean-square error one step ahead (from each measured pressure), kPa.
    pub rmse_one_step_kpa: f64,
    /// Frames fitted.
    pub frames: usize,
    /// Whether the rise rate limited the pressure anywhere in the recording. Where it did
    /// not, the recording says nothing of the valve's limit, and `rise_rate` is the fastest
    /// rise the chamber made (a lower bound of the limit, so a plan never counts on a valve
    /// faster than one seen) (default: true, as in files written before this field).
    #[serde(default = "seen")]
    pub rise_rate_reached: bool,
    /// The same for the fall rate.
    #[serde(default = "seen")]
    pub fall_rate_reached: bool,
}

fn seen() -> bool {
    true
}

/// A pressure controller model, as written to `actuator.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorModel {
    /// Format version ([`ACTUATOR_VERSION`]).
    pub version: u32,
    /// Step, s (0.02).
    pub dt: f64,
    /// One model per pressure channel (p1..p4).
    pub channels: Vec<ChannelModel>,
    /// The fit that produced it, per channel (absent for a hand-written file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<Vec<ChannelFit>>,
    /// Where it came from (the recording).
    #[serde(default)]
    pub source: String,
}

/// A bad actuator file or a recording that cannot be identified.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ActuatorError {
    /// Not JSON, or not this format.
    #[error("not an actuator file: {0}")]
    Format(String),
    /// A parameter out of range, named by its key.
    #[error("actuator `{key}` = {value}: {why}")]
    Parameter {
        /// The key, e.g. `channels[2].time_constant`.
        key: String,
        /// Its value as written.
        value: String,
        /// What it must be.
        why: String,
    },
    /// The recording cannot be identified (what is missing is named).
    #[error("cannot identify the pressure controller: {0}")]
    Recording(String),
}

fn bad(key: String, value: impl ToString, why: &str) -> ActuatorError {
    ActuatorError::Parameter {
        key,
        value: value.to_string(),
        why: why.into(),
    }
}

impl ChannelModel {
    /// The identity: the measured pressure of frame `k` is command `k` (dead time 0, not a
    /// physical controller, whose dead time is at least one step): a plan through it is
    /// the plan without an actuator model.
    pub fn ideal() -> Self {
        Self {
            dead_time_steps: 0,
            time_constant: 1e-6,
            // Fast enough never to limit a plan (at most 0.9 bar per 2 ms substep needs 450
            // bar/s), small enough that the smooth limit's offset (1e-10 of it) is nothing.
            rise_rate: 1e3,
            fall_rate: 1e3,
            max_pressure: None,
            offset: 0.0,
        }
    }

    /// Checks every parameter; `at` is the channel's key prefix.
    fn validate(&self, at: &str) -> Result<(), ActuatorError> {
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(format!("{at}.{name}"), v, "must be a finite number > 0"))
            }
        };
        positive("time_constant", self.time_constant)?;
        positive("rise_rate", self.rise_rate)?;
        positive("fall_rate", self.fall_rate)?;
        if let Some(m) = self.max_pressure {
            positive("max_pressure", m)?;
        }
        if !self.offset.is_finite() || self.offset.abs() > 0.5 {
            return Err(bad(
                format!("{at}.offset"),
                self.offset,
                "must be a finite sensor offset within ±0.5 bar",
            ));
        }
        if self.dead_time_steps > MAX_DEAD_TIME {
            return Err(bad(
                format!("{at}.dead_time_steps"),
                self.dead_time_steps,
                "must be at most 50 steps (1 s)",
            ));
        }
        Ok(())
    }

    /// The chamber pressure after one step of `dt` from `chamber` under `command` (bar).
    pub fn step(&self, chamber: f64, command: f64, dt: f64) -> f64 {
        let h = dt / SUBSTEPS as f64;
        let gain = 1.0 - (-h / self.time_constant).exp();
        let (up, down) = (self.rise_rate * h, self.fall_rate * h);
        let max = self.max_pressure.unwrap_or(f64::INFINITY);
        let target = command.clamp(0.0, max);
        let mut c = chamber;
        for _ in 0..SUBSTEPS {
            c = (c + ((target - c) * gain).clamp(-down, up)).clamp(0.0, max);
        }
        c
    }

    /// The measured pressures of a free run: `measured[k]` driven by `commanded[k - d]`
    /// (commands indexed as in recordings: command `k` sent after frame `k`), starting from
    /// the chamber pressure `chamber0`. Commands before the first one are taken equal to it.
    pub fn simulate(&self, commanded: &[f64], chamber0: f64, dt: f64) -> Vec<f64> {
        let mut c = chamber0;
        let d = self.dead_time_steps;
        (0..commanded.len())
            .map(|k| {
                let u = commanded[k.saturating_sub(d)];
                c = self.step(c, u, dt);
                c + self.offset
            })
            .collect()
    }
}

impl ActuatorModel {
    /// [`ChannelModel::ideal`] for `channels` channels.
    pub fn ideal(channels: usize, dt: f64) -> Self {
        Self {
            version: ACTUATOR_VERSION,
            dt,
            channels: vec![ChannelModel::ideal(); channels],
            fit: None,
            source: "ideal".into(),
        }
    }

    /// A parameter's mean over the channels (e.g. `|c| c.time_constant`), for saying what a
    /// model is in one number; 0 for a model of no channels.
    pub fn mean(&self, parameter: impl Fn(&ChannelModel) -> f64) -> f64 {
        self.channels.iter().map(parameter).sum::<f64>() / self.channels.len().max(1) as f64
    }

    /// Reads an actuator file, checking every key; `channels` is the rig's channel count.
    pub fn from_json(text: &str, channels: usize) -> Result<Self, ActuatorError> {
        let m: Self = serde_json::from_str(text).map_err(|e| ActuatorError::Format(e.to_string()))?;
        m.validate(channels)?;
        Ok(m)
    }

    /// The file's text.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Checks the version, the channel count and every channel's parameters.
    pub fn validate(&self, channels: usize) -> Result<(), ActuatorError> {
        if self.version != ACTUATOR_VERSION {
            return Err(bad(
                "version".into(),
                self.version,
                &format!("this program reads version {ACTUATOR_VERSION}"),
            ));
        }
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(bad("dt".into(), self.dt, "must be the step in s (0.02)"));
        }
        if self.channels.len() != channels {
            return Err(bad(
                "channels".into(),
                format!("{} channels", self.channels.len()),
                &format!("the rig has {channels} pressure channels"),
            ));
        }
        for (i, c) in self.channels.iter().enumerate() {
            c.validate(&format!("channels[{i}]"))?;
        }
        Ok(())
    }
}
