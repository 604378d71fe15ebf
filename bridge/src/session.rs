//! One WebSocket client from upgrade to goodbye: the Origin and token checks before the
//! upgrade, `hello` (token and role), the message loop (commands in [`crate::cmd`], events
//! out), and the release of control when the client goes, which stops its run at the next
//! step.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use futures_util::stream::{SplitSink, SplitStream};
use futures_util::{SinkExt, StreamExt};
use tokio::io::AsyncWriteExt;
use tokio::net::TcpStream;
use tokio::sync::broadcast;
use tokio_tungstenite::WebSocketStream;
use tokio_tungstenite::tungstenite::handshake::derive_accept_key;
use tokio_tungstenite::tungstenite::protocol::{Role as WsRole, WebSocketConfig};
use tokio_tungstenite::tungstenite::{Error as WsError, Message};

use crate::cmd::{self, error};
use crate::http::{Request, respond};
use crate::plans::PlanStore;
use crate::protocol::{ClientMessage, ErrorCode, MAX_MESSAGE_BYTES, Role, ServerMessage, decode_client, encode_server};
use crate::state::Shared;

/// `hello` must come within this after the upgrade.
pub const HELLO_TIMEOUT: Duration = Duration::from_secs(5);
/// A message to a client must be taken within this; a client that stops reading (frozen
/// tab, dead network) is dropped instead of holding its session and memory.
pub const SEND_TIMEOUT: Duration = Duration::from_secs(5);

/// A session's socket, read under the budget of messages on their way in.
type Socket = crate::budget::Metered<TcpStream>;
type Sink = SplitSink<WebSocketStream<Socket>, Message>;
type Source = SplitStream<WebSocketStream<Socket>>;

/// Checks Origin and token, takes a session slot, completes the WebSocket handshake and runs
/// the session. `slot` (the connection's place under the cap) is given back on upgrade.
pub async fn upgrade(
    mut stream: TcpStream,
    peer: SocketAddr,
    req: Request,
    shared: Arc<Shared>,
    slot: crate::admission::Ticket,
) {
    if let Err((code, why)) = check(&req, &shared, peer) {
        return respond(&mut stream, code, "text/plain", why.as_bytes()).await;
    }
    let Ok(session_slot) = shared.session_slots.clone().try_acquire_owned() else {
        let why = format!(
            "{} clients are connected, the most this bridge serves",
            shared.config.max_sessions
        );
        return respond(&mut stream, 503, "text/plain", why.as_bytes()).await;
    };
    let Some(key) = req.header("sec-websocket-key") else {
        return respond(&mut stream, 400, "text/plain", b"missing Sec-WebSocket-Key").await;
    };
    let head = format!(
        "HTTP/1.1 101 Switching Protocols\r\nupgrade: websocket\r\nconnection: Upgrade\r\nsec-websocket-accept: {}\r\n\r\n",
        derive_accept_key(key.as_bytes())
    );
    if !matches!(
        tokio::time::timeout(SEND_TIMEOUT, stream.write_all(head.as_bytes())).await,
        Ok(Ok(()))
    ) {
        return;
    }
    drop(slot);
    // Frames and messages are read up to the protocol's limit and no further: a larger one
    // ends the session with `too_large` (tungstenite's capacity error), unread.
    let cfg = WebSocketConfig::default()
        .max_message_size(Some(MAX_MESSAGE_BYTES))
        .max_frame_size(Some(MAX_MESSAGE_BYTES));
    let share = crate::budget::Share::new();
    let ws = WebSocketStream::from_raw_socket(
        crate::budget::Metered::new(stream, share.clone()),
        WsRole::Server,
        Some(cfg),
    )
    .await;
    run(ws, peer, shared, share).await;
    drop(session_slot);
}

/// The checks before an upgrade: an allowed Origin (if the client sent one: browsers
/// always do) and the token in the URL.
fn check(req: &Request, shared: &Shared, peer: SocketAddr) -> Result<(), (u16, String)> {
    if !req.is_upgrade() {
        return Err((400, "/ws is the WebSocket endpoint".into()));
    }
    if let Some(origin) = req.header("origin")
        && !shared.origins.iter().any(|o| o == origin)
    {
        tracing::warn!("refused a WebSocket from {peer}: origin `{origin}` is not allowed");
        return Err((
            403,
            format!("origin `{origin}` is not allowed (start the bridge with --allow-origin {origin} to allow it)"),
        ));
    }
    if !shared.token_ok(req.query_param("token").as_deref()) {
        tracing::warn!("refused a WebSocket from {peer}: missing or wrong token");
        return Err((
            401,
            "missing or wrong access token (open the URL the bridge printed)".into(),
        ));
    }
    Ok(())
}

/// Sends one message within [`SEND_TIMEOUT`]; false if the client is gone or too slow.
async fn send(sink: &mut Sink, msg: Message) -> bool {
    matches!(tokio::time::timeout(SEND_TIMEOUT, sink.send(msg)).await, Ok(Ok(())))
}

fn text(m: &ServerMessage) -> Message {
    Message::text(encode_server(m))
}

/// `hello` with the right token within [`HELLO_TIMEOUT`], or the refusal to send.
async fn hello(src: &mut Source, shared: &Shared) -> Result<Role, ServerMessage> {
    let first = tokio::time::timeout(HELLO_TIMEOUT, src.next()).await;
    let Ok(Some(Ok(Message::Text(t)))) = first else {
        return Err(error(ErrorCode::BadToken, "no `hello` within 5 s"));
    };
    match decode_client(t.as_str()) {
        Ok(ClientMessage::Hello { token, role }) if shared.token_ok(Some(&token)) => Ok(role),
        Ok(ClientMessage::Hello { .. }) => Err(error(ErrorCode::BadToken, "the access token is wrong")),
        Ok(_) => Err(error(
            ErrorCode::BadToken,
            "the first message must be `hello` with the token",
        )),
        Err(e) => Err(error(e.code, e.message)),
    }
}

/// One authenticated client: hello, welcome, then messages and events until it leaves.
async fn run(ws: WebSocketStream<Socket>, peer: SocketAddr, shared: Arc<Shared>, share: Arc<crate::budget::Share>) {
    let (mut sink, mut src) = ws.split();
    let id = shared.new_session_id();
    let role = match hello(&mut src, &shared).await {
        Ok(r) => r,
        Err(refusal) => {
            send(&mut sink, text(&refusal)).await;
            return;
        }
    };
    let controls = role == Role::Control && shared.control.claim(id);
    let mut rx = shared.events.subscribe();
    if role == Role::Control && !controls {
        let m = error(ErrorCode::NotController, "another client controls the rig; you observe");
        send(&mut sink, text(&m)).await;
    }
    let welcome = ServerMessage::Welcome {
        role: if controls { Role::Control } else { Role::Observe },
        rig: Box::new(shared.executor.status()),
        limits: shared.config.limits.clone(),
        frame: shared.config.frame,
        actuator: shared.config.actuator.clone().map(Box::new),
        model_speeds: shared.config.model_speeds.clone(),
        model_speed_digests: shared.config.model_speed_digests.clone(),
    };
    if send(&mut sink, text(&welcome)).await {
        tracing::info!(
            "client {id} ({peer}) connected as {}",
            if controls { "controller" } else { "observer" }
        );
        let mut plans = PlanStore::default();
        share.message_done();
        share.set_controls(controls);
        if serve(&mut sink, &mut src, &mut rx, &shared, &share, id, &mut plans).await == End::Linger {
            // The session is over: control (and with it a running plan) goes before the
            // drain, not after its up to 2 s.
            release(&shared, id, peer);
            linger(sink, src).await;
        }
    }
    release(&shared, id, peer);
    tracing::info!("client {id} ({peer}) disconnected");
}

/// Gives up the session's control, synchronously: the streaming thread checks it before every
/// step, so a running plan stops at the next one.
fn release(shared: &Shared, id: u64, peer: SocketAddr) {
    if shared.control.release(id) {
        tracing::info!("client {id} ({peer}) gave up control");
    }
}

/// Why an idle controller loses control, if it does: no heartbeat, or its socket not
/// answering pings, for [`crate::config::BridgeConfig::idle_control_timeout`]. A streaming
/// run's controller is watched by the streaming thread at every step instead.
fn idle_lapse(shared: &Shared) -> Option<String> {
    if shared.executor.state() != crate::protocol::RigState::Idle {
        return None;
    }
    let limit = shared.config.idle_control_timeout;
    if shared.control.since_beat() > limit {
        return Some(format!("no heartbeat for {:.1} s", limit.as_secs_f64()));
    }
    (shared.control.since_pong() > limit).then(|| {
        format!(
            "no answer to pings for {:.1} s: the client does not read",
            limit.as_secs_f64()
        )
    })
}

/// How a session's loop ended.
#[derive(Debug, PartialEq)]
enum End {
    /// The client left, or stopped reading.
    Closed,
    /// The client broke the framing (e.g. a message over the limit) while still sending: our
    /// error was sent, the rest of its message must be drained before closing.
    Linger,
}

/// A lingering close: after the error, our side is shut and what the client still sends is
/// read and dropped (for at most 2 s and 64 MB), so the kernel does not answer its unread
/// bytes with a reset that would destroy the error message before the client reads it.
async fn linger(sink: Sink, src: Source) {
    let Ok(mut ws) = sink.reunite(src) else { return };
    let tcp = ws.get_mut().inner_mut();
    let _ = tcp.shutdown().await;
    let mut buf = vec![0u8; 64 * 1024];
    let mut total = 0usize;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
    use tokio::io::AsyncReadExt;
    while total < 64 << 20 {
        match tokio::time::timeout_at(deadline, tcp.read(&mut buf)).await {
            Ok(Ok(n)) if n > 0 => total += n,
            _ => break,
        }
    }
}

/// The message loop: client messages through [`cmd::apply`], events out, until either side
/// ends or a message breaks the protocol's framing.
async fn serve(
    sink: &mut Sink,
    src: &mut Source,
    rx: &mut broadcast::Receiver<Arc<str>>,
    shared: &Shared,
    share: &crate::budget::Share,
    id: u64,
    plans: &mut PlanStore,
) -> End {
    let mut ping = tokio::time::interval(crate::config::PING_PERIOD);
    ping.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut pings = 0u64;
    let mut closing = shared.closing.subscribe();
    loop {
        tokio::select! {
            _ = closing.changed() => {
                while let Ok(t) = rx.try_recv() {
                    if !send(sink, Message::text(t.to_string())).await {
                        return End::Closed;
                    }
                }
                let bye = tokio_tungstenite::tungstenite::protocol::CloseFrame {
                    code: tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode::Away,
                    reason: "the bridge is shutting down".into(),
                };
                send(sink, Message::Close(Some(bye))).await;
                return End::Closed;
            }
            _ = ping.tick() => {
                // Only the controller sends large messages.
                share.set_controls(shared.control.is(id));
                if !shared.control.is(id) {
                    continue;
                }
                if let Some(why) = idle_lapse(shared) {
                    shared.control.release(id);
                    tracing::warn!("client {id}: {why}");
                    let m = error(ErrorCode::NotController, format!("control released: {why}; reconnect to control the rig"));
                    if !send(sink, text(&m)).await {
                        return End::Closed;
                    }
                    continue;
                }
                pings += 1;
                if !send(sink, Message::Ping(pings.to_be_bytes().to_vec().into())).await {
                    return End::Closed;
                }
            }
            msg = src.next() => match share.taken(msg) {
                Some(Ok(Message::Text(t))) => {
                    let replies = match decode_client(t.as_str()) {
                        Ok(m) => cmd::apply(m, &mut cmd::Context { shared, session: id, plans }),
                        Err(e) => {
                            tracing::warn!("client {id}: refused a message: {}", e.message);
                            // A refused re-upload must not leave the older plan under its id.
                            let message = match crate::protocol::refused_upload(t.as_str()) {
                                Some(forgotten) => {
                                    plans.forget(forgotten.as_deref());
                                    let what = forgotten.map_or("every plan of this session".into(), |p| format!("plan `{}`", p.chars().take(64).collect::<String>()));
                                    format!("{}; the upload was refused, so {what} is forgotten: upload it again", e.message)
                                }
                                None => e.message,
                            };
                            vec![error(e.code, message)]
                        }
                    };
                    for reply in replies {
                        if !send(sink, text(&reply)).await {
                            return End::Closed;
                        }
                    }
                }
                Some(Ok(Message::Binary(_))) => {
                    let m = error(ErrorCode::BadMessage, "binary frames are not part of the protocol; send JSON text");
                    if !send(sink, text(&m)).await {
                        return End::Closed;
                    }
                }
                Some(Ok(Message::Close(_))) | None => return End::Closed,
                Some(Ok(Message::Pong(_))) => {
                    if shared.control.is(id) {
                        shared.control.pong();
                    }
                }
                Some(Ok(_)) => {}
                Some(Err(e)) => {
                    tracing::warn!("client {id}: {e}");
                    let (code, why) = match e {
                        WsError::Capacity(_) => (ErrorCode::TooLarge, format!("websocket: {e}; a message exceeds the limit of {MAX_MESSAGE_BYTES} bytes")),
                        // `budget::Metered`'s refusal of a large message from a client not in control.
                        WsError::Io(io) if io.kind() == std::io::ErrorKind::InvalidData => {
                            (ErrorCode::TooLarge, format!("{io}: a message exceeds the limit of {} KiB for a client not in control", crate::budget::OBSERVER_BYTES / 1024))
                        }
                        _ => (ErrorCode::BadMessage, format!("websocket: {e}")),
                    };
                    send(sink, text(&error(code, why))).await;
                    return End::Linger;
                }
            },
            ev = rx.recv() => match ev {
                Ok(t) => {
                    if !send(sink, Message::text(t.to_string())).await {
                        tracing::warn!("client {id} does not read: dropped");
                        return End::Closed;
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => tracing::warn!("client {id} is slow: skipped {n} messages"),
                Err(broadcast::error::RecvError::Closed) => return End::Closed,
            },
        }
    }
}
