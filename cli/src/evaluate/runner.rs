//! Where an evaluation executes its plans: the twin in-process (a fresh robot at rest for every
//! run) or a running `scr-bridge`, exactly as the page sends a plan to a real robot (upload,
//! execute, heartbeats, telemetry, then the bridge's own recording of the run).

use std::io::ErrorKind;
use std::net::TcpStream;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use scr_core::control::lead::AmendAnswer;
use scr_core::data::Recording;
use scr_core::protocol::{
    ClientMessage, ErrorCode, Limits, Role, RunStart, ServerMessage, decode_server, encode_client,
};
use scr_core::twin::{Twin, TwinConfig};
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

/// One executed run; index `j` is the state after step `j` (0: before the first step).
#[derive(Clone, Debug, Default)]
pub struct Run {
    /// Camera frames, uint8, row-major.
    pub frames: Vec<Vec<u8>>,
    /// Commanded pressures, bar.
    pub commanded: Vec<Vec<f64>>,
    /// Measured pressures, bar.
    pub measured: Vec<Vec<f64>>,
    /// The true tip, m (the twin only).
    pub tips: Option<Vec<[f64; 2]>>,
}

impl Run {
    /// The run's commanded and measured pressures, row-major, in the recordings' convention
    /// (measured frame `k` with setpoint `k`, the one sent after it; a run's `commanded[k]` is
    /// setpoint `k - 1`); the last frame has none. What `scr identify-actuator` and the
    /// learned controller fit.
    pub fn controller_series(&self) -> (Vec<f64>, Vec<f64>) {
        let n = self.measured.len();
        let u = self.commanded.iter().skip(1).flatten().copied().collect();
        let y = self
            .measured
            .iter()
            .take(n.saturating_sub(1))
            .flatten()
            .copied()
            .collect();
        (u, y)
    }
}

/// A closed-loop controller: sees each camera frame as it arrives and may answer with a new
/// tail for the running plan.
pub trait Controller {
    /// The frame after step `k` (`k` = 0: before the first step) and the measured pressures
    /// at that frame (bar); returns `(from_step, new commands from there to the end)` to amend
    /// the plan, or `None`.
    fn frame(&mut self, k: usize, frame: &[u8], measured: &[f64]) -> anyhow::Result<Option<(usize, Vec<Vec<f32>>)>>;

    /// The rig's answer to an amendment: a controller sizes its lead to it
    /// (`scr_core::control::lead`); in-process nothing is ever late.
    fn answered(&mut self, _answer: scr_core::control::lead::AmendAnswer) {}
}

/// How the amendments of a closed-loop run went.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Amends {
    /// Amendments taken.
    pub applied: usize,
    /// Amendments that arrived when their first step was due or past (refused; the plan ran
    /// on unchanged).
    pub late: usize,
    /// Amendments the rig refused for another reason.
    pub refused: usize,
}

/// Something that runs plans on a rig and reports what it measured: the twin in-process, a
/// rig made from a model, or a running bridge (not the bridge's own `Rig`, which drives
/// hardware one setpoint at a time).
pub trait PlanRunner {
    /// What it is, for the report.
    fn describe(&self) -> String;
    /// The frames, step and inputs it delivers, where it says (a bridge that does not send
    /// its frame shape: `None`).
    fn format(&self) -> Option<scr_core::data::DataFormat>;
    /// The limits plans must respect.
    fn limits(&self) -> Limits;
    /// Runs `pressures` (one row per step, bar) open loop under the id `plan_id`.
    fn run(&mut self, plan_id: &str, pressures: &[Vec<f32>]) -> anyhow::Result<Run>;
    /// Runs `pressures` with `controller` amending them from the camera frames; the run's
    /// `commanded` are what was actually sent.
    fn run_closed(
        &mut self,
        plan_id: &str,
        pressures: &[Vec<f32>],
        controller: &mut dyn Controller,
    ) -> anyhow::Result<(Run, Amends)>;
}

/// The controller of an open-loop run: it never amends.
pub struct OpenLoop;

impl Controller for OpenLoop {
    fn frame(&mut self, _: usize, _: &[u8], _: &[f64]) -> anyhow::Result<Option<(usize, Vec<Vec<f32>>)>> {
        Ok(None)
    }
}

/// The physics twin in-process: every run starts from a fresh robot at rest.
pub struct TwinRunner {
    config: TwinConfig,
    seed: u64,
}

impl TwinRunner {
    /// A twin (`TwinConfig::default()` is today's), seeded (camera and sensor noise).
    pub fn new(config: TwinConfig, seed: u64) -> Self {
        Self { config, seed }
    }
}

impl PlanRunner for TwinRunner {
    fn describe(&self) -> String {
        if self.config == TwinConfig::default() {
            "the physics twin in-process (a fresh robot at rest for every run)".into()
        } else {
            "a twin variant in-process (--twin-config; a fresh robot at rest for every run)".into()
        }
    }

    fn limits(&self) -> Limits {
        // The bridge's defaults, so the in-process and bridge runs plan the same.
        Limits {
            max_pressure: vec![self.config.pressure.max_pressure; 4],
            max_step_change: 0.1,
            max_steps: 30_000,
            dt: scr_core::control::DT,
        }
    }

    fn format(&self) -> Option<scr_core::data::DataFormat> {
        let side = self.config.camera.resolution;
        Some(scr_core::data::DataFormat {
            frame: scr_core::data::FrameShape::square(1, side),
            dt: scr_core::twin::FRAME_DT,
            inputs: 4,
        })
    }

    fn run(&mut self, plan_id: &str, pressures: &[Vec<f32>]) -> anyhow::Result<Run> {
        Ok(self.run_closed(plan_id, pressures, &mut OpenLoop)?.0)
    }

    fn run_closed(
        &mut self,
        _plan_id: &str,
        pressures: &[Vec<f32>],
        controller: &mut dyn Controller,
    ) -> anyhow::Result<(Run, Amends)> {
        struct Plant(Twin, Vec<[f64; 2]>);
        impl InProcess for Plant {
            fn record(&mut self, run: &mut Run) -> anyhow::Result<()> {
                let o = self.0.observe();
                run.frames.push(o.image);
                run.commanded.push(o.commanded.to_vec());
                run.measured.push(o.measured.to_vec());
                self.1.push(o.tip);
                Ok(())
            }
            fn step(&mut self, command: [f64; 4]) -> anyhow::Result<()> {
                self.0.command(command)?;
                self.0.advance();
                Ok(())
            }
        }
        let mut plant = Plant(
            Twin::new(self.config.clone(), self.seed)?,
            Vec::with_capacity(pressures.len() + 1),
        );
        let (mut run, amends) = run_in_process(&mut plant, pressures, controller)?;
        run.tips = Some(plant.1);
        Ok((run, amends))
    }
}

/// A plant run in-process, step by step (the twin, a model rig).
pub trait InProcess {
    /// Appends the current frame and pressures to `run`.
    fn record(&mut self, run: &mut Run) -> anyhow::Result<()>;
    /// Sends one command (bar) and advances one step.
    fn step(&mut self, command: [f64; 4]) -> anyhow::Result<()>;
}

/// Runs `pressures` on `plant` from its current state, `controller` amending the tail from
/// each frame. In-process the plant waits for the controller, so an amendment is never late
/// unless it names a step already due: the controller's own `lead` is the latency it plans for.
pub fn run_in_process(
    plant: &mut dyn InProcess,
    pressures: &[Vec<f32>],
    controller: &mut dyn Controller,
) -> anyhow::Result<(Run, Amends)> {
    let mut pressures = pressures.to_vec();
    let mut amends = Amends::default();
    let mut run = Run::default();
    plant.record(&mut run)?;
    let mut k = 0;
    while k < pressures.len() {
        if let Some((from, tail)) = controller.frame(k, &run.frames[k], &run.measured[k])? {
            if from > k && from <= pressures.len() {
                pressures.truncate(from);
                pressures.extend(tail);
                amends.applied += 1;
            } else {
                amends.late += 1;
            }
        }
        let p = &pressures[k];
        plant.step(std::array::from_fn(|c| p.get(c).copied().unwrap_or(0.0) as f64))?;
        plant.record(&mut run)?;
        k += 1;
    }
    Ok((run, amends))
}

/// A running `scr-bridge`, reached by the URL it printed (`http://host:port/?token=...`, or the
/// WebSocket `ws://host:port/ws?token=...`).
pub struct BridgeRunner {
    url: String,
    /// The connection failed during the last run: reconnect before the next.
    broken: bool,
    /// When the session last heartbeated (at the end of its last run, or its start): a
    /// bridge releases an idle controller silent for 10 s, so one idle longer (planning
    /// between runs) reconnects before its next run.
    active: Instant,
    host: String,
    token: String,
    ws: WebSocket<MaybeTlsStream<TcpStream>>,
    limits: Limits,
    format: scr_core::data::DataFormat,
    rig: String,
}

/// How long a [`BridgeRunner`] may sit idle before it reconnects: under the bridge's 10 s
/// release of a silent idle controller.
const IDLE_RECONNECT: Duration = Duration::from_secs(5);

/// `host:port` and the token of a bridge URL.
pub fn parse_bridge_url(url: &str) -> anyhow::Result<(String, String)> {
    let rest = ["http://", "ws://"]
        .iter()
        .find_map(|p| url.strip_prefix(p))
        .with_context(|| format!("--bridge {url}: give the URL the bridge printed (http://HOST:PORT/?token=...); https/wss are not served by the bridge"))?;
    let (host, query) = rest.split_once('?').unwrap_or((rest, ""));
    let host = host.split('/').next().unwrap_or_default().to_owned();
    let token = scr_core::query::param(query, "token")
        .with_context(|| format!("--bridge {url}: the URL has no `token` (the bridge prints it at start)"))?;
    if host.is_empty() {
        bail!("--bridge {url}: no host:port");
    }
    Ok((host, token))
}

impl BridgeRunner {
    /// Connects as the controlling client.
    pub fn connect(url: &str) -> anyhow::Result<Self> {
        let (host, token) = parse_bridge_url(url)?;
        let ws_url = format!("ws://{host}/ws?token={token}");
        let (mut ws, _) = tungstenite::connect(&ws_url).map_err(|e| match e {
            tungstenite::Error::Io(io) if io.kind() == ErrorKind::ConnectionRefused => {
                anyhow::anyhow!("no bridge at {host} (connection refused): is scr-bridge running?")
            }
            // tungstenite reports a refused TCP connect as this URL error.
            tungstenite::Error::Url(tungstenite::error::UrlError::UnableToConnect(_)) => {
                anyhow::anyhow!("no bridge at {host} (nothing answers): is scr-bridge running?")
            }
            tungstenite::Error::Http(r) => anyhow::anyhow!(
                "the bridge at {host} refused the connection: HTTP {} ({})",
                r.status(),
                if r.status().as_u16() == 401 {
                    "wrong token"
                } else {
                    "origin or token"
                }
            ),
            other => anyhow::anyhow!("cannot reach the bridge at {host}: {other}"),
        })?;
        if let MaybeTlsStream::Plain(s) = ws.get_mut() {
            // Short reads, so heartbeats go out while we wait for telemetry.
            s.set_read_timeout(Some(Duration::from_millis(100)))?;
        }
        let hello = ClientMessage::Hello {
            token: token.clone(),
            role: Role::Control,
        };
        ws.send(Message::text(encode_client(&hello)))?;
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            match next(&mut ws, deadline)? {
                ServerMessage::Welcome {
                    role,
                    rig,
                    limits,
                    actuator,
                    model_speeds,
                    frame,
                    ..
                } => {
                    if role != Role::Control {
                        bail!("the bridge at {host} made us an observer: another client is in control");
                    }
                    // The page plans through what the bridge offers; this command only
                    // through what its flags name, so a run is reproducible from its
                    // command line. Said, so the two are not compared unawares.
                    if actuator.is_some() || !model_speeds.is_empty() {
                        tracing::warn!(
                            "the bridge at {host} offers {}{}{}; this run plans through what --actuator and --model-speeds name",
                            if actuator.is_some() { "a controller model" } else { "" },
                            if actuator.is_some() && !model_speeds.is_empty() {
                                " and "
                            } else {
                                ""
                            },
                            if model_speeds.is_empty() { "" } else { "model speeds" },
                        );
                    }
                    return Ok(Self {
                        url: url.to_owned(),
                        broken: false,
                        active: Instant::now(),
                        host,
                        token,
                        ws,
                        // An older bridge says no shape: the twin's gray 32x32.
                        format: scr_core::data::DataFormat {
                            frame: frame.unwrap_or_else(scr_core::model::rest::twin_frame_shape),
                            dt: limits.dt,
                            inputs: limits.max_pressure.len(),
                        },
                        limits,
                        rig: format!("{} ({})", rig.kind, rig.firmware),
                    });
                }
                ServerMessage::Error { code, message } => {
                    bail!("the bridge at {host} refused us ({code:?}): {message}")
                }
                _ => continue,
            }
        }
    }

    fn send(&mut self, msg: &ClientMessage) -> anyhow::Result<()> {
        self.ws
            .send(Message::text(encode_client(msg)))
            .map_err(|e| Dropped(format!("the connection to the bridge at {} dropped: {e}", self.host)).into())
    }

    fn recording(&self, id: &str) -> anyhow::Result<Recording> {
        let url = format!("http://{}/recordings/{id}.npz?token={}", self.host, self.token);
        let mut resp = ureq::get(&url)
            .call()
            .with_context(|| format!("cannot download the recording {id} from the bridge"))?;
        let bytes = resp
            .body_mut()
            .with_config()
            .limit(1 << 30)
            .read_to_vec()
            .with_context(|| format!("the recording {id} did not download whole"))?;
        Recording::from_npz(&bytes).with_context(|| format!("the bridge's recording {id} does not read"))
    }
}

/// The next bridge message before `deadline` (heartbeats are the caller's business).
fn next(ws: &mut WebSocket<MaybeTlsStream<TcpStream>>, deadline: Instant) -> anyhow::Result<ServerMessage> {
    loop {
        if Instant::now() > deadline {
            bail!("the bridge did not answer in time");
        }
        match ws.read() {
            Ok(Message::Text(t)) => {
                return decode_server(&t).map_err(|e| anyhow::anyhow!("the bridge sent a message we cannot read: {e}"));
            }
            Ok(Message::Close(f)) => {
                return Err(Dropped(format!(
                    "the bridge closed the connection{}",
                    f.map(|f| format!(": {}", f.reason)).unwrap_or_default()
                ))
                .into());
            }
            Ok(_) => continue,
            Err(tungstenite::Error::Io(e)) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                return Err(Timeout.into());
            }
            Err(e) => return Err(Dropped(format!("the connection to the bridge dropped: {e}")).into()),
        }
    }
}

/// The WebSocket is gone (closed, reset): the next run reconnects.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct Dropped(String);

/// No message within the read timeout (not an error: time for a heartbeat).
#[derive(Debug, thiserror::Error)]
#[error("no message yet")]
struct Timeout;

impl PlanRunner for BridgeRunner {
    fn describe(&self) -> String {
        format!("scr-bridge at {} with the {} rig", self.host, self.rig)
    }

    fn format(&self) -> Option<scr_core::data::DataFormat> {
        Some(self.format)
    }

    fn limits(&self) -> Limits {
        self.limits.clone()
    }

    fn run(&mut self, plan_id: &str, pressures: &[Vec<f32>]) -> anyhow::Result<Run> {
        Ok(self.run_with(plan_id, pressures, None)?.0)
    }

    fn run_closed(
        &mut self,
        plan_id: &str,
        pressures: &[Vec<f32>],
        controller: &mut dyn Controller,
    ) -> anyhow::Result<(Run, Amends)> {
        self.run_with(plan_id, pressures, Some(controller))
    }
}

impl BridgeRunner {
    fn run_with(
        &mut self,
        plan_id: &str,
        pressures: &[Vec<f32>],
        controller: Option<&mut dyn Controller>,
    ) -> anyhow::Result<(Run, Amends)> {
        if self.broken || self.active.elapsed() > IDLE_RECONNECT {
            // A bridge that dropped mid-run (restarted, network) fails that cell only; one
            // idle past the bridge's idle timeout may have released us.
            self.reconnect()?;
        }
        let result = self.stream(plan_id, pressures, controller);
        if let Err(e) = &result
            && e.is::<Dropped>()
        {
            self.broken = true;
        }
        self.active = Instant::now();
        result
    }

    /// A fresh session in control: the old one closed first, and retried for 2 s while the
    /// bridge has not yet let it go.
    fn reconnect(&mut self) -> anyhow::Result<()> {
        let _ = self.ws.close(None);
        let _ = self.ws.flush();
        let deadline = Instant::now() + Duration::from_secs(2);
        loop {
            match Self::connect(&self.url) {
                Ok(fresh) => {
                    *self = fresh;
                    return Ok(());
                }
                Err(e) if Instant::now() < deadline && e.to_string().contains("made us an observer") => {
                    std::thread::sleep(Duration::from_millis(100))
                }
                Err(e) => return Err(e),
            }
        }
    }

    fn stream(
        &mut self,
        plan_id: &str,
        pressures: &[Vec<f32>],
        mut controller: Option<&mut dyn Controller>,
    ) -> anyhow::Result<(Run, Amends)> {
        let id: String = plan_id
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || "_.-".contains(c) {
                    c
                } else {
                    '-'
                }
            })
            .take(64)
            .collect();
        let rows = pressures
            .iter()
            .map(|r| r.iter().map(|&v| v as f64).collect())
            .collect();
        self.send(&ClientMessage::UploadPlan {
            plan_id: id.clone(),
            dt: self.limits.dt,
            pressures: rows,
            // The evaluation scores its runs itself (its cells); the recordings stay plain.
            scoring: None,
        })?;
        self.send(&ClientMessage::Execute {
            plan_id: id.clone(),
            start: RunStart::Rest,
        })?;
        let mut seq = 0;
        let mut beat = Instant::now();
        let mut amends = Amends::default();
        let mut started = false;
        // The run takes T x 20 ms; allow the bridge generous slack before calling it lost.
        let deadline = Instant::now() + Duration::from_secs_f64(pressures.len() as f64 * self.limits.dt + 30.0);
        loop {
            if beat.elapsed() > Duration::from_millis(200) {
                seq += 1;
                self.send(&ClientMessage::Heartbeat { seq })?;
                beat = Instant::now();
            }
            let msg = match next(&mut self.ws, deadline) {
                Ok(m) => m,
                Err(e) if e.is::<Timeout>() => continue,
                Err(e) => return Err(e),
            };
            match msg {
                ServerMessage::Telemetry {
                    step,
                    frame: Some(frame),
                    measured,
                    ..
                } => {
                    started = true;
                    // Telemetry of step `step` carries the frame after it: the run's `step + 1`.
                    if let Some(c) = controller.as_deref_mut()
                        && let Some((from_step, tail)) = c.frame(step + 1, &frame, &measured)?
                    {
                        let pressures = tail.iter().map(|r| r.iter().map(|&v| v as f64).collect()).collect();
                        self.send(&ClientMessage::Amend {
                            plan_id: id.clone(),
                            from_step,
                            pressures,
                        })?;
                    }
                }
                ServerMessage::Telemetry { .. } => started = true,
                ServerMessage::Amended {
                    from_step, next_step, ..
                } => {
                    amends.applied += 1;
                    if let Some(c) = controller.as_deref_mut() {
                        c.answered(AmendAnswer::Taken {
                            spare: next_step.map(|next| from_step.saturating_sub(next)),
                        });
                    }
                }
                ServerMessage::Error {
                    code: ErrorCode::AmendLate,
                    ..
                } => {
                    amends.late += 1;
                    if let Some(c) = controller.as_deref_mut() {
                        c.answered(AmendAnswer::Late);
                    }
                }
                // An amendment that crossed the plan's last step.
                ServerMessage::Error {
                    code: ErrorCode::UnknownPlan,
                    ..
                } if started => amends.late += 1,
                // After the start, a refusal answers an amendment: the plan runs on unchanged.
                ServerMessage::Validation { ok: false, .. } if started => {}
                ServerMessage::Error {
                    code: ErrorCode::PlanRejected,
                    ..
                } if started => amends.refused += 1,
                ServerMessage::Validation {
                    ok: false, violations, ..
                } => {
                    let first = violations.first().map(|v| v.message.clone()).unwrap_or_default();
                    bail!(
                        "the bridge rejected the plan ({} violations; first: {first})",
                        violations.len()
                    );
                }
                ServerMessage::Error {
                    code: ErrorCode::PlanRejected,
                    message,
                } => bail!("the bridge rejected the plan: {message}"),
                ServerMessage::Error { code, message } => bail!("the bridge refused ({code:?}): {message}"),
                ServerMessage::Completed {
                    plan_id: done,
                    recording_id,
                    aborted,
                    reason,
                    steps,
                    ..
                } if done == id => {
                    if aborted {
                        bail!(
                            "the run stopped early after {steps} of {} steps: {}",
                            pressures.len(),
                            reason.unwrap_or_else(|| "no reason given".into())
                        );
                    }
                    return Ok((run_of(&self.recording(&recording_id)?)?, amends));
                }
                _ => {}
            }
        }
    }
}

/// A bridge recording as a run (frame `k` is the observation after setpoint `k - 1`; the
/// recording's `commanded` at frame `k` is setpoint `k`, the run's is setpoint `k - 1`).
fn run_of(rec: &Recording) -> anyhow::Result<Run> {
    let n = rec.len();
    let m = rec.actuation_dim;
    let side = rec.frames.width * rec.frames.height;
    let frames = (0..n)
        .map(|i| {
            rec.frames
                .frame_f32(i)
                .iter()
                .map(|v| (v * 255.0).round() as u8)
                .collect::<Vec<u8>>()
        })
        .collect::<Vec<_>>();
    if frames.iter().any(|f| f.len() != side) {
        bail!("the recording's frames are not grayscale");
    }
    let rows = |v: &[f64]| v.chunks(m).map(<[f64]>::to_vec).collect::<Vec<_>>();
    let sent = rows(
        rec.commanded
            .as_deref()
            .context("the bridge's recording has no commanded pressures")?,
    );
    let before_first = vec![scr_core::control::REST_PRESSURE as f64; m];
    let commanded = std::iter::once(before_first)
        .chain(sent.into_iter().take(n.saturating_sub(1)))
        .collect();
    Ok(Run {
        frames,
        commanded,
        measured: rows(&rec.pressure),
        tips: rec.tip.as_ref().map(|t| t.chunks(2).map(|c| [c[0], c[1]]).collect()),
    })
}
