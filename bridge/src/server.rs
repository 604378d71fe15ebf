//! The bridge server: one port for the app's static files, recordings, and the WebSocket.
//!
//! Safety, in order: the Origin allowlist and the per-start token are checked before the
//! WebSocket upgrade (a page on another origin, or without the token, never gets a socket);
//! the first message must be `hello` with the token; exactly one client controls, the others
//! observe; plans are validated against the rig's limits before anything is streamed; a
//! watchdog aborts (ramp to rest, vent) when the controlling client disconnects or its
//! heartbeats stop; the executor vents on shutdown.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::broadcast;
use tokio_tungstenite::WebSocketStream;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::handshake::derive_accept_key;
use tokio_tungstenite::tungstenite::protocol::{Role as WsRole, WebSocketConfig};

use crate::http::{Request, content_type, read_head, respond, static_path};
use crate::protocol::{
    ClientMessage, ErrorCode, Limits, MAX_MESSAGE_BYTES, RigState, Role, ServerMessage,
    decode_client, encode_server,
};
use crate::recordings::RecordingStore;
use crate::rig::Rig;
use crate::safety::validate_plan;
use crate::stream::{Command, Executor};

/// Bridge settings.
#[derive(Clone, Debug)]
pub struct BridgeConfig {
    /// Address to listen on (127.0.0.1:8080 by default).
    pub listen: SocketAddr,
    /// The app's files.
    pub static_dir: PathBuf,
    /// Where recordings of executed plans go.
    pub recordings_dir: PathBuf,
    /// The per-start access token.
    pub token: String,
    /// Extra allowed origins (the bridge's own `http://host:port` origins are always allowed).
    pub allowed_origins: Vec<String>,
    /// Plan limits.
    pub limits: Limits,
    /// Rest pressure, bar per channel.
    pub rest: Vec<f64>,
    /// A streaming plan is aborted when the controller's heartbeats stop for this long.
    pub heartbeat_timeout: Duration,
}

impl BridgeConfig {
    /// Defaults for a rig with `channels` channels and valve limit `max_pressure`: plans up to
    /// 10 minutes, at most 0.9 bar (and never above the rig's limit), 0.1 bar per step.
    pub fn new(listen: SocketAddr, token: String, channels: usize, max_pressure: f64) -> Self {
        Self {
            listen,
            static_dir: PathBuf::from("static"),
            recordings_dir: PathBuf::from("recordings"),
            token,
            allowed_origins: Vec::new(),
            limits: Limits {
                max_pressure: vec![0.9f64.min(max_pressure); channels],
                max_step_change: 0.1,
                max_steps: 30_000,
                dt: 0.02,
            },
            rest: vec![scr_core::control::REST_PRESSURE as f64; channels],
            heartbeat_timeout: Duration::from_millis(1000),
        }
    }
}

/// A fresh random access token (128 bits, hex).
pub fn new_token() -> String {
    use rand::{Rng, SeedableRng};
    let mut rng = rand::rngs::StdRng::from_os_rng();
    (0..16)
        .map(|_| format!("{:02x}", rng.random::<u8>()))
        .collect()
}

struct Shared {
    config: BridgeConfig,
    executor: Executor,
    events: broadcast::Sender<Arc<str>>,
    controller: Mutex<Option<u64>>,
    last_heartbeat: Mutex<Instant>,
    plans: Mutex<HashMap<String, Vec<Vec<f64>>>>,
    store: Arc<RecordingStore>,
    next_client: AtomicU64,
    origins: Vec<String>,
}

/// A running bridge.
pub struct Bridge {
    /// The bound address.
    pub addr: SocketAddr,
    shared: Arc<Shared>,
    stream_thread: Option<std::thread::JoinHandle<()>>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Bridge {
    /// Binds, starts the streaming thread on `rig` and serves (on the current tokio runtime).
    pub async fn start(config: BridgeConfig, rig: Box<dyn Rig>) -> anyhow::Result<Self> {
        let listener = TcpListener::bind(config.listen)
            .await
            .map_err(|e| anyhow::anyhow!("cannot listen on {}: {e}", config.listen))?;
        let addr = listener.local_addr()?;
        let store = Arc::new(RecordingStore::new(&config.recordings_dir)?);
        let (events, _) = broadcast::channel(1024);
        let (executor, thread) = Executor::start(
            rig,
            config.limits.dt,
            config.rest.clone(),
            events.clone(),
            store.clone(),
        );
        let mut origins = vec![
            format!("http://{addr}"),
            format!("http://localhost:{}", addr.port()),
            format!("http://127.0.0.1:{}", addr.port()),
        ];
        origins.extend(config.allowed_origins.iter().cloned());
        let shared = Arc::new(Shared {
            config,
            executor,
            events,
            controller: Mutex::new(None),
            last_heartbeat: Mutex::new(Instant::now()),
            plans: Mutex::new(HashMap::new()),
            store,
            next_client: AtomicU64::new(1),
            origins,
        });
        let s = shared.clone();
        let accept = tokio::spawn(async move {
            loop {
                match listener.accept().await {
                    Ok((stream, peer)) => {
                        let _ = stream.set_nodelay(true);
                        let s = s.clone();
                        tokio::spawn(async move { handle(stream, peer, s).await });
                    }
                    Err(e) => tracing::warn!("accept failed: {e}"),
                }
            }
        });
        let s = shared.clone();
        let watchdog = tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(50));
            loop {
                tick.tick().await;
                if s.executor.state() != RigState::Streaming {
                    continue;
                }
                let late =
                    s.last_heartbeat.lock().expect("lock").elapsed() > s.config.heartbeat_timeout;
                if late {
                    tracing::warn!(
                        "heartbeats missed for {:?}: aborting, ramping to rest and venting",
                        s.config.heartbeat_timeout
                    );
                    s.executor.send(Command::Abort("heartbeats missed".into()));
                    *s.last_heartbeat.lock().expect("lock") = Instant::now();
                }
            }
        });
        Ok(Self {
            addr,
            shared,
            stream_thread: Some(thread),
            tasks: vec![accept, watchdog],
        })
    }

    /// The URL that opens the app with the token.
    pub fn url(&self) -> String {
        format!("http://{}/?token={}", self.addr, self.shared.config.token)
    }

    /// Stops streaming (ramp to rest, vent), stops serving and waits for the rig thread.
    pub async fn shutdown(mut self) {
        self.shared.executor.send(Command::Shutdown);
        for t in &self.tasks {
            t.abort();
        }
        if let Some(t) = self.stream_thread.take() {
            let _ = tokio::task::spawn_blocking(move || t.join()).await;
        }
    }
}

async fn handle(mut stream: TcpStream, peer: SocketAddr, shared: Arc<Shared>) {
    let req = match read_head(&mut stream).await {
        Ok(r) => r,
        Err((code, why)) => {
            respond(&mut stream, code, "text/plain", why.as_bytes()).await;
            return;
        }
    };
    if req.path == "/ws" {
        upgrade(stream, peer, req, shared).await;
        return;
    }
    if req.method != "GET" && req.method != "HEAD" {
        respond(&mut stream, 405, "text/plain", b"only GET is served").await;
        return;
    }
    if req.path == "/recordings" || req.path == "/recordings/" {
        let list = serde_json::json!({ "recordings": shared.store.list() });
        respond(
            &mut stream,
            200,
            "application/json",
            list.to_string().as_bytes(),
        )
        .await;
        return;
    }
    if let Some(name) = req.path.strip_prefix("/recordings/") {
        let id = name.strip_suffix(".npz").unwrap_or(name);
        match shared.store.path_of(id).and_then(|p| std::fs::read(p).ok()) {
            Some(bytes) => respond(&mut stream, 200, "application/octet-stream", &bytes).await,
            None => {
                respond(
                    &mut stream,
                    404,
                    "text/plain",
                    format!("no recording `{id}`").as_bytes(),
                )
                .await
            }
        }
        return;
    }
    match static_path(&shared.config.static_dir, &req.path)
        .and_then(|p| std::fs::read(&p).ok().map(|b| (p, b)))
    {
        Some((p, bytes)) => respond(&mut stream, 200, content_type(&p), &bytes).await,
        None => {
            respond(
                &mut stream,
                404,
                "text/plain",
                format!("not found: {}", req.path).as_bytes(),
            )
            .await
        }
    }
}

/// Checks Origin and token, then completes the WebSocket handshake.
async fn upgrade(mut stream: TcpStream, peer: SocketAddr, req: Request, shared: Arc<Shared>) {
    if !req.is_upgrade() {
        respond(
            &mut stream,
            400,
            "text/plain",
            b"/ws is the WebSocket endpoint",
        )
        .await;
        return;
    }
    if let Some(origin) = req.header("origin") {
        if !shared.origins.iter().any(|o| o == origin) {
            tracing::warn!("refused a WebSocket from {peer}: origin `{origin}` is not allowed");
            respond(
                &mut stream,
                403,
                "text/plain",
                format!("origin `{origin}` is not allowed").as_bytes(),
            )
            .await;
            return;
        }
    }
    if req.query_param("token").as_deref() != Some(shared.config.token.as_str()) {
        tracing::warn!("refused a WebSocket from {peer}: missing or wrong token");
        respond(
            &mut stream,
            401,
            "text/plain",
            b"missing or wrong access token (open the URL the bridge printed)",
        )
        .await;
        return;
    }
    let Some(key) = req.header("sec-websocket-key") else {
        respond(&mut stream, 400, "text/plain", b"missing Sec-WebSocket-Key").await;
        return;
    };
    let head = format!(
        "HTTP/1.1 101 Switching Protocols\r\nupgrade: websocket\r\nconnection: Upgrade\r\nsec-websocket-accept: {}\r\n\r\n",
        derive_accept_key(key.as_bytes())
    );
    use tokio::io::AsyncWriteExt;
    if stream.write_all(head.as_bytes()).await.is_err() {
        return;
    }
    // Frames up to 4x the message limit are read so that an oversized message gets a clear
    // `too_large` error instead of a dropped connection.
    let cfg = WebSocketConfig::default()
        .max_message_size(Some(4 * MAX_MESSAGE_BYTES))
        .max_frame_size(Some(4 * MAX_MESSAGE_BYTES));
    let ws = WebSocketStream::from_raw_socket(stream, WsRole::Server, Some(cfg)).await;
    session(ws, peer, shared).await;
}

fn error(code: ErrorCode, message: impl Into<String>) -> ServerMessage {
    ServerMessage::Error {
        code,
        message: message.into(),
    }
}

fn valid_plan_id(id: &str) -> bool {
    (1..=64).contains(&id.len())
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "_.-".contains(c))
}

async fn session(ws: WebSocketStream<TcpStream>, peer: SocketAddr, shared: Arc<Shared>) {
    let (mut sink, mut src) = ws.split();
    let id = shared.next_client.fetch_add(1, Ordering::Relaxed);
    let send = |m: ServerMessage| Message::text(encode_server(&m));
    // `hello` first, within 5 s.
    let hello = tokio::time::timeout(Duration::from_secs(5), src.next()).await;
    let role = match hello {
        Ok(Some(Ok(Message::Text(t)))) => match decode_client(t.as_str()) {
            Ok(ClientMessage::Hello { token, role }) if token == shared.config.token => role,
            Ok(ClientMessage::Hello { .. }) => {
                let _ = sink
                    .send(send(error(
                        ErrorCode::BadToken,
                        "the access token is wrong",
                    )))
                    .await;
                return;
            }
            Ok(_) => {
                let _ = sink
                    .send(send(error(
                        ErrorCode::BadToken,
                        "the first message must be `hello` with the token",
                    )))
                    .await;
                return;
            }
            Err(e) => {
                let _ = sink.send(send(error(e.code, e.message))).await;
                return;
            }
        },
        _ => {
            let _ = sink
                .send(send(error(ErrorCode::BadToken, "no `hello` within 5 s")))
                .await;
            return;
        }
    };
    let mut controls = false;
    if role == Role::Control {
        let mut c = shared.controller.lock().expect("lock");
        if c.is_none() {
            *c = Some(id);
            controls = true;
            *shared.last_heartbeat.lock().expect("lock") = Instant::now();
        }
    }
    let mut rx = shared.events.subscribe();
    if role == Role::Control && !controls {
        let _ = sink
            .send(send(error(
                ErrorCode::NotController,
                "another client controls the rig; you observe",
            )))
            .await;
    }
    let welcome = ServerMessage::Welcome {
        role: if controls {
            Role::Control
        } else {
            Role::Observe
        },
        rig: shared.executor.status(),
        limits: shared.config.limits.clone(),
    };
    if sink.send(send(welcome)).await.is_err() {
        release(&shared, id, controls);
        return;
    }
    tracing::info!(
        "client {id} ({peer}) connected as {}",
        if controls { "controller" } else { "observer" }
    );
    loop {
        tokio::select! {
            msg = src.next() => match msg {
                Some(Ok(Message::Text(t))) => {
                    for reply in on_message(&shared, controls, t.as_str()) {
                        if sink.send(send(reply)).await.is_err() {
                            break;
                        }
                    }
                }
                Some(Ok(Message::Binary(_))) => {
                    let _ = sink.send(send(error(ErrorCode::BadMessage, "binary frames are not part of the protocol; send JSON text"))).await;
                }
                Some(Ok(Message::Close(_))) | None => break,
                Some(Ok(_)) => {}
                Some(Err(e)) => {
                    let code = if e.to_string().to_lowercase().contains("size") { ErrorCode::TooLarge } else { ErrorCode::BadMessage };
                    tracing::warn!("client {id}: {e}");
                    let _ = sink.send(send(error(code, format!("websocket: {e}")))).await;
                    break;
                }
            },
            ev = rx.recv() => match ev {
                Ok(text) => {
                    if sink.send(Message::text(text.to_string())).await.is_err() {
                        break;
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => tracing::warn!("client {id} is slow: skipped {n} messages"),
                Err(broadcast::error::RecvError::Closed) => break,
            },
        }
    }
    release(&shared, id, controls);
    tracing::info!("client {id} ({peer}) disconnected");
}

fn release(shared: &Shared, id: u64, controls: bool) {
    if !controls {
        return;
    }
    let mut c = shared.controller.lock().expect("lock");
    if *c == Some(id) {
        *c = None;
        if matches!(shared.executor.state(), RigState::Streaming) {
            tracing::warn!("the controlling client is gone: aborting, ramping to rest and venting");
            shared
                .executor
                .send(Command::Abort("controlling client lost".into()));
        }
    }
}

fn on_message(shared: &Shared, controls: bool, text: &str) -> Vec<ServerMessage> {
    let msg = match decode_client(text) {
        Ok(m) => m,
        Err(e) => {
            tracing::warn!("refused a message: {}", e.message);
            return vec![error(e.code, e.message)];
        }
    };
    let needs_control = !matches!(
        msg,
        ClientMessage::Heartbeat { .. } | ClientMessage::Hello { .. }
    );
    if needs_control && !controls {
        return vec![error(
            ErrorCode::NotController,
            "observers cannot upload, execute, abort or vent",
        )];
    }
    let limits = &shared.config.limits;
    match msg {
        ClientMessage::Hello { .. } => vec![error(
            ErrorCode::BadMessage,
            "already authenticated; `hello` comes once",
        )],
        ClientMessage::Heartbeat { .. } => {
            if controls {
                *shared.last_heartbeat.lock().expect("lock") = Instant::now();
            }
            vec![]
        }
        ClientMessage::UploadPlan {
            plan_id,
            dt,
            pressures,
        } => {
            if !valid_plan_id(&plan_id) {
                return vec![error(
                    ErrorCode::BadMessage,
                    format!(
                        "plan id `{}` must be 1-64 characters of [A-Za-z0-9_.-]",
                        plan_id.chars().take(80).collect::<String>()
                    ),
                )];
            }
            let mut violations = validate_plan(&pressures, dt, limits, &shared.config.rest);
            violations.truncate(100);
            let ok = violations.is_empty();
            // Stored as uploaded; `execute` validates again (dt is part of the check). A plan
            // of another dt is not stored, and it replaces an earlier plan of that id all the
            // same: `execute` must never stream the old plan after a rejected re-upload.
            let mut plans = shared.plans.lock().expect("lock");
            if (dt - limits.dt).abs() <= 1e-9 {
                plans.insert(plan_id.clone(), pressures);
            } else {
                plans.remove(&plan_id);
            }
            drop(plans);
            vec![ServerMessage::Validation {
                plan_id,
                ok,
                violations,
            }]
        }
        ClientMessage::Validate { plan_id } => {
            match shared.plans.lock().expect("lock").get(&plan_id) {
                Some(p) => {
                    let mut violations = validate_plan(p, limits.dt, limits, &shared.config.rest);
                    violations.truncate(100);
                    vec![ServerMessage::Validation {
                        plan_id,
                        ok: violations.is_empty(),
                        violations,
                    }]
                }
                None => vec![error(
                    ErrorCode::UnknownPlan,
                    format!("no plan `{plan_id}` was uploaded"),
                )],
            }
        }
        ClientMessage::Execute { plan_id } => {
            let Some(plan) = shared.plans.lock().expect("lock").get(&plan_id).cloned() else {
                return vec![error(
                    ErrorCode::UnknownPlan,
                    format!("no plan `{plan_id}` was uploaded"),
                )];
            };
            let mut violations = validate_plan(&plan, limits.dt, limits, &shared.config.rest);
            if !violations.is_empty() {
                violations.truncate(100);
                let n = violations.len();
                return vec![
                    ServerMessage::Validation {
                        plan_id: plan_id.clone(),
                        ok: false,
                        violations,
                    },
                    error(
                        ErrorCode::PlanRejected,
                        format!(
                            "plan `{plan_id}` violates the rig's limits ({n} violations); nothing was sent"
                        ),
                    ),
                ];
            }
            match shared.executor.state() {
                RigState::Idle => {}
                RigState::Disconnected => {
                    return vec![error(
                        ErrorCode::RigFailure,
                        "the rig is disconnected; restart the bridge",
                    )];
                }
                _ => return vec![error(ErrorCode::Busy, "a plan is already streaming")],
            }
            *shared.last_heartbeat.lock().expect("lock") = Instant::now();
            shared.executor.send(Command::Execute {
                plan_id,
                pressures: plan,
            });
            vec![]
        }
        ClientMessage::Abort => {
            shared
                .executor
                .send(Command::Abort("abort requested".into()));
            vec![]
        }
        ClientMessage::Vent => {
            shared.executor.send(Command::Vent);
            vec![]
        }
    }
}
