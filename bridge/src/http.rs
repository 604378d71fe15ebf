//! HTTP on the wire, the little the bridge needs: read one request head (httparse, with a
//! deadline), write a response, stream a file in chunks with a deadline per chunk. What is
//! served where lives in [`crate::routes`].
//!
//! Hand-written rather than axum + tower-http: the bridge serves GET of files and one
//! upgrade whose checks (Host, Origin, token) must run on the raw request before the
//! WebSocket exists; axum's `ws` feature pins another tokio-tungstenite (0.29) than ours
//! (0.30), and the bounds that matter here (head deadline, chunked writes with a deadline,
//! a connection cap at accept) are a few lines each. Revisit with precompressed assets.

use std::path::{Component, Path, PathBuf};
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::time::timeout;

/// Longest accepted request head.
pub const MAX_HEAD: usize = 16 * 1024;
/// Each chunk of a response must be taken by the client within this: a client that stops
/// reading is dropped, and memory per connection stays one chunk.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(10);
/// Files are sent in chunks of this size (read from disk as they go, never whole).
pub const CHUNK: usize = 64 * 1024;

/// A parsed request head.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    /// Method.
    pub method: String,
    /// Path without the query.
    pub path: String,
    /// Query string (without `?`).
    pub query: String,
    /// Headers, names lower-case.
    pub headers: Vec<(String, String)>,
}

impl Request {
    /// A header's value.
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    /// A query parameter's value, percent-decoded (the project's one parser).
    pub fn query_param(&self, name: &str) -> Option<String> {
        scr_core::query::param(&self.query, name)
    }

    /// Whether this asks for a WebSocket upgrade.
    pub fn is_upgrade(&self) -> bool {
        self.header("upgrade")
            .is_some_and(|v| v.eq_ignore_ascii_case("websocket"))
    }
}

/// Reads and parses a request head, which must arrive whole within `limit` (a client that
/// opens a connection and says nothing holds its slot at most that long); `Err` carries
/// the HTTP status and reason.
pub async fn read_head(stream: &mut TcpStream, limit: Duration) -> Result<Request, (u16, String)> {
    match timeout(limit, read_head_now(stream)).await {
        Ok(r) => r,
        Err(_) => Err((408, format!("no complete request head within {limit:?}"))),
    }
}

async fn read_head_now(stream: &mut TcpStream) -> Result<Request, (u16, String)> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 2048];
    loop {
        let n = stream
            .read(&mut chunk)
            .await
            .map_err(|e| (400, format!("read: {e}")))?;
        if n == 0 {
            return Err((
                400,
                "connection closed before the request head ended".into(),
            ));
        }
        buf.extend_from_slice(&chunk[..n]);
        let mut headers = [httparse::EMPTY_HEADER; 64];
        let mut req = httparse::Request::new(&mut headers);
        match req.parse(&buf) {
            Ok(httparse::Status::Complete(_)) => {
                let target = req.path.unwrap_or("/");
                let (path, query) = target.split_once('?').unwrap_or((target, ""));
                return Ok(Request {
                    method: req.method.unwrap_or("GET").to_owned(),
                    path: path.to_owned(),
                    query: query.to_owned(),
                    headers: req
                        .headers
                        .iter()
                        .map(|h| {
                            (
                                h.name.to_ascii_lowercase(),
                                String::from_utf8_lossy(h.value).into_owned(),
                            )
                        })
                        .collect(),
                });
            }
            Ok(httparse::Status::Partial) if buf.len() < MAX_HEAD => {}
            Ok(httparse::Status::Partial) => return Err((431, "request head too large".into())),
            Err(e) => return Err((400, format!("bad request: {e}"))),
        }
    }
}

fn head(status: u16, content_type: &str, len: u64) -> String {
    let reason = match status {
        200 => "OK",
        400 => "Bad Request",
        401 => "Unauthorized",
        403 => "Forbidden",
        404 => "Not Found",
        405 => "Method Not Allowed",
        408 => "Request Timeout",
        421 => "Misdirected Request",
        431 => "Request Header Fields Too Large",
        503 => "Service Unavailable",
        _ => "Error",
    };
    format!(
        "HTTP/1.1 {status} {reason}\r\ncontent-type: {content_type}\r\ncontent-length: {len}\r\ncache-control: no-store\r\nx-content-type-options: nosniff\r\nconnection: close\r\n\r\n"
    )
}

/// Writes all of `bytes` within [`WRITE_TIMEOUT`]; false if the client did not take them.
async fn write_timed(stream: &mut TcpStream, bytes: &[u8]) -> bool {
    matches!(timeout(WRITE_TIMEOUT, stream.write_all(bytes)).await, Ok(Ok(())))
}

/// Writes a complete small response and closes.
pub async fn respond(stream: &mut TcpStream, status: u16, content_type: &str, body: &[u8]) {
    let h = head(status, content_type, body.len() as u64);
    if write_timed(stream, h.as_bytes()).await && write_timed(stream, body).await {
        let _ = timeout(WRITE_TIMEOUT, stream.shutdown()).await;
    }
}

/// Streams a file (or only its head, for HEAD) in [`CHUNK`]s, each with its deadline, and
/// closes. Returns false if the file could not be opened (nothing was written then).
pub async fn send_file(stream: &mut TcpStream, path: &Path, head_only: bool) -> bool {
    let Ok(mut file) = tokio::fs::File::open(path).await else {
        return false;
    };
    let Ok(meta) = file.metadata().await else {
        return false;
    };
    if !write_timed(stream, head(200, content_type(path), meta.len()).as_bytes()).await {
        return true;
    }
    if !head_only {
        let mut buf = vec![0u8; CHUNK];
        loop {
            match file.read(&mut buf).await {
                Ok(0) => break,
                Ok(n) if write_timed(stream, &buf[..n]).await => {}
                // A slow or gone client, or a read error mid-file: drop the connection.
                _ => return true,
            }
        }
    }
    let _ = timeout(WRITE_TIMEOUT, stream.shutdown()).await;
    true
}

/// The content type of a static file.
pub fn content_type(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "html" => "text/html; charset=utf-8",
        "js" => "text/javascript",
        "wasm" => "application/wasm",
        "css" => "text/css",
        "json" => "application/json",
        "png" => "image/png",
        "svg" => "image/svg+xml",
        "csv" => "text/csv",
        "npz" => "application/octet-stream",
        _ => "application/octet-stream",
    }
}

/// Maps a URL path to a file under `root`, refusing anything that leaves it.
pub fn static_path(root: &Path, url: &str) -> Option<PathBuf> {
    let rel = url.trim_start_matches('/');
    let rel = if rel.is_empty() { "index.html" } else { rel };
    let p = Path::new(rel);
    if p.components().any(|c| !matches!(c, Component::Normal(_))) {
        return None;
    }
    let full = root.join(p);
    let full = if full.is_dir() {
        full.join("index.html")
    } else {
        full
    };
    full.is_file().then_some(full)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn static_paths_stay_inside_the_root() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("index.html"), "x").unwrap();
        assert_eq!(
            static_path(dir.path(), "/"),
            Some(dir.path().join("index.html"))
        );
        assert_eq!(static_path(dir.path(), "/../etc/passwd"), None);
        assert_eq!(static_path(dir.path(), "/a/../../x"), None);
        assert_eq!(static_path(dir.path(), "/missing.js"), None);
    }
}
