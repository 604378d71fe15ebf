//! The physics twin of the lab: a two-segment pneumatic soft continuum robot hanging under
//! gravity, its slow pressure controller and its fixed camera.
//!
//! There is no robot here; the twin is the lab. Recordings made on it use the authors' file
//! layout, the bridge drives it through the same serial protocol as the real rig, and plans
//! are executed on it open-loop.
//!
//! ```
//! use scr_core::twin::{Twin, TwinConfig};
//! let mut twin = Twin::new(TwinConfig::default(), 7).unwrap();
//! twin.command([0.0, 0.6, 0.0, 0.0]).unwrap(); // bend segment 1
//! for _ in 0..50 { twin.advance(); }            // one second at 50 Hz
//! let obs = twin.observe();
//! assert_eq!(obs.image.len(), 32 * 32);
//! assert!(obs.tip[0].abs() > 0.01);             // the tip moved sideways
//! ```

pub mod camera;
pub mod excitation;
pub mod pressure;
pub mod recorder;
pub mod rod;

pub use camera::{Camera, CameraError, CameraParams};
pub use pressure::{INPUTS, PressureController, PressureError, PressureParams};
pub use rod::{Rod, RodError, RodParams};

use rand::SeedableRng;
/// The twin's noise generator: fast and value-stable across platforms and versions.
type NoiseRng = rand_pcg::Pcg64Mcg;

/// Output frame interval of the twin (50 Hz), in s.
pub const FRAME_DT: f64 = 0.02;

/// Everything that defines a twin. As a file (TOML, `--twin-config` wherever the twin runs):
/// sections `[rod]`, `[pressure]`, `[camera]` with their field names and `substep`; a partial
/// file overrides only what it names (`static/twin/default.toml` lists every key).
///
/// ```
/// use scr_core::twin::TwinConfig;
/// let slow = TwinConfig::from_toml("[pressure]\ntime_constant = 0.16\nrate_limit = 0.75\n").unwrap();
/// assert_eq!(slow.pressure.time_constant, 0.16);
/// assert_eq!(slow.rod, TwinConfig::default().rod);
/// assert!(TwinConfig::from_toml("[pressure]\ntime_constant = -1\n").unwrap_err().to_string().contains("time_constant"));
/// ```
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TwinConfig {
    /// Geometry, mass, stiffness and actuation of the rod.
    pub rod: RodParams,
    /// The pressure loops.
    pub pressure: PressureParams,
    /// The camera and scene.
    pub camera: CameraParams,
    /// Internal integration step, in s (at most 2 ms; must divide the frame interval) (default: 0.002).
    pub substep: f64,
}

impl TwinConfig {
    /// A twin variant from a TOML file's text: unknown keys and out-of-range values are errors
    /// naming the key.
    pub fn from_toml(text: &str) -> Result<Self, TwinError> {
        let config: Self =
            toml::from_str(text).map_err(|e| TwinError::Config(e.message().to_owned() + &location(text, e.span())))?;
        Twin::new(config.clone(), 0)?;
        Ok(config)
    }
}

/// ` (line N)` of a byte span, for config errors.
fn location(text: &str, span: Option<std::ops::Range<usize>>) -> String {
    span.map(|s| format!(" (line {})", text[..s.start.min(text.len())].matches('\n').count() + 1))
        .unwrap_or_default()
}

impl Default for TwinConfig {
    fn default() -> Self {
        Self {
            rod: RodParams::default(),
            pressure: PressureParams::default(),
            camera: CameraParams::default(),
            substep: 0.002,
        }
    }
}

/// Why a twin could not be built or driven.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TwinError {
    /// Bad rod parameter.
    #[error(transparent)]
    Rod(#[from] RodError),
    /// Bad pressure-loop parameter or command.
    #[error(transparent)]
    Pressure(#[from] PressureError),
    /// Bad camera parameter.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// A twin-config file that does not parse (unknown key, wrong type).
    #[error("twin config: {0}")]
    Config(String),
    /// Bad integration step.
    #[error("twin substep {0} s is invalid: must be in (0, 0.002] and divide 0.02 s")]
    Substep(f64),
    /// Bad recording duration.
    #[error("recording duration {0} min is invalid: must be a finite number > 0 (and at least 2 frames)")]
    Duration(f64),
    /// Commands to replay that cannot be filmed (too few, a time base of another length,
    /// non-finite values).
    #[error("replay: {0}")]
    Replay(String),
}

/// One 50 Hz sample of the twin: what the rig measures, what the camera sees and the ground
/// truth.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Observation {
    /// Simulated time, in s.
    pub time: f64,
    /// Commanded pressures p1..p4, in bar.
    pub commanded: [f64; INPUTS],
    /// Measured pressures p1..p4 (sensor, with noise), in bar.
    pub measured: [f64; INPUTS],
    /// Camera frame, `resolution x resolution` uint8, row 0 at the top (the base).
    pub image: Vec<u8>,
    /// Ground-truth backbone from base to tip, world metres (`x` right, `y` down).
    pub backbone: Vec<[f64; 2]>,
    /// Ground-truth tip position, world metres.
    pub tip: [f64; 2],
}

/// The simulated lab rig.
#[derive(Clone, Debug)]
pub struct Twin {
    config: TwinConfig,
    rod: Rod,
    valves: PressureController,
    camera: Camera,
    rng: NoiseRng,
    substeps: usize,
    frame: u64,
    render_buf: Vec<f32>,
}

impl Twin {
    /// A twin at rest (vented, hanging straight). `seed` fixes all sensor noise.
    pub fn new(config: TwinConfig, seed: u64) -> Result<Self, TwinError> {
        let ratio = FRAME_DT / config.substep;
        if !(config.substep > 0.0 && config.substep <= 0.002 + 1e-12) || (ratio - ratio.round()).abs() > 1e-9 {
            return Err(TwinError::Substep(config.substep));
        }
        Ok(Self {
            rod: Rod::new(config.rod.clone())?,
            valves: PressureController::new(config.pressure.clone())?,
            camera: Camera::new(config.camera.clone())?,
            rng: NoiseRng::seed_from_u64(seed),
            substeps: ratio.round() as usize,
            frame: 0,
            render_buf: Vec::new(),
            config,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TwinConfig {
        &self.config
    }

    /// Simulated time in s.
    pub fn time(&self) -> f64 {
        self.frame as f64 * FRAME_DT
    }

    /// Sends pressure setpoints p1..p4 in bar to the controller (held until the next command).
    /// Values outside the valves' range are saturated; non-finite values are an error.
    pub fn command(&mut self, p: [f64; INPUTS]) -> Result<(), TwinError> {
        Ok(self.valves.command(p)?)
    }

    /// Advances one 20 ms frame.
    pub fn advance(&mut self) {
        let h = self.config.substep;
        for _ in 0..self.substeps {
            self.valves.step(h);
            self.rod.set_pressures(self.valves.chamber());
            self.rod.step(h);
        }
        self.frame += 1;
    }

    /// Samples the sensors and the camera now.
    pub fn observe(&mut self) -> Observation {
        let mut obs = Observation::default();
        self.observe_into(&mut obs);
        obs
    }

    /// Like [`Twin::observe`] but reuses the buffers of `obs`.
    pub fn observe_into(&mut self, obs: &mut Observation) {
        obs.time = self.time();
        obs.commanded = self.valves.commanded();
        obs.measured = self.valves.measure(&mut self.rng);
        self.rod.backbone_into(&mut obs.backbone);
        obs.tip = *obs.backbone.last().unwrap_or(&[0.0, 0.0]);
        let ring = self.rod.junction_arc_length();
        self.camera
            .render(&obs.backbone, ring, &mut self.rng, &mut self.render_buf, &mut obs.image);
    }

    /// Reads the pressure sensors only (no rendering), in bar.
    pub fn measure(&mut self) -> [f64; INPUTS] {
        self.valves.measure(&mut self.rng)
    }

    /// Renders the current state with another camera (e.g. a larger one for display),
    /// without noise, as brightness in `[0, 1]`.
    pub fn render_with(&self, camera: &mut Camera) -> Vec<f32> {
        let mut out = Vec::new();
        camera.render_f32(&self.rod.backbone(), self.rod.junction_arc_length(), &mut out);
        out
    }

    /// The rod (ground-truth mechanics).
    pub fn rod(&self) -> &Rod {
        &self.rod
    }

    /// Mutable access to the rod, e.g. to set an initial state or a tip load in experiments.
    pub fn rod_mut(&mut self) -> &mut Rod {
        &mut self.rod
    }

    /// The pressure controller.
    pub fn valves(&self) -> &PressureController {
        &self.valves
    }

    /// The camera that renders the frames.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }
}
