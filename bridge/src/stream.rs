//! The 50 Hz executor: a dedicated thread owns the rig and streams a plan on absolute
//! deadlines (`start + k dt`, never sleep-after-work, so the schedule cannot drift), polls
//! for abort between steps, ramps to rest and vents on every early stop, and records the run.

use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::broadcast;

use crate::protocol::{RigState, RigStatus, ServerMessage, Timing, encode_server};
use crate::recordings::{RecordingStore, RunLog};
use crate::rig::{Rig, RigInfo};

/// Steps of the ramp from the last setpoint to rest before venting (4 x 20 ms = 80 ms, so
/// chambers are at rest and vented within 100 ms of the stop).
pub const RAMP_STEPS: usize = 4;

/// Commands to the executor thread.
#[derive(Debug)]
pub enum Command {
    /// Stream a validated plan.
    Execute {
        /// Plan id.
        plan_id: String,
        /// Pressures per step, bar.
        pressures: Vec<Vec<f64>>,
    },
    /// Stop now (ramp to rest and vent); the reason goes into the completion message.
    Abort(String),
    /// Vent now.
    Vent,
    /// Vent and end the thread.
    Shutdown,
}

/// Handle to the executor thread.
#[derive(Clone)]
pub struct Executor {
    tx: Sender<Command>,
    state: Arc<Mutex<RigState>>,
    info: RigInfo,
}

/// Broadcast of encoded server messages (telemetry, rig status, completion) to every client.
pub type Events = broadcast::Sender<Arc<str>>;

impl Executor {
    /// Starts the thread that owns `rig`.
    pub fn start(
        mut rig: Box<dyn Rig>,
        dt: f64,
        rest: Vec<f64>,
        events: Events,
        store: Arc<RecordingStore>,
    ) -> (Self, std::thread::JoinHandle<()>) {
        let (tx, rx) = std::sync::mpsc::channel();
        let state = Arc::new(Mutex::new(RigState::Idle));
        let info = rig.info();
        let st = state.clone();
        let inf = info.clone();
        let handle = std::thread::Builder::new()
            .name("scr-stream".into())
            .spawn(move || {
                // Start vented.
                if let Err(e) = rig.vent() {
                    tracing::error!("initial vent failed: {e}");
                }
                run(rig.as_mut(), &rx, dt, &rest, &events, &store, &st, &inf);
            })
            .expect("spawn the streaming thread");
        (Self { tx, state, info }, handle)
    }

    /// Sends a command (ignored if the thread has ended).
    pub fn send(&self, c: Command) {
        let _ = self.tx.send(c);
    }

    /// The rig's state.
    pub fn state(&self) -> RigState {
        *self.state.lock().expect("state lock")
    }

    /// The rig's description and state.
    pub fn status(&self) -> RigStatus {
        RigStatus {
            kind: self.info.kind.clone(),
            firmware: self.info.firmware.clone(),
            state: self.state(),
        }
    }

    /// The rig's description.
    pub fn info(&self) -> &RigInfo {
        &self.info
    }
}

fn set_state(state: &Mutex<RigState>, s: RigState, events: &Events, info: &RigInfo) {
    *state.lock().expect("state lock") = s;
    let msg = ServerMessage::RigStatus {
        rig: RigStatus {
            kind: info.kind.clone(),
            firmware: info.firmware.clone(),
            state: s,
        },
    };
    let _ = events.send(encode_server(&msg).into());
}

fn sleep_until(deadline: Instant) {
    // Sleep to just before the deadline, then spin: OS sleeps overshoot by up to ~1 ms.
    loop {
        let now = Instant::now();
        if now >= deadline {
            return;
        }
        let left = deadline - now;
        if left > Duration::from_micros(1500) {
            std::thread::sleep(left - Duration::from_micros(1000));
        } else {
            std::hint::spin_loop();
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn run(
    rig: &mut dyn Rig,
    rx: &Receiver<Command>,
    dt: f64,
    rest: &[f64],
    events: &Events,
    store: &RecordingStore,
    state: &Mutex<RigState>,
    info: &RigInfo,
) {
    loop {
        let cmd = match rx.recv_timeout(Duration::from_millis(500)) {
            Ok(c) => c,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => Command::Shutdown,
        };
        match cmd {
            Command::Execute { plan_id, pressures } => {
                let shutdown = stream(
                    rig, rx, dt, rest, &plan_id, &pressures, events, store, state, info,
                );
                if shutdown {
                    return;
                }
            }
            Command::Abort(_) | Command::Vent => {
                if let Err(e) = rig.vent() {
                    tracing::error!("vent failed: {e}");
                    set_state(state, RigState::Disconnected, events, info);
                }
            }
            Command::Shutdown => {
                let _ = rig.vent();
                tracing::info!("rig vented; streaming thread ends");
                return;
            }
        }
    }
}

/// Streams one plan; returns whether a shutdown was requested.
#[allow(clippy::too_many_arguments)]
fn stream(
    rig: &mut dyn Rig,
    rx: &Receiver<Command>,
    dt: f64,
    rest: &[f64],
    plan_id: &str,
    plan: &[Vec<f64>],
    events: &Events,
    store: &RecordingStore,
    state: &Mutex<RigState>,
    info: &RigInfo,
) -> bool {
    set_state(state, RigState::Streaming, events, info);
    let mut log = RunLog::new(info.channels, dt);
    match rig.observe() {
        Ok(s) => log.push(rest, &s),
        Err(e) => tracing::warn!("no initial observation: {e}"),
    }
    let period = Duration::from_secs_f64(dt);
    let start = Instant::now();
    let mut lateness = Vec::with_capacity(plan.len());
    let mut reason: Option<String> = None;
    let mut shutdown = false;
    let mut lost = false;
    let mut last = rest.to_vec();
    for (k, sp) in plan.iter().enumerate() {
        let deadline = start + period * k as u32;
        sleep_until(deadline);
        match rx.try_recv() {
            Ok(Command::Abort(why)) => reason = Some(why),
            Ok(Command::Vent) => reason = Some("vent requested".into()),
            Ok(Command::Shutdown) => {
                reason = Some("bridge shutting down".into());
                shutdown = true;
            }
            Ok(Command::Execute { .. }) => tracing::warn!("execute while streaming ignored"),
            Err(_) => {}
        }
        if reason.is_some() {
            break;
        }
        lateness.push(deadline.elapsed().as_secs_f64() * 1e3);
        match rig.tick(sp) {
            Ok(sample) => {
                last = sp.clone();
                let msg = ServerMessage::Telemetry {
                    t: k as f64 * dt,
                    step: k,
                    commanded: sp.clone(),
                    measured: sample.measured.clone(),
                    frame: sample.frame.clone(),
                };
                let _ = events.send(encode_server(&msg).into());
                log.push(sp, &sample);
            }
            Err(e) => {
                tracing::error!("rig failed at step {k}: {e}");
                reason = Some(format!("rig lost at step {k}: {e}"));
                lost = true;
                break;
            }
        }
    }
    let aborted = reason.is_some();
    if aborted && !lost {
        // Ramp from the last setpoint to rest, then vent (within 100 ms in all).
        set_state(state, RigState::Venting, events, info);
        let t0 = Instant::now();
        for r in 1..=RAMP_STEPS {
            let a = r as f64 / RAMP_STEPS as f64;
            let sp: Vec<f64> = last
                .iter()
                .zip(rest)
                .map(|(l, z)| l + a * (z - l))
                .collect();
            sleep_until(t0 + period * (r as u32 - 1));
            match rig.tick(&sp) {
                Ok(s) => log.push(&sp, &s),
                Err(e) => {
                    tracing::error!("rig failed while ramping to rest: {e}");
                    lost = true;
                    break;
                }
            }
        }
    }
    if let Err(e) = rig.vent() {
        tracing::error!("vent failed: {e}");
        lost = true;
    }
    let recording_id = store.save(plan_id, &log).unwrap_or_else(|e| {
        tracing::error!("cannot save the recording of {plan_id}: {e:#}");
        String::new()
    });
    let timing = timing(&mut lateness);
    let msg = ServerMessage::Completed {
        plan_id: plan_id.to_owned(),
        recording_id,
        steps: lateness.len(),
        aborted,
        reason,
        timing,
    };
    // The rig is ready again before anyone hears that the plan is done.
    set_state(
        state,
        if lost {
            RigState::Disconnected
        } else {
            RigState::Idle
        },
        events,
        info,
    );
    let _ = events.send(encode_server(&msg).into());
    shutdown
}

fn timing(lateness: &mut [f64]) -> Option<Timing> {
    if lateness.is_empty() {
        return None;
    }
    lateness.sort_by(f64::total_cmp);
    let at = |q: f64| lateness[((lateness.len() - 1) as f64 * q).round() as usize];
    Some(Timing {
        p50_ms: at(0.5),
        p99_ms: at(0.99),
        max_ms: lateness[lateness.len() - 1],
    })
}
