//! The page as a static site (`app/build.sh --site dist`) served by a plain static file server
//! on a port of its own: a first visit loads two models, runs the simulator and plans with no
//! bridge and says how to get one; the same page executes through a bridge started with
//! `--allow-origin` for it, and is told why a bridge without the flag refuses it; a reload
//! with the server gone runs from the service worker's cache. Bad addresses, an absent bridge
//! and a site without its models folder are each explained in the page.

use std::time::Duration;

use scr_e2e::{Browser, Lab, StaticSite, site_dir};
use serde_json::json;

const LOAD: Duration = Duration::from_secs(60);

/// One browser at a time (see browser.rs).
static ONE_BROWSER: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

async fn open(b: &Browser, url: &str) -> anyhow::Result<String> {
    b.client.goto(url).await?;
    b.wait_text("status", LOAD, |t| !t.is_empty() && !t.starts_with("loading"))
        .await
}

/// Saves the VON's rest state, makes it the target and plans the setpoint preset in the page.
async fn plan_rest_target(b: &Browser) -> anyhow::Result<String> {
    b.click("save-von").await?;
    b.wait_text("library-count", Duration::from_secs(5), |t| t.ends_with("saved"))
        .await?;
    b.js("document.querySelector('#library .use-target').click();", vec![])
        .await?;
    b.wait_text("plan-targets", Duration::from_secs(5), |t| t.contains("von state"))
        .await?;
    b.js(
        "const s = document.getElementById('plan-model'); s.value = 'von'; s.dispatchEvent(new Event('change', {bubbles: true}));",
        vec![],
    )
    .await?;
    b.click("plan-start").await?;
    b.wait_text("plan-summary", Duration::from_secs(180), |t| t.contains("steps"))
        .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_static_site_runs_alone_executes_through_an_allowed_bridge_and_works_offline() -> anyhow::Result<()> {
    let _one = ONE_BROWSER.lock().await;
    let mut site = StaticSite::serve(&site_dir())?;
    let b = Browser::start(&[]).await?;

    // A first visit: two models, no bridge, and the page says how to get one.
    let status = open(&b, &format!("{}/", site.origin())).await?;
    assert!(
        status.contains("2 models running"),
        "a first visit loads the VON and Koopman+ABCD: {status}"
    );
    let help = b
        .wait_text("no-bridge", Duration::from_secs(10), |t| !t.is_empty())
        .await?;
    assert!(help.contains(&format!("--allow-origin {}", site.origin())), "{help}");
    assert_eq!(b.text("link").await, "not connected");
    // The live view draws from its frame loop, a frame or two after the status says the
    // models run (later on a loaded machine): wait for it.
    assert!(drawn(&b, "view-von").await?, "the VON is drawn");
    b.screenshot("site-01-no-bridge").await?;
    // Another shipped model, on a click.
    b.click("load-mlp").await?;
    b.wait_text("notice", Duration::from_secs(20), |t| t.contains("loaded `mlp`"))
        .await?;
    let summary = plan_rest_target(&b).await?;
    assert!(summary.starts_with("200 steps"), "planning needs no bridge: {summary}");
    let sw = b
        .js_async("navigator.serviceWorker.ready.then(r => done(!!r.active))")
        .await?;
    assert_eq!(sw, json!(true), "the service worker is active");

    // A bridge started with --allow-origin for this site: connect from the URL, plan, execute.
    let lab = Lab::start(|cfg| cfg.allowed_origins = vec![site.origin()]).await?;
    let token = lab.bridge.token();
    let page = format!("{}/?bridge=ws://{}&token={token}", site.origin(), lab.bridge.addr);
    let status = open(&b, &page).await?;
    assert!(
        status.contains("3 models running"),
        "the loaded set is remembered: {status}"
    );
    b.wait_text("link", Duration::from_secs(10), |t| {
        t.contains("connected (control)") && t.contains("twin")
    })
    .await?;
    assert_eq!(b.text("no-bridge").await, "");
    let summary = plan_rest_target(&b).await?;
    assert!(summary.starts_with("200 steps"), "{summary}");
    b.click("execute").await?;
    let result = b
        .wait_text("exec-result", Duration::from_secs(40), |t| t.contains("steps streamed"))
        .await?;
    assert!(
        result.starts_with("200 steps streamed") && result.contains("image MSE"),
        "{result}"
    );
    let href = b
        .js("return document.getElementById('recording-link').href;", vec![])
        .await?;
    assert!(
        href.as_str()
            .is_some_and(|h| h.starts_with(&format!("http://{}/recordings/", lab.bridge.addr))),
        "the recording is the bridge's, not the site's: {href}"
    );
    b.screenshot("site-02-executed").await?;

    // A bridge without the flag refuses the site, and the page says what to do.
    let strict = Lab::start(|_| {}).await?;
    let page = format!(
        "{}/?bridge=ws://{}&token={}",
        site.origin(),
        strict.bridge.addr,
        strict.bridge.token()
    );
    open(&b, &page).await?;
    let e = b
        .wait_text("exec-error", Duration::from_secs(15), |t| t.contains("allow-origin"))
        .await?;
    assert!(e.contains(&format!("refuses pages from {}", site.origin())), "{e}");
    b.screenshot("site-03-origin-refused").await?;

    // The network down: a reload runs from the service worker's cache.
    site.stop();
    let status = open(&b, &format!("{}/", site.origin())).await?;
    assert!(
        status.contains("3 models running"),
        "offline, the kept app and models run: {status}"
    );
    assert!(drawn(&b, "view-von").await?, "the VON is drawn offline");
    b.screenshot("site-04-offline").await?;
    b.close().await;
    lab.bridge.shutdown().await;
    strict.bridge.shutdown().await;
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_addresses_an_absent_bridge_and_a_site_without_models_are_explained() -> anyhow::Result<()> {
    let _one = ONE_BROWSER.lock().await;
    let site = StaticSite::serve(&site_dir())?;
    let b = Browser::start(&[]).await?;
    let o = site.origin();

    open(&b, &format!("{o}/?bridge=ftp://lab:21&token=x")).await?;
    let e = b
        .wait_text("exec-error", Duration::from_secs(10), |t| !t.is_empty())
        .await?;
    assert!(e.contains("ftp: URL") && e.contains("ws://HOST:PORT"), "{e}");

    let free = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?;
    open(&b, &format!("{o}/?bridge=ws://{free}&token=x")).await?;
    let e = b
        .wait_text("exec-error", Duration::from_secs(15), |t| {
            t.contains("no bridge answers")
        })
        .await?;
    assert!(e.contains(&format!("ws://{free}")), "{e}");

    // A copy of the site without models/ (links to the rest).
    let bare = tempfile::tempdir()?;
    for entry in std::fs::read_dir(site_dir())? {
        let entry = entry?;
        if entry.file_name() != "models" {
            std::os::unix::fs::symlink(entry.path(), bare.path().join(entry.file_name()))?;
        }
    }
    let bare_site = StaticSite::serve(bare.path())?;
    let status = open(&b, &format!("{}/", bare_site.origin())).await?;
    assert!(status.contains("no models/ folder"), "{status}");
    b.screenshot("site-05-no-models").await?;
    b.close().await;
    Ok(())
}

/// Whether canvas `id` shows a bright pixel (the robot) within 5 s.
async fn drawn(b: &Browser, id: &str) -> anyhow::Result<bool> {
    let until = std::time::Instant::now() + Duration::from_secs(5);
    loop {
        if b.canvas(id).await?.chunks(4).any(|p| p[0] > 100) {
            return Ok(true);
        }
        if std::time::Instant::now() > until {
            return Ok(false);
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}
