//! What a visit to the page costs: bytes transferred and time to the first drawn model frame,
//! on a fresh browser profile and on a second (warm) visit, for the page as it first shipped
//! and as it is now, in one run on this machine (loopback, so time is the browser's work, not
//! the network's). Bytes are counted by a TCP proxy in front of the server (everything the
//! browser and its workers received: heads, bodies, 304s); the first frame is the page's
//! `scr-first-frame` performance mark (ms since navigation start).
//!
//! * before: the first load, the six models and the app uncompressed and nothing kept by
//!   the service worker (a plain static server, `?models=all&sw=off`); the first bridge
//!   also sent `no-store`, so its warm visit cost its fresh one again.
//! * after, bridge: `scr-bridge` serving static/ (gzip siblings, ETag revalidation, the
//!   service worker, a first visit's two models).
//! * after, static site: dist/ (`app/build.sh --site dist`) on a plain static server, which
//!   does not compress: the site as a host that serves files literally would.
//!
//! Goal: a fresh visit at most a third of the first load's transfer; first frame within
//! 1 s on a fresh profile. Run: `cargo bench -p scr-e2e --bench first_visit` (after
//! `app/build.sh --site dist`).

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use scr_e2e::{Browser, Lab, StaticSite, repo, site_dir};
use tokio::net::{TcpListener, TcpStream};

/// Binds the proxy's port (the page's origin: a bridge behind it must know it as a Host).
async fn bind_proxy() -> anyhow::Result<(TcpListener, SocketAddr)> {
    let listener = TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    Ok((listener, addr))
}

/// Forwards every connection to `upstream`, counting the bytes it sends back.
fn forward(listener: TcpListener, upstream: SocketAddr) -> Arc<AtomicU64> {
    let received = Arc::new(AtomicU64::new(0));
    let count = received.clone();
    tokio::spawn(async move {
        while let Ok((mut client, _)) = listener.accept().await {
            let count = count.clone();
            tokio::spawn(async move {
                if let Ok(mut server) = TcpStream::connect(upstream).await
                    && let Ok((_, down)) = tokio::io::copy_bidirectional(&mut client, &mut server).await
                {
                    count.fetch_add(down, Ordering::Relaxed);
                }
            });
        }
    });
    received
}

/// One visit: bytes received until the page settled, and its first-frame mark (ms).
async fn visit(b: &Browser, url: &str, received: &AtomicU64) -> anyhow::Result<(u64, f64)> {
    let before = received.load(Ordering::Relaxed);
    b.client.goto(url).await?;
    b.wait_text("status", Duration::from_secs(120), |t| {
        t.contains("models running") || t.starts_with("loaded")
    })
    .await?;
    // Let the service worker's install and the planner worker's load finish too.
    tokio::time::sleep(Duration::from_secs(4)).await;
    let ms = b
        .js(
            "const m = performance.getEntriesByName('scr-first-frame'); return m.length ? m[0].startTime : null;",
            vec![],
        )
        .await?
        .as_f64()
        .unwrap_or(f64::NAN);
    Ok((received.load(Ordering::Relaxed) - before, ms))
}

/// A fresh profile's visit and a warm second one, through a counting proxy to `upstream`.
async fn measure(
    proxy: (TcpListener, SocketAddr),
    upstream: SocketAddr,
    query: &str,
) -> anyhow::Result<[(u64, f64); 2]> {
    let (listener, proxy) = proxy;
    let received = forward(listener, upstream);
    let b = Browser::start(&[]).await?;
    let url = format!("http://{proxy}/{query}");
    let fresh = visit(&b, &url, &received).await?;
    let warm = visit(&b, &url, &received).await?;
    b.close().await;
    Ok([fresh, warm])
}

fn mb(bytes: u64) -> f64 {
    bytes as f64 / 1e6
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    let stat = StaticSite::serve(&repo().join("static"))?;
    let before = measure(
        bind_proxy().await?,
        ([127, 0, 0, 1], stat.port).into(),
        "?models=all&sw=off",
    )
    .await?;
    let proxy = bind_proxy().await?;
    let host = proxy.1.to_string();
    let lab = Lab::start(|cfg| cfg.allowed_hosts.push(host)).await?;
    let bridge = measure(proxy, lab.bridge.addr, "").await?;
    let site = StaticSite::serve(&site_dir())?;
    let plain = measure(bind_proxy().await?, ([127, 0, 0, 1], site.port).into(), "").await?;
    println!("first visit and second visit (fresh Chromium profile, loopback; this machine):");
    println!(
        "{:<52} {:>10} {:>10} {:>11} {:>11}",
        "", "fresh MB", "warm MB", "fresh 1st", "warm 1st"
    );
    for (name, [f, w]) in [
        ("before: first load (6 models, uncompressed, no SW)", before),
        ("after: scr-bridge (gzip, ETag, SW, 2 models)", bridge),
        ("after: static site on a plain server (no gzip)", plain),
    ] {
        println!(
            "{name:<52} {:>10.2} {:>10.2} {:>8.0} ms {:>8.0} ms",
            mb(f.0),
            mb(w.0),
            f.1,
            w.1
        );
    }
    println!(
        "fresh-visit transfer, after (bridge) / before: {:.2} (goal <= 0.33); first frame on a fresh profile: {:.0} ms (goal <= 1000)",
        bridge[0].0 as f64 / before[0].0 as f64,
        bridge[0].1
    );
    lab.bridge.shutdown().await;
    Ok(())
}
