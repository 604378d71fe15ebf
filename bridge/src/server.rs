//! The bridge server: binds, accepts connections under a cap with backoff on errors, hands
//! each to [`crate::routes`], and shuts down on SIGINT or SIGTERM (ramp to rest, vent,
//! record) — nothing else. Safety, in order: the Host, Origin and token checks before the
//! WebSocket upgrade ([`crate::routes`], [`crate::session`]); one controller
//! ([`crate::control::Control`]); plans checked once against the limits
//! ([`crate::safety`]); and the streaming thread, which stops a run at the next step when
//! its controller leaves or goes silent ([`crate::stream`]).

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::net::TcpListener;
use tokio::sync::broadcast;

pub use crate::config::{BridgeConfig, new_token};
use crate::control::Control;
use crate::recordings::RecordingStore;
use crate::rig::Rig;
use crate::routes;
use crate::state::Shared;
use crate::stream::{Command, Executor, StreamConfig};

/// A running bridge.
pub struct Bridge {
    /// The bound address.
    pub addr: SocketAddr,
    shared: Arc<Shared>,
    stream_thread: Option<std::thread::JoinHandle<()>>,
    accept: tokio::task::JoinHandle<()>,
}

impl Bridge {
    /// Binds, starts the streaming thread on `rig` and serves (on the current tokio runtime).
    /// The rig's step and frame shape win over `config`'s: the stream's period, every plan's
    /// `dt` and the `welcome` are the rig's own.
    pub async fn start(mut config: BridgeConfig, rig: Box<dyn Rig>) -> anyhow::Result<Self> {
        let info = rig.info();
        config.limits.dt = info.dt;
        config.frame = info.frame;
        let listener = TcpListener::bind(config.listen)
            .await
            .map_err(|e| anyhow::anyhow!("cannot listen on {}: {e}", config.listen))?;
        let addr = listener.local_addr()?;
        let store = Arc::new(RecordingStore::new(&config.recordings_dir)?);
        let (events, _) = broadcast::channel(1024);
        let control = Arc::new(Control::new());
        let stream_config = StreamConfig {
            dt: config.limits.dt,
            rest: config.rest.clone(),
            max_step_change: config.limits.max_step_change,
            heartbeat_timeout: config.heartbeat_timeout,
            pong_timeout: config.pong_timeout(),
            limits: config.limits.clone(),
        };
        let (executor, thread) = Executor::start(rig, stream_config, control.clone(), events.clone(), store.clone())
            .map_err(|e| anyhow::anyhow!("cannot start the streaming thread: {e}"))?;
        let shared = Arc::new(Shared::new(config, executor, events, control, store, addr));
        let accept = tokio::spawn(accept_loop(listener, shared.clone()));
        Ok(Self {
            addr,
            shared,
            stream_thread: Some(thread),
            accept,
        })
    }

    /// The access token (printed at start; a page elsewhere is given it with `?token=`).
    pub fn token(&self) -> &str {
        &self.shared.config.token
    }

    /// The URL that opens the app with the token.
    pub fn url(&self) -> String {
        format!("http://{}/?token={}", self.addr, self.shared.config.token)
    }

    /// Stops streaming (ramp to rest, vent, the recording saved), stops serving and waits
    /// for the rig thread.
    pub async fn shutdown(mut self) {
        self.accept.abort();
        self.shared.executor.send(Command::Shutdown);
        if let Some(t) = self.stream_thread.take() {
            let _ = tokio::task::spawn_blocking(move || t.join()).await;
        }
        // The run's `completed` is in every session's queue now: each sends it and closes
        // before the process may exit (a client missed it in one of four SIGINTs before).
        self.shared.closing.send_replace(true);
        let all = self.shared.config.max_sessions;
        let deadline = Instant::now() + SESSION_DRAIN;
        while self.shared.session_slots.available_permits() < all && Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
}

/// SIGINT (Ctrl-C) and SIGTERM (systemd stop, `kill`), caught from the moment it is
/// installed: install it before saying the bridge is up, so that a signal sent as soon as the
/// URL is printed stops the bridge the safe way instead of killing it.
pub struct ShutdownSignal {
    #[cfg(unix)]
    int: tokio::signal::unix::Signal,
    #[cfg(unix)]
    term: tokio::signal::unix::Signal,
}

impl ShutdownSignal {
    /// Installs the handlers now.
    pub fn install() -> std::io::Result<Self> {
        #[cfg(unix)]
        {
            use tokio::signal::unix::{SignalKind, signal};
            Ok(Self {
                int: signal(SignalKind::interrupt())?,
                term: signal(SignalKind::terminate())?,
            })
        }
        #[cfg(not(unix))]
        Ok(Self {})
    }

    /// Resolves on the first of them, naming which.
    pub async fn wait(&mut self) -> std::io::Result<&'static str> {
        #[cfg(unix)]
        {
            tokio::select! {
                _ = self.int.recv() => Ok("SIGINT"),
                _ = self.term.recv() => Ok("SIGTERM"),
            }
        }
        #[cfg(not(unix))]
        {
            tokio::signal::ctrl_c().await.map(|()| "Ctrl-C")
        }
    }
}

/// The longest a shutdown waits for the sessions to send what they hold and close.
pub const SESSION_DRAIN: Duration = Duration::from_secs(2);

/// The plain answer to a connection over the cap, written without waiting.
const TOO_MANY: &[u8] =
    b"HTTP/1.1 503 Service Unavailable\r\ncontent-length: 28\r\nconnection: close\r\n\r\ntoo many connections, retry\n";

/// Accepts forever. Over the cap a connection gets a 503 written without waiting and is
/// closed; when accept itself fails (the open-file limit), it waits 5 ms doubling to 1 s
/// instead of spinning, and logs once per second.
async fn accept_loop(listener: TcpListener, shared: Arc<Shared>) {
    let mut backoff = Duration::ZERO;
    let mut last_log = Instant::now() - Duration::from_secs(10);
    let mut failures = 0u64;
    let mut refused = 0u64;
    loop {
        match listener.accept().await {
            Ok((stream, peer)) => {
                backoff = Duration::ZERO;
                let Some(slot) = shared.admission.admit(peer.ip()) else {
                    let _ = stream.try_write(TOO_MANY);
                    refused += 1;
                    if last_log.elapsed() > Duration::from_secs(1) {
                        tracing::warn!(
                            "{refused} connections refused so far: {} open, the cap",
                            shared.config.max_connections
                        );
                        last_log = Instant::now();
                    }
                    continue;
                };
                let _ = stream.set_nodelay(true);
                tokio::spawn(routes::handle(stream, peer, shared.clone(), slot));
            }
            Err(e) => {
                failures += 1;
                if last_log.elapsed() > Duration::from_secs(1) {
                    tracing::warn!("accept failed ({failures} times so far): {e}; backing off");
                    last_log = Instant::now();
                }
                backoff = (backoff * 2).clamp(Duration::from_millis(5), Duration::from_secs(1));
                tokio::time::sleep(backoff).await;
            }
        }
    }
}
