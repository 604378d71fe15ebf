//! The bridge as the page's web server: gzip siblings chosen by `Accept-Encoding` (a stale
//! one never), revalidation by ETag, and `/probe`, which a page on another site reads to
//! explain a refused WebSocket.

mod common;

use std::io::{Read, Write};
use std::time::Duration;

use common::*;
use serde_json::Value;

/// Status, head (lower-case) and body of a raw request.
async fn get(addr: std::net::SocketAddr, path: &str, headers: &str) -> (u16, String, Vec<u8>) {
    let req = format!("GET {path} HTTP/1.1\r\nhost: {addr}\r\n{headers}\r\n");
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    tokio::io::AsyncWriteExt::write_all(&mut s, req.as_bytes())
        .await
        .unwrap();
    let mut buf = Vec::new();
    let _ = tokio::io::AsyncReadExt::read_to_end(&mut s, &mut buf).await;
    let at = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .map_or(buf.len(), |p| p + 4);
    let head = String::from_utf8_lossy(&buf[..at]).to_lowercase();
    (head[9..12].parse().unwrap(), head, buf[at..].to_vec())
}

fn header<'a>(head: &'a str, name: &str) -> Option<&'a str> {
    head.lines()
        .find_map(|l| l.strip_prefix(&format!("{name}: ")))
        .map(str::trim)
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

fn gunzip(bytes: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(bytes).read_to_end(&mut out).unwrap();
    out
}

#[tokio::test]
async fn gzip_siblings_are_served_to_browsers_that_take_them() {
    let lab = lab().await;
    let addr = lab.bridge.addr;
    let wasm: Vec<u8> = (0..50_000u32).map(|i| (i % 7) as u8).collect();
    let dir = lab.dir.path().join("static/pkg");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("app.wasm"), &wasm).unwrap();
    std::fs::write(dir.join("app.wasm.gz"), gzip(&wasm)).unwrap();

    let (code, head, body) = get(addr, "/pkg/app.wasm", "accept-encoding: gzip, deflate, br\r\n").await;
    assert_eq!(code, 200);
    assert_eq!(header(&head, "content-encoding"), Some("gzip"), "{head}");
    assert_eq!(
        header(&head, "content-type"),
        Some("application/wasm"),
        "the type is the original's: {head}"
    );
    assert_eq!(header(&head, "vary"), Some("accept-encoding"));
    assert!(body.len() < wasm.len() / 10, "{} bytes for {}", body.len(), wasm.len());
    assert_eq!(gunzip(&body), wasm);

    let (code, head, body) = get(addr, "/pkg/app.wasm", "accept-encoding: identity\r\n").await;
    assert_eq!(code, 200);
    assert_eq!(header(&head, "content-encoding"), None);
    assert_eq!(body, wasm, "a client without gzip gets the file itself");
    let (_, head, body) = get(addr, "/pkg/app.wasm", "accept-encoding: gzip;q=0\r\n").await;
    assert_eq!(
        (header(&head, "content-encoding"), body.len()),
        (None, wasm.len()),
        "q=0 refuses gzip"
    );
}

#[tokio::test]
async fn a_stale_gzip_sibling_is_never_served() {
    let lab = lab().await;
    let addr = lab.bridge.addr;
    let dir = lab.dir.path().join("static");
    std::fs::write(dir.join("app.js.gz"), gzip(b"old build")).unwrap();
    // The file changed after its sibling was written (a rebuild without recompression).
    std::thread::sleep(Duration::from_millis(20));
    std::fs::write(dir.join("app.js"), b"new build").unwrap();
    let (code, head, body) = get(addr, "/app.js", "accept-encoding: gzip\r\n").await;
    assert_eq!(code, 200);
    assert_eq!(header(&head, "content-encoding"), None, "{head}");
    assert_eq!(body, b"new build");
}

#[tokio::test]
async fn files_are_revalidated_by_etag_and_recordings_are_never_stored() {
    let lab = lab().await;
    let addr = lab.bridge.addr;
    let (code, head, body) = get(addr, "/index.html", "").await;
    assert_eq!((code, body.as_slice()), (200, b"<html>scr app</html>".as_slice()));
    assert_eq!(
        header(&head, "cache-control"),
        Some("no-cache"),
        "kept, revalidated on use: {head}"
    );
    let tag = header(&head, "etag").expect("an etag").to_owned();

    let (code, head, body) = get(addr, "/index.html", &format!("if-none-match: {tag}\r\n")).await;
    assert_eq!(code, 304, "{head}");
    assert!(body.is_empty());
    assert_eq!(header(&head, "etag"), Some(tag.as_str()));

    std::thread::sleep(Duration::from_millis(20));
    std::fs::write(lab.dir.path().join("static/index.html"), "<html>new</html>").unwrap();
    let (code, head, body) = get(addr, "/index.html", &format!("if-none-match: {tag}\r\n")).await;
    assert_eq!(
        (code, body.as_slice()),
        (200, b"<html>new</html>".as_slice()),
        "a changed file is sent again"
    );
    assert_ne!(header(&head, "etag"), Some(tag.as_str()));

    // The recordings list is behind the token and never kept by the browser.
    let (code, head, _) = get(addr, &format!("/recordings?token={TOKEN}"), "").await;
    assert_eq!(code, 200);
    assert_eq!(header(&head, "cache-control"), Some("no-store"), "{head}");
}

#[tokio::test]
async fn the_probe_tells_any_page_whether_its_origin_is_allowed() {
    let lab = lab_config(Box::new(scr_bridge::rig::twin::TwinRig::new(0).unwrap()), |cfg| {
        cfg.allowed_origins = vec!["https://group.example.org".into()];
    })
    .await;
    let addr = lab.bridge.addr;
    for (origin, allowed) in [
        ("https://group.example.org", true),
        ("https://elsewhere.example", false),
        (&format!("http://{addr}") as &str, true),
    ] {
        let (code, head, body) = get(addr, "/probe", &format!("origin: {origin}\r\n")).await;
        assert_eq!(code, 200, "{head}");
        assert_eq!(header(&head, "access-control-allow-origin"), Some("*"));
        let v: Value = serde_json::from_slice(&body).unwrap();
        assert_eq!(v["bridge"], "scr-bridge");
        assert_eq!(v["protocol_version"], scr_core::protocol::PROTOCOL_VERSION);
        assert_eq!(v["origin_allowed"], allowed, "{origin}: {v}");
        // The probe agrees with the WebSocket's own check.
        let ws = raw_upgrade(addr, &format!("/ws?token={TOKEN}"), Some(origin)).await;
        assert_eq!(ws == 101, allowed, "{origin}: upgrade answered {ws}");
    }
    // The local-network-access preflight of a public page.
    let req = format!(
        "OPTIONS /probe HTTP/1.1\r\nhost: {addr}\r\norigin: https://elsewhere.example\r\naccess-control-request-method: GET\r\naccess-control-request-private-network: true\r\n\r\n"
    );
    let (code, body) = raw_request(addr, &req).await;
    assert_eq!(code, 204, "{}", String::from_utf8_lossy(&body));
}
