//! What the sessions share ([`Shared`]): the settings, the executor, who controls the rig
//! ([`crate::control::Control`]), the event broadcast, the recordings, the connection and
//! session slots.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use tokio::sync::Semaphore;

use crate::config::BridgeConfig;
use crate::control::Control;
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
