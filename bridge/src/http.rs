//! HTTP on the wire, the little the bridge needs: read one request head (httparse, with a
//! deadline), write a response, stream a file in chunks with a deadline per chunk. What is
//! served where lives in [`crate::routes`].
//!
//! Hand-written rather than axum + tower-http: the bridge serves GET of files and one
//! upgrade whose checks (Host, Origin, token) must run on the raw request before the
//! WebSocket exists; axum's `ws` feature pins another tokio-tungstenite (0.29) than ours
//! (0.30), and the bounds that matter here (head deadline, chunked writes with a deadline,
//! a connection cap at accept) are a few lines each. Precompressed assets are one sibling
//! file (`x.wasm.gz`, written by `app/build.sh`) chosen by `Accept-Encoding`, and caching is
//! one ETag from the file's length and time: still a few lines each.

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
    /// HTTP method, as sent (`GET`, `OPTIONS`, ...).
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
        self.headers.iter().find(|(n, _)| n == name).map(|(_, v)| v.as_str())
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
    read_head_heard(stream, limit, &|| {}).await
}

/// [`read_head`], calling `heard` whenever bytes of the head arrive (the caps evict the
/// longest silent head, `crate::admission`).
pub async fn read_head_heard(
    stream: &mut TcpStream,
    limit: Duration,
    heard: &(dyn Fn() + Sync),
) -> Result<Request, (u16, String)> {
    match timeout(limit, read_head_now(stream, heard)).await {
        Ok(r) => r,
        Err(_) => Err((408, format!("no complete request head within {limit:?}"))),
    }
}

async fn read_head_now(stream: &mut TcpStream, heard: &(dyn Fn() + Sync)) -> Result<Request, (u16, String)> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 2048];
    loop {
        let n = stream.read(&mut chunk).await.map_err(|e| (400, format!("read: {e}")))?;
        if n == 0 {
            return Err((400, "connection closed before the request head ended".into()));
        }
        heard();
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

fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        204 => "No Content",
        304 => "Not Modified",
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
    }
}

/// A response head: status, type, length and any `extra` header lines (`name: value`).
/// Without a `cache-control` among `extra` the response is `no-store` (messages, errors).
pub fn head_with(status: u16, content_type: &str, len: u64, extra: &[String]) -> String {
    let mut h = format!(
        "HTTP/1.1 {status} {}\r\ncontent-type: {content_type}\r\ncontent-length: {len}\r\n",
        reason(status)
    );
    if !extra.iter().any(|l| l.starts_with("cache-control:")) {
        h.push_str("cache-control: no-store\r\n");
    }
    for line in extra {
        h.push_str(line);
        h.push_str("\r\n");
    }
    h.push_str("x-content-type-options: nosniff\r\nconnection: close\r\n\r\n");
    h
}

/// Writes all of `bytes` within [`WRITE_TIMEOUT`]; false if the client did not take them.
async fn write_timed(stream: &mut TcpStream, bytes: &[u8]) -> bool {
    matches!(timeout(WRITE_TIMEOUT, stream.write_all(bytes)).await, Ok(Ok(())))
}

/// Writes a complete small response and closes.
pub async fn respond(stream: &mut TcpStream, status: u16, content_type: &str, body: &[u8]) {
    respond_with(stream, status, content_type, body, &[]).await
}

/// Writes a complete small response with `extra` header lines and closes.
pub async fn respond_with(stream: &mut TcpStream, status: u16, content_type: &str, body: &[u8], extra: &[String]) {
    let h = head_with(status, content_type, body.len() as u64, extra);
    if write_timed(stream, h.as_bytes()).await && write_timed(stream, body).await {
        let _ = timeout(WRITE_TIMEOUT, stream.shutdown()).await;
    }
}

/// How a served file may be kept by the browser.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Caching {
    /// Never stored (recordings: camera frames behind the token).
    NoStore,
    /// Kept, revalidated on every use by its ETag (the app's files and models: a second
    /// visit costs a 304 per file, and a changed file is fetched at once).
    Revalidate,
}

/// What a file request asks beyond the path: HEAD, the encodings it accepts, the ETag the
/// browser already holds.
#[derive(Clone, Debug, Default)]
pub struct FileAsk<'a> {
    /// A `HEAD` request: answer with the headers of the `GET`, no body.
    pub head_only: bool,
    /// The client accepts gzip (`Accept-Encoding`).
    pub gzip: bool,
    /// `If-None-Match`.
    pub if_none_match: Option<&'a str>,
}

impl<'a> FileAsk<'a> {
    /// The ask of a request.
    pub fn of(req: &'a Request) -> Self {
        Self {
            head_only: req.method == "HEAD",
            gzip: accepts_gzip(req.header("accept-encoding")),
            if_none_match: req.header("if-none-match"),
        }
    }
}

/// Whether an `Accept-Encoding` value accepts gzip (and does not refuse it with `q=0`).
pub fn accepts_gzip(value: Option<&str>) -> bool {
    value.unwrap_or("").split(',').any(|part| {
        let mut it = part.split(';').map(str::trim);
        let name = it.next().unwrap_or("");
        let refused = it.any(|p| p.replace(' ', "") == "q=0" || p.replace(' ', "") == "q=0.0");
        (name.eq_ignore_ascii_case("gzip") || name == "*") && !refused
    })
}

/// The file to send for `path`: its gzip sibling where the client takes gzip and the sibling
/// is at least as new as the file (a stale `.gz` is never served), else the file itself.
async fn pick_encoding(path: &Path, gzip: bool) -> Option<(PathBuf, std::fs::Metadata, bool)> {
    let meta = tokio::fs::metadata(path).await.ok()?;
    if gzip {
        let mut gz = path.as_os_str().to_owned();
        gz.push(".gz");
        let gz = PathBuf::from(gz);
        if let Ok(gm) = tokio::fs::metadata(&gz).await
            && gm.is_file()
            && matches!((gm.modified(), meta.modified()), (Ok(a), Ok(b)) if a >= b)
        {
            return Some((gz, gm, true));
        }
    }
    Some((path.to_owned(), meta, false))
}

/// An ETag from what the file is: length, modification time and encoding.
fn etag(meta: &std::fs::Metadata, gzip: bool) -> String {
    let t = meta
        .modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos());
    format!("\"{:x}-{:x}{}\"", meta.len(), t, if gzip { "-gz" } else { "" })
}

/// Streams a file (or only its head, for HEAD) in [`CHUNK`]s, each with its deadline, and
/// closes; its gzip sibling where asked, 304 where the browser holds this version. Returns
/// false if the file could not be opened (nothing was written then).
pub async fn send_file(stream: &mut TcpStream, path: &Path, ask: &FileAsk<'_>, caching: Caching) -> bool {
    let Some((chosen, meta, gzip)) = pick_encoding(path, ask.gzip && caching == Caching::Revalidate).await else {
        return false;
    };
    let Ok(mut file) = tokio::fs::File::open(&chosen).await else {
        return false;
    };
    let mut extra = Vec::new();
    if caching == Caching::Revalidate {
        let tag = etag(&meta, gzip);
        extra.push("cache-control: no-cache".to_owned());
        extra.push("vary: accept-encoding".to_owned());
        if ask.if_none_match.is_some_and(|v| v.split(',').any(|t| t.trim() == tag)) {
            extra.push(format!("etag: {tag}"));
            let h = head_with(304, content_type(path), 0, &extra).replace("content-length: 0\r\n", "");
            let _ = write_timed(stream, h.as_bytes()).await;
            let _ = timeout(WRITE_TIMEOUT, stream.shutdown()).await;
            return true;
        }
        extra.push(format!("etag: {tag}"));
        if gzip {
            extra.push("content-encoding: gzip".to_owned());
        }
    }
    if !write_timed(
        stream,
        head_with(200, content_type(path), meta.len(), &extra).as_bytes(),
    )
    .await
    {
        return true;
    }
    if !ask.head_only {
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
        "webmanifest" => "application/manifest+json",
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
    let full = if full.is_dir() { full.join("index.html") } else { full };
    full.is_file().then_some(full)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn static_paths_stay_inside_the_root() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("index.html"), "x").unwrap();
        assert_eq!(static_path(dir.path(), "/"), Some(dir.path().join("index.html")));
        assert_eq!(static_path(dir.path(), "/../etc/passwd"), None);
        assert_eq!(static_path(dir.path(), "/a/../../x"), None);
        assert_eq!(static_path(dir.path(), "/missing.js"), None);
    }

    #[test]
    fn gzip_is_taken_unless_refused() {
        assert!(accepts_gzip(Some("gzip, deflate, br, zstd")));
        assert!(accepts_gzip(Some("br;q=1.0, gzip;q=0.8")));
        assert!(accepts_gzip(Some("*")));
        assert!(!accepts_gzip(Some("gzip;q=0")));
        assert!(!accepts_gzip(Some("identity")));
        assert!(!accepts_gzip(None));
    }
}
