//! What the sessions and the streaming thread share ([`Shared`]): the settings, the
//! executor, who controls the rig and when they last proved they are alive ([`Control`]),
//! the event broadcast, the recordings, the connection slots; and the poison-tolerant
//! [`lock`].

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use tokio::sync::Semaphore;

use crate::config::BridgeConfig;
use crate::recordings::RecordingStore;
use crate::stream::{Events, Executor};

/// The state every connection handler sees.
pub struct Shared {
    /// The flags the bridge was started with.
    pub config: BridgeConfig,
    /// The streaming thread.
    pub executor: Executor,
    /// Telemetry, status and completions for every session.
    pub events: Events,
    /// Who controls the rig.
    pub control: Arc<Control>,
    /// Recordings of runs.
    pub store: Arc<RecordingStore>,
    /// Allowed `Host` header values (lower case).
    pub hosts: Vec<String>,
    /// Allowed WebSocket Origins.
    pub origins: Vec<String>,
    /// Places for connections not yet upgraded (evicting slow heads for new ones).
    pub admission: Arc<crate::admission::Admission>,
    /// Slots for public file transfers.
    pub transfer_slots: Arc<Semaphore>,
    /// Slots for authenticated sessions.
    pub session_slots: Arc<Semaphore>,
    /// Set when the bridge shuts down, after the run's `completed` went out: every session
    /// sends what it still holds, closes, and ends.
    pub closing: tokio::sync::watch::Sender<bool>,
    next_session: AtomicU64,
}

impl Shared {
    /// Puts the parts together.
    pub fn new(
        config: BridgeConfig,
        executor: Executor,
        events: Events,
        control: Arc<Control>,
        store: Arc<RecordingStore>,
        addr: std::net::SocketAddr,
    ) -> Self {
        Self {
            hosts: config.hosts(addr),
            origins: config.origins(addr),
            admission: crate::admission::Admission::new(config.max_connections, config.max_connections_per_ip),
            transfer_slots: Arc::new(Semaphore::new(config.max_transfers)),
            session_slots: Arc::new(Semaphore::new(config.max_sessions)),
            closing: tokio::sync::watch::Sender::new(false),
            config,
            executor,
            events,
            control,
            store,
            next_session: AtomicU64::new(1),
        }
    }

    /// A fresh session id (never 0, which means "nobody" in [`Control`]).
    pub fn new_session_id(&self) -> u64 {
        self.next_session.fetch_add(1, Ordering::Relaxed)
    }

    /// Whether a request's `Host` header names this bridge.
    pub fn host_allowed(&self, host: Option<&str>) -> bool {
        host.is_some_and(|h| self.hosts.iter().any(|a| a.eq_ignore_ascii_case(h.trim())))
    }

    /// Whether `token` is this bridge's access token (compared in constant time: the
    /// token is the only secret and a timing leak would let a local page guess it).
    pub fn token_ok(&self, token: Option<&str>) -> bool {
        let want = self.config.token.as_bytes();
        token.is_some_and(|t| {
            let t = t.as_bytes();
            t.len() == want.len() && t.iter().zip(want).fold(0u8, |acc, (a, b)| acc | (a ^ b)) == 0
        })
    }
}

/// Locks a mutex, recovering it if a thread panicked while holding it: every value guarded
/// in the bridge (rig state, plan stores) stays consistent after a panic, and the rig must
/// keep venting rather than the bridge dying of a poisoned lock.
pub fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The controlling client and its heartbeats, read by the streaming thread at every step
/// (so a run stops within one 20 ms step of its controller leaving or going silent, not at
/// the next poll of a watchdog).
#[derive(Debug)]
pub struct Control {
    /// Session id of the controller; 0 when nobody controls.
    owner: AtomicU64,
    /// The last heartbeat, microseconds after `epoch`.
    beat_us: AtomicU64,
    /// The last pong (the client's socket answering the session's pings), likewise.
    pong_us: AtomicU64,
    epoch: Instant,
}

impl Default for Control {
    fn default() -> Self {
        Self::new()
    }
}

impl Control {
    /// Nobody in control.
    pub fn new() -> Self {
        Self {
            owner: AtomicU64::new(0),
            beat_us: AtomicU64::new(0),
            pong_us: AtomicU64::new(0),
            epoch: Instant::now(),
        }
    }

    /// Makes session `id` (never 0) the controller if nobody is; returns whether it is now.
    pub fn claim(&self, id: u64) -> bool {
        let won = self
            .owner
            .compare_exchange(0, id, Ordering::SeqCst, Ordering::SeqCst)
            .is_ok();
        if won {
            self.beat();
            self.pong();
        }
        won
    }

    /// Gives up control if `id` holds it; returns whether it did.
    pub fn release(&self, id: u64) -> bool {
        self.owner
            .compare_exchange(id, 0, Ordering::SeqCst, Ordering::SeqCst)
            .is_ok()
    }

    /// Whether session `id` controls the rig now.
    pub fn is(&self, id: u64) -> bool {
        id != 0 && self.owner.load(Ordering::SeqCst) == id
    }

    /// Records a heartbeat of the controller.
    pub fn beat(&self) {
        let us = self.epoch.elapsed().as_micros() as u64;
        self.beat_us.store(us, Ordering::SeqCst);
    }

    /// Time since the last heartbeat (or claim, or execute).
    pub fn since_beat(&self) -> Duration {
        self.since(&self.beat_us)
    }

    /// Records a pong from the controller's socket: it reads what the bridge sends.
    pub fn pong(&self) {
        let us = self.epoch.elapsed().as_micros() as u64;
        self.pong_us.store(us, Ordering::SeqCst);
    }

    /// Time since the last pong (or claim, or execute).
    pub fn since_pong(&self) -> Duration {
        self.since(&self.pong_us)
    }

    fn since(&self, at: &AtomicU64) -> Duration {
        let now = self.epoch.elapsed().as_micros() as u64;
        Duration::from_micros(now.saturating_sub(at.load(Ordering::SeqCst)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_controller_at_a_time_and_only_it_releases() {
        let c = Control::new();
        assert!(c.claim(3));
        assert!(!c.claim(4), "a second client observes");
        assert!(!c.release(4), "only the controller gives up control");
        assert!(c.is(3) && !c.is(4) && !c.is(0));
        assert!(c.release(3));
        assert!(!c.is(3));
        assert!(c.claim(4));
        std::thread::sleep(Duration::from_millis(30));
        assert!(c.since_beat() >= Duration::from_millis(30));
        c.beat();
        assert!(c.since_beat() < Duration::from_millis(30));
    }
}
