//! Rig drivers behind one trait: the physics twin in-process ([`twin::TwinRig`]) and the
//! serial pressure controller ([`serial::SerialRig`], also used with the rig emulator behind
//! a pseudo-terminal), a rig made from a model ([`model::ModelRig`]: a learned model of a
//! robot, not the robot), any of them with a separate camera ([`camera::CameraRig`]).
//!
//! The streaming thread owns the rig and calls [`Rig::tick`] once per deadline of the rig's
//! step ([`RigInfo::dt`]: 20 ms on the twin): the setpoint goes out and the newest
//! measurement comes back.

pub mod camera;
pub mod model;
pub mod serial;
pub mod twin;

/// The twin's and the serial rig's step, s (50 Hz).
pub const DEFAULT_DT: f64 = 0.02;

/// The largest setpoint change per step a rig is rated for unless it says otherwise, bar
/// (5 bar/s at 50 Hz: the authors' excitations change by far less).
pub const DEFAULT_MAX_STEP_CHANGE: f64 = 0.1;

/// Steps a rig takes from full scale to rest after a loss unless it says otherwise: 4 x 20 ms,
/// so the setpoints are at rest within 100 ms of losing the controller from any pressure.
pub const LOSS_RAMP_STEPS: usize = 4;

/// What a rig says about itself.
#[derive(Clone, Debug, PartialEq)]
pub struct RigInfo {
    /// `twin`, `serial` or `emulator`.
    pub kind: String,
    /// Firmware version (from the handshake).
    pub firmware: String,
    /// Pressure channels.
    pub channels: usize,
    /// Valve limit per channel, bar.
    pub max_pressure: f64,
    /// The camera, if the rig has one (`None` for the serial rig without `--camera`).
    pub camera: Option<String>,
    /// The shape of the camera's frames (`None` without a camera).
    pub frame: Option<scr_core::data::FrameShape>,
    /// The step, s: the stream's period and every plan's `dt`.
    pub dt: f64,
    /// The largest setpoint change per step the rig is rated for, bar: the bridge's
    /// `--max-step-change` may lower it, never raise it (default: [`DEFAULT_MAX_STEP_CHANGE`]).
    pub max_step_change: f64,
    /// How far the setpoints may fall per step when the bridge loses the run's controller,
    /// bar: the rig's hardware-safe venting rate (default: `max_pressure /`
    /// [`LOSS_RAMP_STEPS`], full scale to rest in 80 ms at 50 Hz).
    pub max_fall_step: f64,
}

impl RigInfo {
    /// A rig's description with the default rate limits ([`DEFAULT_MAX_STEP_CHANGE`], and
    /// full scale to rest in [`LOSS_RAMP_STEPS`] steps after a loss).
    pub fn new(kind: &str, firmware: String, channels: usize, max_pressure: f64, dt: f64) -> Self {
        Self {
            kind: kind.into(),
            firmware,
            channels,
            max_pressure,
            camera: None,
            frame: None,
            dt,
            max_step_change: DEFAULT_MAX_STEP_CHANGE,
            max_fall_step: max_pressure / LOSS_RAMP_STEPS as f64,
        }
    }
}

/// One tick's measurement.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sample {
    /// Measured chamber pressures, bar.
    pub measured: Vec<f64>,
    /// The camera frame (uint8, [`RigInfo::frame`]'s shape): the rig's own, or a separate
    /// camera's.
    pub frame: Option<Vec<u8>>,
    /// When `frame` was captured (the rig's own frames: when it was taken).
    pub frame_stamp: Option<std::time::Instant>,
    /// Why a rig that has a camera has no frame this step.
    pub camera_error: Option<crate::camera::CameraError>,
    /// The true tip position `(x right, y down)`, m: only the twin knows it (recorded as
    /// `tip_xy`, so an evaluation can score tip errors).
    pub tip: Option<[f64; 2]>,
}

/// A rig failure.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum RigError {
    /// The device is gone or does not answer.
    #[error("rig lost: {0}")]
    Lost(String),
    /// The device answered something unexpected.
    #[error("rig protocol: {0}")]
    Protocol(String),
    /// A setpoint was refused before it was sent.
    #[error("setpoint refused: {0}")]
    Refused(String),
}

/// A pressure rig driven at its step ([`RigInfo::dt`]).
pub trait Rig: Send {
    /// Description (after the handshake).
    fn info(&self) -> RigInfo;
    /// Sends `setpoint` (bar, one per channel) and returns the current measurement.
    fn tick(&mut self, setpoint: &[f64]) -> Result<Sample, RigError>;
    /// Vents every chamber now.
    fn vent(&mut self) -> Result<(), RigError>;
    /// The current measurement without commanding anything (the first recorded frame).
    fn observe(&mut self) -> Result<Sample, RigError>;
    /// Vents and waits until the robot is at rest, before a run that starts from rest
    /// (the default; `execute` with `"start":"current"` skips it). The default only vents.
    fn settle(&mut self) -> Result<(), RigError> {
        self.vent()
    }
    /// Checks, while idle, that the rig still answers, so a lost device is reported before
    /// the next run is accepted, not at its first step. The default has nothing to check (an
    /// in-process rig cannot be unplugged); the serial rig pings.
    fn check(&mut self) -> Result<(), RigError> {
        Ok(())
    }
}

/// Checks a setpoint against the rig before it is sent: one finite value per channel in
/// `0..=max`. The last line of defence; plans are validated before streaming.
pub fn check_setpoint(info: &RigInfo, setpoint: &[f64]) -> Result<(), RigError> {
    if setpoint.len() != info.channels {
        return Err(RigError::Refused(format!(
            "{} values for {} channels",
            setpoint.len(),
            info.channels
        )));
    }
    if let Some((i, p)) = setpoint
        .iter()
        .enumerate()
        .find(|(_, p)| !(p.is_finite() && **p >= 0.0 && **p <= info.max_pressure))
    {
        return Err(RigError::Refused(format!(
            "channel {i}: {p} bar is outside 0..={} bar",
            info.max_pressure
        )));
    }
    Ok(())
}
