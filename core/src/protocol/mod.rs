//! The WebSocket protocol between the browser app and the bridge: versioned JSON messages,
//! one per WebSocket text frame. The wire format lives here; what the bridge does with a
//! message lives in the server.
//!
//! Every message carries `"v": 1` and a `"type"`. Client to bridge:
//!
//! ```json
//! {"v":1,"type":"hello","token":"3f9c...","role":"control"}
//! {"v":1,"type":"upload_plan","plan_id":"p1","dt":0.02,"pressures":[[0.001,0.2,0.0,0.1],[0.001,0.21,0.0,0.1]]}
//! {"v":1,"type":"validate","plan_id":"p1"}
//! {"v":1,"type":"execute","plan_id":"p1"}
//! {"v":1,"type":"execute","plan_id":"p1","start":"current"}
//! {"v":1,"type":"amend","plan_id":"p1","from_step":120,"pressures":[[0.001,0.31,0.0,0.1],[0.001,0.3,0.0,0.1]]}
//! {"v":1,"type":"abort"}
//! {"v":1,"type":"vent"}
//! {"v":1,"type":"heartbeat","seq":17}
//! ```
//!
//! Bridge to client:
//!
//! ```json
//! {"v":1,"type":"welcome","role":"control","rig":{"kind":"twin","firmware":"twin-1","state":"idle"},"limits":{"max_pressure":[0.9,0.9,0.9,0.9],"max_step_change":0.05,"max_steps":30000,"dt":0.02},"frame":{"channels":1,"height":32,"width":32}}
//! {"v":1,"type":"rig_status","rig":{"kind":"twin","firmware":"twin-1","state":"streaming"}}
//! {"v":1,"type":"validation","plan_id":"p1","ok":false,"violations":[{"step":3,"channel":2,"code":"above_max","message":"1.2 bar > 0.9 bar"}]}
//! {"v":1,"type":"telemetry","t":1.24,"step":62,"commanded":[0.1,0.2,0.0,0.1],"measured":[0.09,0.19,0.0,0.1]}
//! {"v":1,"type":"ramp","t":1.26,"step":63,"commanded":[0.075,0.15,0.0,0.075],"measured":[0.09,0.19,0.0,0.1],"reason":"controlling client lost"}
//! ```
//!
//! After a run that stopped early, or ended more than one step's change from rest, the bridge
//! ramps to rest before it vents: each setpoint of that ramp goes to every client as `ramp`
//! (its steps numbered on from the run's), then `completed` follows.
//!
//! A bridge started with each model's speed against the rig (`--model-speeds`) sends them in
//! `welcome`, with the digest of the model file each was fitted for where the fit names it; one started with the rig's controller model (`--actuator`) sends it there too,
//! as `"actuator"`, the `actuator.json` that `scr identify-actuator` writes:
//!
//! ```json
//! {"v":1,"type":"welcome","role":"control","rig":{"kind":"twin","firmware":"twin-1","state":"idle"},"limits":{"max_pressure":[0.9,0.9,0.9,0.9],"max_step_change":0.05,"max_steps":30000,"dt":0.02},"model_speeds":{"koopman_abcd":0.968,"von":0.942},"model_speed_digests":{"von":"1011563 bytes, crc32 ce5d79ff"}}
//! ```
//!
//! A message is refused (with a stable `code`, the connection kept) when it is not JSON,
//! repeats a key, names a field its type does not have, or lacks `"v": 1`; a message over
//! [`MAX_MESSAGE_BYTES`] (256 KiB from a client not in control: only the controller sends
//! plans) is refused as `too_large` and the connection closed. Only the
//! controlling client may upload, validate, execute and amend; any authenticated client may
//! `abort` and `vent` (an emergency stop from a second window). Plans are checked once on
//! upload and live as long as the session that uploaded them (at most 8, the oldest
//! forgotten first); a re-upload under the same id replaces the plan, also when it is
//! rejected, and an `upload_plan` that is refused before it is read (a value that is no
//! number, an unknown or missing field, another `v`) forgets the plan it names
//! ([`refused_upload`]). A run starts from rest
//! (the rig waits, vented, until the robot has settled) unless `execute` says
//! `"start":"current"`.
//!
//! With a camera (the twin's, or `scr-bridge --camera` on any rig: the rig status names it
//! in `"camera"`), telemetry also carries `"frame"`: the camera image, uint8 values in the
//! shape `welcome` gives as `"frame"` (e.g. `{"channels":3,"height":32,"width":32}`, C-order,
//! row 0 at the robot's base; without it, gray 32 x 32). The stream's period is the rig's step,
//! `welcome`'s `limits.dt` (the twin: 0.02 s; a model rig: its model's). A camera that fails mid-run leaves the
//! run going, open loop, with no `"frame"` from then on; `completed` says from which step
//! (`"camera_lost"`). Recordings of executed plans are listed
//! at `GET /recordings` (`{"recordings":[id,...]}`) and downloaded at
//! `GET /recordings/<id>.npz`. The WebSocket is `ws://<host>/ws?token=<token>`: the Origin
//! (if sent) must be the bridge's own or allowlisted, and the token right, before the upgrade.
//!
//! ```json
//! {"v":1,"type":"amended","plan_id":"p1","from_step":120,"steps":122,"next_step":117}
//! {"v":1,"type":"completed","plan_id":"p1","recording_id":"1797000000-0-p1","steps":200,"aborted":false,"timing":{"p50_ms":0.002,"p99_ms":1.1,"max_ms":3.9}}
//! {"v":1,"type":"completed","plan_id":"p2","recording_id":"1797000060-1-p2","steps":31,"aborted":true,"reason":"controlling client lost"}
//! {"v":1,"type":"completed","plan_id":"p3","recording_id":"1797000120-2-p3","steps":500,"aborted":false,"camera_lost":{"step":212,"code":"camera_lost","message":"camera lost: no frame for 512ms"}}
//! {"v":1,"type":"completed","plan_id":"p4","recording_id":"","steps":80,"aborted":false,"recording_error":"cannot write recordings/1797000180-3-p4.npz: No space left on device (os error 28)"}
//! {"v":1,"type":"error","code":"bad_token","message":"the access token is wrong"}
//! ```

use serde::{Deserialize, Serialize};

mod decode;
pub use decode::{MAX_WIRE_CHANNELS, MAX_WIRE_STEPS, MAX_WIRE_TEXT, decode_client};

/// Version of the WebSocket protocol (`v` in every message).
pub const PROTOCOL_VERSION: u32 = 1;
/// Largest accepted message, in bytes (a 10-minute plan is about 1 MB of JSON).
pub const MAX_MESSAGE_BYTES: usize = 4 << 20;

/// What a client wants to be.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// May upload, execute, abort and vent (one client at a time).
    Control,
    /// Receives status and telemetry only.
    Observe,
}

/// Client to bridge.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ClientMessage {
    /// Authenticate and pick a role; must be first.
    Hello {
        /// The per-start access token the bridge printed.
        token: String,
        /// Requested role.
        role: Role,
    },
    /// Store a plan under an id (replaces an earlier one with the same id).
    UploadPlan {
        /// Client-chosen id (1-64 characters of `[A-Za-z0-9_.-]`).
        plan_id: String,
        /// Step in seconds; must equal the rig's (`welcome`'s `limits.dt`).
        dt: f64,
        /// Pressures per step, bar, one row per step, one value per channel.
        pressures: Vec<Vec<f64>>,
        /// What its run is scored against (the plan's model, its file digest, the scoring
        /// rule, the evaluation pairs and the target images): the bridge writes it into the
        /// run's recording, so that `scr score` gives the page's number from the file.
        /// Optional; checked against the rig's frames when given.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        scoring: Option<Box<crate::data::PlanScoring>>,
    },
    /// Check a stored plan against the rig's limits.
    Validate {
        /// The id of an uploaded plan.
        plan_id: String,
    },
    /// Stream a stored, valid plan at the rig's rate (controller only).
    Execute {
        /// The id of an uploaded plan.
        plan_id: String,
        /// Where the run starts: from rest (the default: the rig waits until the robot has
        /// settled, vented) or from wherever the last run left it.
        #[serde(default, skip_serializing_if = "RunStart::is_rest")]
        start: RunStart,
    },
    /// Stop streaming, ramp to rest and vent. Any authenticated client may stop the rig
    /// (an emergency stop from a second window); only the controller can start it.
    /// An empty struct variant, not a unit one, so that unknown fields are refused.
    Abort {},
    /// Vent all chambers now (any authenticated client; while streaming it is an abort).
    Vent {},
    /// Replace the running plan's setpoints from step `from_step` on (closed-loop
    /// re-planning; controller only). Checked like a plan, the first new setpoint against the
    /// running plan's step `from_step - 1`; applied between two steps, or refused with
    /// `amend_late` when `from_step` is already due or past (the running plan untouched).
    Amend {
        /// The running plan's id.
        plan_id: String,
        /// The first step replaced (0-based, in the running plan's steps).
        from_step: usize,
        /// New setpoints from `from_step` on, bar, one row per step (the plan's new tail).
        pressures: Vec<Vec<f64>>,
    },
    /// Liveness; the bridge vents if a controlling client's heartbeats stop. The bridge also
    /// pings the controller's socket (WebSocket pings, every 250 ms): a client must keep
    /// reading it (browsers answer pings themselves), or its run stops as if it had left.
    Heartbeat {
        /// Sequence number (echoed in logs only).
        seq: u64,
    },
}

/// Where an executed plan starts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunStart {
    /// From rest: vented and settled (the robot hangs still), as the paper's runs start.
    #[default]
    Rest,
    /// From the current state (e.g. a run continuing a previous one).
    Current,
}

impl RunStart {
    /// Whether this is the default, [`RunStart::Rest`] (not written on the wire).
    pub fn is_rest(&self) -> bool {
        *self == RunStart::Rest
    }
}

/// The rig's limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Limits {
    /// Per-channel maximum pressure, bar.
    pub max_pressure: Vec<f64>,
    /// Largest change of a channel between consecutive steps, bar.
    pub max_step_change: f64,
    /// Longest plan, in steps.
    pub max_steps: usize,
    /// Step, seconds.
    pub dt: f64,
}

/// What the rig is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RigState {
    /// Connected, vented, waiting.
    Idle,
    /// Streaming a plan.
    Streaming,
    /// Ramping to rest and venting.
    Venting,
    /// The rig (serial device) is gone.
    Disconnected,
}

/// Rig description and state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RigStatus {
    /// `twin`, `serial` or `emulator`.
    pub kind: String,
    /// Firmware version from the handshake.
    pub firmware: String,
    /// Idle, running a plan, or disconnected.
    pub state: RigState,
    /// The camera, if the rig has one (e.g. `v4l2 /dev/video0 YUYV 640x480`).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub camera: Option<String>,
}

/// The first step of a run without a camera frame, and why.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CameraLoss {
    /// The first step whose telemetry (and recording frame) has no camera frame.
    pub step: usize,
    /// Stable code: `camera_lost`, `camera_format`, `camera_size`.
    pub code: String,
    /// Human-readable detail.
    pub message: String,
}

/// One limit violation of a plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Violation {
    /// Step index (0-based), if the violation is at a step.
    pub step: Option<usize>,
    /// Channel index (0-based), if it concerns one channel.
    pub channel: Option<usize>,
    /// Stable code.
    pub code: ViolationCode,
    /// Human-readable detail.
    pub message: String,
}

/// Stable codes of plan violations.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ViolationCode {
    /// NaN or infinite.
    NotFinite,
    /// Below 0 bar.
    Negative,
    /// Above the channel's maximum.
    AboveMax,
    /// Change from the previous step (or from rest) too large.
    StepTooLarge,
    /// A row without one value per channel.
    WrongChannels,
    /// Too many steps.
    TooLong,
    /// No steps.
    Empty,
    /// `dt` is not the rig's.
    WrongDt,
}

/// Stable error codes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// Not JSON, or not a known message.
    BadMessage,
    /// Larger than [`MAX_MESSAGE_BYTES`].
    TooLarge,
    /// Wrong or missing protocol version.
    BadVersion,
    /// `hello` missing or the token is wrong.
    BadToken,
    /// Another client is in control.
    NotController,
    /// No plan with that id.
    UnknownPlan,
    /// The plan violates the rig's limits.
    PlanRejected,
    /// A plan is already streaming.
    Busy,
    /// The rig failed or disappeared.
    RigFailure,
    /// An `amend` arrived when its first step was already due or past.
    AmendLate,
}

/// Error of the setpoint send times against the 50 Hz schedule (absolute deadlines).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// Median lateness, ms.
    pub p50_ms: f64,
    /// 99th percentile lateness, ms.
    pub p99_ms: f64,
    /// Largest lateness, ms.
    pub max_ms: f64,
}

/// Bridge to client.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    /// Reply to `hello`.
    Welcome {
        /// Granted role.
        role: Role,
        /// What the rig is and does (boxed, with its camera's name, to keep every message
        /// small).
        rig: Box<RigStatus>,
        /// What the bridge accepts from this rig (its `dt` is the rig's step: the stream's
        /// period and every plan's `dt`).
        limits: Limits,
        /// The shape of the rig's camera frames, where it has a camera (telemetry's `frame`
        /// has `channels * height * width` values, C-order). Absent from older bridges: gray
        /// 32x32.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        frame: Option<crate::data::FrameShape>,
        /// The rig's pressure controller model, when the bridge was started with one
        /// (`scr-bridge --actuator actuator.json`): clients plan through it. Boxed: it is
        /// the largest part of any message, and most bridges have none.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        actuator: Option<Box<crate::actuator::ActuatorModel>>,
        /// Each model's speed against this rig, by model name (`scr-bridge --model-speeds
        /// speeds.json`, fitted by `scr fit-speed` on the rig's recordings): clients that
        /// plan through the controller plan the model at this speed. Empty: none given.
        #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
        model_speeds: std::collections::BTreeMap<String, f64>,
        /// For the speeds in `model_speeds` whose fit names its model file: that file's
        /// digest ([`crate::model::file::digest`]), by model name. A speed belongs to those
        /// weights: a client planning a model of that name from another file (one the user
        /// loaded, a retrained one) plans it at its own speed. Empty: none given.
        #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
        model_speed_digests: std::collections::BTreeMap<String, String>,
    },
    /// The rig changed state.
    RigStatus {
        /// What the rig is and does now.
        rig: RigStatus,
    },
    /// Result of `validate` (and of a rejected `execute`).
    Validation {
        /// The id the plan was uploaded under.
        plan_id: String,
        /// No violations.
        ok: bool,
        /// Every violation.
        violations: Vec<Violation>,
    },
    /// One sample while streaming.
    Telemetry {
        /// Seconds since the start of the plan.
        t: f64,
        /// Step index.
        step: usize,
        /// Commanded pressures, bar.
        commanded: Vec<f64>,
        /// Measured pressures, bar.
        measured: Vec<f64>,
        /// The camera frame (uint8, C-order, of `welcome`'s `frame` shape), where the rig has
        /// a camera.
        #[serde(skip_serializing_if = "Option::is_none", default)]
        frame: Option<Vec<u8>>,
    },
    /// A setpoint of the ramp to rest after a run, as the rig got it.
    Ramp {
        /// Seconds since the start of the plan.
        t: f64,
        /// Step index, numbered on from the run's last step.
        step: usize,
        /// Commanded pressures, bar.
        commanded: Vec<f64>,
        /// Measured pressures, bar.
        measured: Vec<f64>,
        /// Why the run ramps: why it stopped, or `plan ended away from rest`.
        reason: String,
    },
    /// A plan finished (or was aborted); its recording is stored.
    Completed {
        /// The id the plan was uploaded under.
        plan_id: String,
        /// Recording id (download at `/recordings/<id>.npz`).
        recording_id: String,
        /// Steps streamed.
        steps: usize,
        /// Whether it stopped early.
        aborted: bool,
        /// Why it stopped early (abort, client lost, heartbeat missed, rig lost, shutdown).
        #[serde(skip_serializing_if = "Option::is_none", default)]
        reason: Option<String>,
        /// How closely the 50 Hz schedule was kept.
        #[serde(skip_serializing_if = "Option::is_none", default)]
        timing: Option<Box<Timing>>,
        /// The camera failed during the run: the run went on open loop from this step.
        /// (Boxed, like `timing`, to keep every message small.)
        #[serde(skip_serializing_if = "Option::is_none", default)]
        camera_lost: Option<Box<CameraLoss>>,
        /// Why the recording could not be saved (then `recording_id` is empty; what was
        /// streamed may survive in the run's write-ahead file, `<id>.npz.partial`).
        #[serde(skip_serializing_if = "Option::is_none", default)]
        recording_error: Option<String>,
    },
    /// An `amend` took effect: the running plan now has `steps` steps.
    Amended {
        /// The id the plan was uploaded under.
        plan_id: String,
        /// The first replaced step.
        from_step: usize,
        /// The plan's length after the amendment.
        steps: usize,
        /// The step the stream was to send next when the amendment took effect:
        /// `from_step - next_step` is how many steps early it came (at least 1), so a
        /// controller can size its lead to its latency (absent from older bridges).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        next_step: Option<usize>,
    },
    /// Something was refused.
    Error {
        /// Stable code.
        code: ErrorCode,
        /// Human-readable explanation, naming the field or limit.
        message: String,
    },
}

#[derive(Serialize, Deserialize)]
struct Envelope<T> {
    v: u32,
    #[serde(flatten)]
    body: T,
}

/// Why a client message was refused.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[error("{message}")]
pub struct DecodeError {
    /// Stable code.
    pub code: ErrorCode,
    /// Detail naming what was wrong.
    pub message: String,
}

/// What a refused client message would have uploaded: `None` when it was no `upload_plan`;
/// `Some(Some(id))` an upload of plan `id`; `Some(None)` an upload whose id cannot be read.
/// A bridge forgets the plan an upload it refused names (all of the session's where it names
/// none it can read), so that a refused re-upload never leaves the older plan to be executed
/// under that id. Reads only `type` and `plan_id`: every other value is skipped unbuilt, so a
/// large or malformed `pressures` costs no memory here.
pub fn refused_upload(text: &str) -> Option<Option<String>> {
    #[derive(Deserialize)]
    struct Head {
        #[serde(rename = "type")]
        kind: Option<String>,
        plan_id: Option<String>,
    }
    match serde_json::from_str::<Head>(text) {
        Ok(h) if h.kind.as_deref() == Some("upload_plan") => Some(h.plan_id),
        Ok(_) => None,
        // Not readable even leniently (a duplicate `plan_id`, an id that is no string, broken
        // JSON): an upload if it says so anywhere, the safe side.
        Err(_) => text.contains("upload_plan").then_some(None),
    }
}

/// Serialises a bridge message with its version.
pub fn encode_server(msg: &ServerMessage) -> String {
    serde_json::to_string(&Envelope {
        v: PROTOCOL_VERSION,
        body: msg,
    })
    .unwrap_or_default()
}

/// Parses one bridge message (for clients: the browser app and tests), checking the version.
pub fn decode_server(text: &str) -> Result<ServerMessage, DecodeError> {
    let value: serde_json::Value = serde_json::from_str(text).map_err(|e| DecodeError {
        code: ErrorCode::BadMessage,
        message: format!("the bridge sent something that is not JSON: {e}"),
    })?;
    match value.get("v").and_then(|v| v.as_u64()) {
        Some(v) if v == PROTOCOL_VERSION as u64 => {}
        other => {
            return Err(DecodeError {
                code: ErrorCode::BadVersion,
                message: format!(
                    "the bridge speaks protocol version {}, this app {PROTOCOL_VERSION}",
                    other.map_or("(none)".to_string(), |v| v.to_string())
                ),
            });
        }
    }
    let env: Envelope<ServerMessage> = serde_json::from_value(value).map_err(|e| DecodeError {
        code: ErrorCode::BadMessage,
        message: format!("unknown bridge message: {e}"),
    })?;
    Ok(env.body)
}

/// Serialises a client message with its version (for clients and tests).
pub fn encode_client(msg: &ClientMessage) -> String {
    serde_json::to_string(&Envelope {
        v: PROTOCOL_VERSION,
        body: msg,
    })
    .unwrap_or_default()
}

#[cfg(test)]
mod tests {

    #[test]
    fn a_refused_upload_names_the_plan_to_forget() {
        let id = |t: &str| refused_upload(t);
        // The issue's refused re-uploads: each still names its plan.
        for bad in [
            r#"{"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[[null,0,0,0]]}"#,
            r#"{"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[[1e999,0,0,0]]}"#,
            r#"{"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[["a",0,0,0]]}"#,
            r#"{"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[[0,0,0,0]],"extra":1}"#,
            r#"{"v":1,"type":"upload_plan","plan_id":"p","pressures":[[0,0,0,0]]}"#,
            r#"{"v":1,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[[0,0,0,0]],"pressures":[[0,0,0,0]]}"#,
            r#"{"v":2,"type":"upload_plan","plan_id":"p","dt":0.02,"pressures":[[0,0,0,0]]}"#,
        ] {
            assert!(decode_client(bad).is_err(), "{bad}");
            assert_eq!(id(bad), Some(Some("p".into())), "{bad}");
        }
        // An id that cannot be read: every plan of the session.
        assert_eq!(
            id(r#"{"v":1,"type":"upload_plan","plan_id":"p","plan_id":"q"}"#),
            Some(None)
        );
        assert_eq!(id(r#"{"v":1,"type":"upload_plan","plan_id":7}"#), Some(None));
        assert_eq!(id(r#"{"v":1,"type":"upload_plan","plan_id":"p""#), Some(None));
        // Not an upload.
        assert_eq!(id(r#"{"v":1,"type":"execute","plan_id":"p","x":1}"#), None);
        assert_eq!(id("not json"), None);
    }

    use super::*;

    #[test]
    fn every_documented_example_parses_and_round_trips() {
        let doc = include_str!("mod.rs");
        let examples: Vec<&str> = doc
            .lines()
            .filter_map(|l| l.trim_start().strip_prefix("//! "))
            .filter(|l| l.starts_with("{\"v\""))
            .collect();
        assert_eq!(examples.len(), 21);
        for ex in &examples[..9] {
            let msg = decode_client(ex).unwrap_or_else(|e| panic!("{ex}: {e}"));
            assert_eq!(decode_client(&encode_client(&msg)).unwrap(), msg);
        }
        for ex in &examples[9..] {
            let v: serde_json::Value = serde_json::from_str(ex).unwrap();
            let mut body = v.clone();
            body.as_object_mut().unwrap().remove("v");
            let msg: ServerMessage = serde_json::from_value(body).unwrap_or_else(|e| panic!("{ex}: {e}"));
            let back: serde_json::Value = serde_json::from_str(&encode_server(&msg)).unwrap();
            assert_eq!(back, v, "{ex}");
            assert_eq!(decode_server(ex).unwrap(), msg, "{ex}");
        }
        assert_eq!(decode_server("<html>").unwrap_err().code, ErrorCode::BadMessage);
        let e = decode_server("{\"v\":9,\"type\":\"welcome\"}").unwrap_err();
        assert_eq!(e.code, ErrorCode::BadVersion);
        assert!(e.message.contains("version 9"), "{}", e.message);
        let e = decode_server("{\"v\":1,\"type\":\"party\"}").unwrap_err();
        assert!(e.message.contains("party"), "{}", e.message);
    }

    #[test]
    fn bad_messages_get_stable_codes() {
        assert_eq!(decode_client("nope").unwrap_err().code, ErrorCode::BadMessage);
        assert_eq!(
            decode_client("{\"type\":\"abort\"}").unwrap_err().code,
            ErrorCode::BadVersion
        );
        assert_eq!(
            decode_client("{\"v\":2,\"type\":\"abort\"}").unwrap_err().code,
            ErrorCode::BadVersion
        );
        let e = decode_client("{\"v\":1,\"type\":\"launch\"}").unwrap_err();
        assert_eq!(e.code, ErrorCode::BadMessage);
        assert!(e.message.contains("launch"), "{}", e.message);
        let e = decode_client("{\"v\":1,\"type\":\"execute\"}").unwrap_err();
        assert!(e.message.contains("plan_id"), "{}", e.message);
        let big = format!(
            "{{\"v\":1,\"type\":\"vent\",\"pad\":\"{}\"}}",
            "x".repeat(MAX_MESSAGE_BYTES)
        );
        assert_eq!(decode_client(&big).unwrap_err().code, ErrorCode::TooLarge);
    }

    #[test]
    fn duplicate_keys_and_unknown_fields_are_refused() {
        // A `Value` keeps the last duplicate: this used to read as `vent`.
        for text in [
            r#"{"v":1,"type":"heartbeat","type":"vent"}"#,
            r#"{"v":1,"type":"heartbeat","seq":1,"seq":2}"#,
            r#"{"v":1,"v":1,"type":"abort"}"#,
        ] {
            let e = decode_client(text).unwrap_err();
            assert_eq!(e.code, ErrorCode::BadMessage, "{text}");
            assert!(e.message.contains("duplicate field"), "{text}: {}", e.message);
        }
        for text in [
            r#"{"v":1,"type":"abort","force":true}"#,
            r#"{"v":1,"type":"vent","x":1}"#,
            r#"{"v":1,"type":"heartbeat","seq":1,"extra":0}"#,
            r#"{"v":1,"type":"execute","plan_id":"p","speed":2}"#,
        ] {
            let e = decode_client(text).unwrap_err();
            assert!(e.message.contains("unknown field"), "{text}: {}", e.message);
        }
        assert_eq!(
            decode_client(r#"{"v":"1","type":"abort"}"#).unwrap_err().code,
            ErrorCode::BadVersion
        );
        // `start` is optional and defaults to rest; the default is not written.
        let m = decode_client(r#"{"v":1,"type":"execute","plan_id":"p"}"#).unwrap();
        assert_eq!(
            m,
            ClientMessage::Execute {
                plan_id: "p".into(),
                start: RunStart::Rest
            }
        );
        assert!(!encode_client(&m).contains("start"));
        let m = decode_client(r#"{"v":1,"type":"execute","plan_id":"p","start":"current"}"#).unwrap();
        assert_eq!(
            m,
            ClientMessage::Execute {
                plan_id: "p".into(),
                start: RunStart::Current
            }
        );
    }
}
