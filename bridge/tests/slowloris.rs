//! A token-less flood of slow request heads (one byte a second, each connection renewed when
//! it is closed) cannot lock anyone out: with more slow connections than the bridge has
//! places, the page, the WebSocket with the token and a second window's e-stop all get
//! through, every time (12 of 14 checks were refused before).

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use common::*;
use serde_json::json;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// One slowloris connection, renewed whenever the bridge closes it, until `stop`.
async fn slow_client(addr: std::net::SocketAddr, stop: Arc<AtomicBool>) {
    while !stop.load(Ordering::Relaxed) {
        let Ok(mut s) = TcpStream::connect(addr).await else {
            tokio::time::sleep(Duration::from_millis(50)).await;
            continue;
        };
        let head = format!("GET / HTTP/1.1\r\nhost: {addr}\r\nx-slow: ");
        for b in head.bytes().chain(std::iter::repeat(b'a')) {
            if stop.load(Ordering::Relaxed) || s.write_all(&[b]).await.is_err() {
                break;
            }
            // Closed by the bridge: renew (a read returns at once then).
            let mut buf = [0u8; 64];
            if let Ok(Ok(_)) = tokio::time::timeout(Duration::from_millis(1000), s.read(&mut buf)).await {
                break;
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_of_slow_heads_locks_nobody_out() {
    let lab = lab_config(Box::new(scr_bridge::rig::twin::TwinRig::new(0).unwrap()), |cfg| {
        cfg.max_connections = 48;
    })
    .await;
    let addr = lab.bridge.addr;
    let stop = Arc::new(AtomicBool::new(false));
    let flood: Vec<_> = (0..60).map(|_| tokio::spawn(slow_client(addr, stop.clone()))).collect();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let mut c = controller(addr).await;
    for check in 0..14 {
        let (code, _) = raw_request(
            addr,
            &format!("GET / HTTP/1.1\r\nhost: {addr}\r\nconnection: close\r\n\r\n"),
        )
        .await;
        assert_eq!(code, 200, "check {check}: the page");
        let mut o = observer(addr).await;
        send(&mut o, json!({"v":1,"type":"abort"})).await;
        drop(o);
        send(&mut c, json!({"v":1,"type":"heartbeat","seq":check})).await;
        tokio::time::sleep(Duration::from_millis(150)).await;
    }
    stop.store(true, Ordering::Relaxed);
    for f in flood {
        f.abort();
    }
    lab.bridge.shutdown().await;
}
