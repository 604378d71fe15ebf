//! What is served where on the bridge's one port, for one connection:
//!
//! * every request must name this bridge in `Host` (421 otherwise: a DNS-rebinding page
//!   reaches the port under a name it controls, never under ours);
//! * `/ws`: the WebSocket, after the Origin and token checks ([`crate::session`]);
//! * `/probe`: what a page on another site needs to explain a refused WebSocket (browsers
//!   hide the upgrade's status from scripts): this bridge's protocol version and whether the
//!   asking page's Origin is allowed; readable from any origin (CORS), it tells nothing else;
//! * `/recordings` (list) and `/recordings/<id>.npz`: behind the token (`?token=` or
//!   `Authorization: Bearer`), as they hold camera frames and pressures;
//! * anything else: a file of the app, streamed from disk, at most
//!   [`crate::config::BridgeConfig::max_transfers`] at once (503 beyond), revalidated by ETag
//!   and gzip-encoded where `app/build.sh` left a `.gz` beside it.

use std::net::SocketAddr;
use std::sync::Arc;

use tokio::net::TcpStream;

use crate::admission::Ticket;
use crate::http::{Caching, FileAsk, Request, read_head_heard, respond, respond_with, send_file, static_path};
use crate::session;
use crate::state::Shared;

/// Serves one accepted connection; `slot` is its place under the connection caps, held
/// until the response is written (or handed to the session's own slot on upgrade). A
/// connection still reading its head when a newer one needs the place is closed.
pub async fn handle(mut stream: TcpStream, peer: SocketAddr, shared: Arc<Shared>, mut slot: Ticket) {
    let hearing = slot.hearing();
    let heard = move || hearing.heard();
    let req = tokio::select! {
        r = read_head_heard(&mut stream, shared.config.request_timeout, &heard) => match r {
            Ok(r) => r,
            Err((code, why)) => return respond(&mut stream, code, "text/plain", why.as_bytes()).await,
        },
        _ = &mut slot.evicted => {
            tracing::debug!("closed {peer}: its request head was the slowest when a new connection came");
            return;
        }
    };
    slot.head_read();
    if !shared.host_allowed(req.header("host")) {
        let host = req.header("host").unwrap_or("(none)");
        tracing::warn!("refused a request from {peer} for Host `{host}`");
        let why = format!("Host `{host}` is not this bridge (start it with --allow-host to add a name)");
        return respond(&mut stream, 421, "text/plain", why.as_bytes()).await;
    }
    if req.path == "/ws" {
        return session::upgrade(stream, peer, req, shared, slot).await;
    }
    if req.path == "/probe" {
        return probe(&mut stream, &req, &shared).await;
    }
    if req.method != "GET" && req.method != "HEAD" {
        return respond(&mut stream, 405, "text/plain", b"only GET is served").await;
    }
    if req.path == "/recordings" || req.path.starts_with("/recordings/") {
        return recordings(&mut stream, &req, &shared).await;
    }
    let Ok(_transfer) = shared.transfer_slots.clone().try_acquire_owned() else {
        let why = format!(
            "{} downloads are running, the most this bridge serves at once; retry",
            shared.config.max_transfers
        );
        return respond(&mut stream, 503, "text/plain", why.as_bytes()).await;
    };
    let sent = match static_path(&shared.config.static_dir, &req.path) {
        Some(p) => send_file(&mut stream, &p, &FileAsk::of(&req), Caching::Revalidate).await,
        None => false,
    };
    if !sent {
        let why = format!("not found: {}", req.path);
        respond(&mut stream, 404, "text/plain", why.as_bytes()).await;
    }
}

/// The token of a request: `?token=` or `Authorization: Bearer <token>`.
fn request_token(req: &Request) -> Option<String> {
    req.query_param("token").or_else(|| {
        req.header("authorization")
            .and_then(|a| a.strip_prefix("Bearer "))
            .map(|t| t.trim().to_owned())
    })
}

/// The recordings list and files, for holders of the token.
async fn recordings(stream: &mut TcpStream, req: &Request, shared: &Shared) {
    if !shared.token_ok(request_token(req).as_deref()) {
        let why = b"recordings need the access token (?token=... as in the URL the bridge printed)";
        return respond(stream, 401, "text/plain", why).await;
    }
    let name = req.path.trim_start_matches("/recordings").trim_start_matches('/');
    if name.is_empty() {
        let list = serde_json::json!({ "recordings": shared.store.list() });
        return respond(stream, 200, "application/json", list.to_string().as_bytes()).await;
    }
    let id = name.strip_suffix(".npz").unwrap_or(name);
    let sent = match shared.store.path_of(id) {
        Some(p) => send_file(stream, &p, &FileAsk::of(req), Caching::NoStore).await,
        None => false,
    };
    if !sent {
        respond(stream, 404, "text/plain", format!("no recording `{id}`").as_bytes()).await;
    }
}

/// `/probe`: the protocol version and whether the asking Origin may open the WebSocket, for
/// any page (`Access-Control-Allow-Origin: *`); answers the CORS and local-network-access
/// preflight (`OPTIONS`) that a public page's request to a lab address triggers.
async fn probe(stream: &mut TcpStream, req: &Request, shared: &Shared) {
    let origin = req.header("origin");
    let allowed = origin.is_none_or(|o| shared.origins.iter().any(|a| a == o));
    let cors = vec![
        "access-control-allow-origin: *".to_owned(),
        "access-control-allow-methods: GET".to_owned(),
        "access-control-allow-private-network: true".to_owned(),
    ];
    if req.method == "OPTIONS" {
        return respond_with(stream, 204, "text/plain", b"", &cors).await;
    }
    let body = serde_json::json!({
        "bridge": "scr-bridge",
        "protocol_version": scr_core::protocol::PROTOCOL_VERSION,
        "origin": origin,
        "origin_allowed": allowed,
    })
    .to_string();
    respond_with(stream, 200, "application/json", body.as_bytes(), &cors).await
}
