//! What a researcher waits for after clicking "plan", in the page (headless Chromium, the CPU
//! build, the VON, a 10 s setpoint plan: a 5 s hold and the return, 500 steps): the click to
//! the first preview frame on the canvas, and the click to the whole plan (optimised and every
//! preview frame decoded). Before the preview was decoded progressively the first frame came
//! with the whole plan, so the second figure is also what the page showed first before.
//!
//! Run: `cargo bench -p scr-e2e --bench plan_preview` (after `app/build.sh`). Timing from
//! WebDriver polls every 10 ms, so each figure is late by up to about 20 ms.

use std::time::{Duration, Instant};

use scr_e2e::{Browser, Lab};
use serde_json::json;

/// Whether the preview canvas holds a drawn (not black) frame.
async fn preview_drawn(b: &Browser) -> bool {
    b.canvas("preview")
        .await
        .is_ok_and(|px| px.chunks(4).any(|p| p[0] > 60))
}

async fn planning(b: &Browser) -> anyhow::Result<bool> {
    Ok(b.js("return document.getElementById('plan-start').disabled;", vec![])
        .await?
        == json!(true))
}

async fn one_plan(b: &Browser) -> anyhow::Result<(f64, f64)> {
    // A fresh canvas: black, so that the first frame of this plan is what turns it.
    b.js(
        "const c = document.getElementById('preview'); c.getContext('2d').fillRect(0, 0, c.width, c.height);",
        vec![],
    )
    .await?;
    let t0 = Instant::now();
    b.click("plan-start").await?;
    let mut first = None;
    // "plan" is disabled while the planner runs (optimising, then decoding the preview).
    while !planning(b).await? && t0.elapsed() < Duration::from_secs(5) {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    loop {
        if first.is_none() && preview_drawn(b).await {
            first = Some(t0.elapsed().as_secs_f64());
        }
        if !planning(b).await? {
            let done = t0.elapsed().as_secs_f64();
            anyhow::ensure!(
                b.text("plan-summary").await.starts_with("500 steps"),
                "not the 10 s plan"
            );
            return Ok((first.unwrap_or(done), done));
        }
        anyhow::ensure!(t0.elapsed() < Duration::from_secs(120), "no plan within 120 s");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// Opens the page afresh with one saved target in the design, the VON and a 5 s hold: no
/// earlier plan's preview is on the canvas (it would animate there while re-planning).
async fn fresh_page(b: &Browser, url: &str) -> anyhow::Result<()> {
    b.client.goto(url).await?;
    b.wait_text("status", Duration::from_secs(60), |t| t.contains("running"))
        .await?;
    if b.text("library-count").await == "0 saved" {
        b.click("save-von").await?;
        b.wait_text("library-count", Duration::from_secs(5), |t| t == "1 saved")
            .await?;
    }
    b.js("document.querySelector('#library .use-target').click();", vec![])
        .await?;
    b.js(
        "const s = document.getElementById('plan-model'); s.value = 'von'; s.dispatchEvent(new Event('change', {bubbles: true})); \
         const f = document.getElementById('plan-duration'); f.value = '5'; f.dispatchEvent(new Event('change', {bubbles: true}));",
        vec![],
    )
    .await?;
    Ok(())
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    let lab = Lab::start(|_| {}).await?;
    let b = Browser::start(&[]).await?;
    let mut rows = Vec::new();
    for _ in 0..4 {
        fresh_page(&b, &lab.url()).await?;
        rows.push(one_plan(&b).await?);
    }
    println!(
        "plan_preview: VON, setpoint_normal, 5 s hold (500 steps), CPU build, headless Chromium, a fresh page each"
    );
    println!("| plan | click to the first preview frame, s | click to the whole plan (the first frame before), s |");
    println!("|---|---|---|");
    for (i, (first, done)) in rows.iter().enumerate() {
        println!("| {} | {first:.2} | {done:.2} |", i + 1);
    }
    b.close().await;
    lab.bridge.shutdown().await;
    Ok(())
}
