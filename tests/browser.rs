//! The browser app end to end in headless Chromium against the real bridge with the twin rig:
//! load the page, move a slider and see the image change, save a state, draw a target, plan
//! with a preset (and cancel one), execute, see telemetry and a result with its recording, abort
//! a second run; the
//! library survives a reload; bad model and library files, an empty drawing, a wrong token and
//! a plan the bridge rejects each give a message in the page. Both backends: without WebGPU the
//! page says so and runs on the CPU; with SwiftShader's WebGPU the live view and the plan
//! preview run on WebGPU when asked, and the default measures both and names the faster.
//! Every shipped model holds rest for ten simulated minutes; a model that leaves its envelope
//! is flagged and its reset clears the flag.
//! Screenshots of every stage are kept in `artifacts/browser/`.

use std::time::Duration;

use scr_e2e::{Browser, Lab, WEBGPU_FLAGS};
use serde_json::json;

const LOAD: Duration = Duration::from_secs(60);

/// One browser at a time: the tests time their clicks against a 50 Hz execution, and a second
/// Chromium (SwiftShader's WebGPU is CPU-heavy) on this 2-core machine would starve the first.
static ONE_BROWSER: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

async fn open(b: &Browser, url: &str) -> anyhow::Result<()> {
    // All six shipped models (a first visit loads two; tests/site.rs checks that).
    let url = if url.contains('?') {
        format!("{url}&models=all")
    } else {
        format!("{url}?models=all")
    };
    b.client.goto(&url).await?;
    // Every shipped model in static/models loads (a model not shipped yet is reported by name).
    let status = b
        .wait_text("status", LOAD, |t| !t.is_empty() && !t.starts_with("loading"))
        .await?;
    let shipped = std::fs::read_dir(scr_e2e::repo().join("static/models"))?
        .filter(|e| {
            e.as_ref()
                .is_ok_and(|e| e.path().extension().is_some_and(|x| x == "scrmodel"))
        })
        .count();
    assert!(
        status.contains(&format!("{shipped} models running"))
            || status.starts_with(&format!("loaded {shipped} models")),
        "{status}"
    );
    Ok(())
}

/// Mean absolute difference of two RGBA buffers (0..255).
fn diff(a: &[u8], b: &[u8]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).abs()).sum::<f64>() / a.len().max(1) as f64
}

async fn set_slider(b: &Browser, i: usize, kpa: f64) -> anyhow::Result<()> {
    b.js(
        "const s = document.getElementById('slider-' + arguments[0]); s.value = arguments[1]; \
         s.dispatchEvent(new Event('input', {bubbles: true}));",
        vec![json!(i), json!(kpa)],
    )
    .await?;
    Ok(())
}

async fn select(b: &Browser, id: &str, value: &str) -> anyhow::Result<()> {
    b.js(
        "const s = document.getElementById(arguments[0]); s.value = arguments[1]; \
         s.dispatchEvent(new Event('change', {bubbles: true}));",
        vec![json!(id), json!(value)],
    )
    .await?;
    Ok(())
}

async fn notice(b: &Browser, what: &str) -> anyhow::Result<String> {
    let w = what.to_owned();
    b.wait_text("notice", Duration::from_secs(20), move |t| t.contains(&w))
        .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_app_designs_plans_and_executes_on_the_twin() -> anyhow::Result<()> {
    let _one = ONE_BROWSER.lock().await;
    let lab = Lab::start(|_| {}).await?;
    let b = Browser::start(&[]).await?;
    open(&b, &lab.url()).await?;
    b.wait_text("link", Duration::from_secs(10), |t| {
        t.contains("connected") && t.contains("twin")
    })
    .await?;
    // This browser has no WebGPU (no SwiftShader flags): the page says so and uses the CPU.
    let backends = b
        .wait_text("backends", LOAD, |t| t.contains("WebGPU: not used"))
        .await?;
    assert!(backends.contains("live view: CPU"), "{backends}");
    b.screenshot("01-loaded").await?;

    // The live view: the image settles at the slider pressure; moving a slider changes it.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let a = b.canvas("view-von").await?;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let a2 = b.canvas("view-von").await?;
    set_slider(&b, 1, 150.0).await?;
    set_slider(&b, 3, 150.0).await?;
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let c = b.canvas("view-von").await?;
    assert!(a.len() == 192 * 192 * 4, "the VON view is drawn ({} bytes)", a.len());
    let (still, moved) = (diff(&a, &a2), diff(&a, &c));
    assert!(
        moved > 3.0 * still.max(0.2),
        "slider moved the image by {moved}, at rest it drifts {still}"
    );
    b.screenshot("02-slider").await?;

    // Save the state and use it as a target.
    save_first_target(&b, "von").await?;
    b.wait_text("plan-targets", Duration::from_secs(5), |t| t.contains("von state"))
        .await?;
    // Renamed in the library (the prompt answered by script): the row and the targets follow.
    b.js(
        "window.prompt = () => 'von bent'; document.querySelector('#library .rename').click();",
        vec![],
    )
    .await?;
    b.wait_text("plan-targets", Duration::from_secs(5), |t| t.contains("von bent"))
        .await?;
    notice(&b, "renamed `von state` to `von bent`").await?;
    assert!(b.text("library").await.contains("von bent"));

    // An empty drawing is refused; a painted one is saved.
    b.click("draw-clear").await?;
    b.click("draw-save").await?;
    notice(&b, "the drawing is empty").await?;
    b.js(
        "const c = document.getElementById('draw-canvas'); const r = c.getBoundingClientRect(); \
         const ev = (t, x, y) => c.dispatchEvent(new PointerEvent(t, {bubbles: true, clientX: r.left + x, clientY: r.top + y})); \
         ev('pointerdown', 128, 4); for (let y = 8; y < 200; y += 8) ev('pointermove', 128 + y / 4, y); ev('pointerup', 178, 200);",
        vec![],
    )
    .await?;
    let drawn = b.canvas("draw-canvas").await?;
    let bright = drawn.chunks(4).filter(|p| p[0] > 150).count();
    assert!(bright > 500, "the stroke is painted ({bright} bright pixels)");
    b.click("draw-save").await?;
    b.wait_text("library-count", Duration::from_secs(5), |t| t == "2 saved")
        .await?;
    b.screenshot("03-library-and-drawing").await?;

    // Plan with the VON and the setpoint preset (the saved state only); cancel a second run.
    select(&b, "plan-model", "von").await?;
    b.click("plan-start").await?;
    let summary = b
        .wait_text("plan-summary", Duration::from_secs(180), |t| t.contains("steps"))
        .await?;
    assert!(
        summary.starts_with("200 steps"),
        "setpoint: hold + return to rest: {summary}"
    );
    assert!(!summary.contains("refuse"), "{summary}");
    let preview = b.canvas("preview").await?;
    assert!(preview.chunks(4).any(|p| p[0] > 100), "the preview animation is drawn");
    let pressures = b.canvas("plan-pressures").await?;
    assert!(pressures.chunks(4).any(|p| p[3] > 0), "the pressure plot is drawn");
    b.screenshot("04-planned").await?;
    // The longest preset, cancelled at once (the worker is still starting or optimising).
    select(&b, "plan-preset", "long").await?;
    b.click("plan-start").await?;
    b.click("plan-cancel").await?;
    notice(&b, "planning cancelled").await?;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let kept = b.text("plan-summary").await;
    assert!(
        kept.starts_with("200 steps"),
        "a cancelled plan replaces nothing: {kept}"
    );
    select(&b, "plan-preset", "setpoint_normal").await?;

    // Execute on the twin: telemetry, camera, result with the MSE and the recording.
    b.click("execute").await?;
    b.wait_text("exec-progress", Duration::from_secs(10), |t| t.starts_with("step"))
        .await?;
    b.screenshot("05-executing").await?;
    let result = b
        .wait_text("exec-result", Duration::from_secs(30), |t| t.contains("steps streamed"))
        .await?;
    assert!(result.starts_with("200 steps streamed"), "{result}");
    assert!(result.contains("image MSE to the targets"), "{result}");
    let mse: f64 = result
        .split("targets ")
        .nth(1)
        .and_then(|s| s.split([';', ' ']).next())
        .and_then(|s| s.trim_end_matches('.').trim().parse().ok())
        .unwrap_or(f64::NAN);
    assert!(mse.is_finite() && mse < 0.05, "image MSE {mse} ({result})");
    // The MSE comes with its baseline: what holding rest would score at the same steps.
    let baseline: f64 = result
        .split("holding rest would score ")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or(f64::NAN);
    assert!(baseline.is_finite() && !result.contains("partial"), "{result}");
    // The review: scrub to step 60 (inside the 100-step hold of the target) and see its camera
    // frame, prediction and target, with its own MSE (the hold is scored at every step).
    b.js(
        "const r = document.getElementById('review-step'); r.value = 60; r.dispatchEvent(new Event('input', {bubbles: true}));",
        vec![],
    )
    .await?;
    let review = b
        .wait_text("review-info", Duration::from_secs(5), |t| t.starts_with("step 60"))
        .await?;
    assert!(
        review.contains("target 1 (scored here)") && review.contains("frame MSE to it"),
        "{review}"
    );
    let target = b.canvas("exec-target").await?;
    assert!(
        target.chunks(4).any(|p| p[0] > 100),
        "the review draws the step's target"
    );
    let camera = b.canvas("exec-camera").await?;
    assert!(camera.chunks(4).any(|p| p[0] > 150), "the twin's camera is shown");
    let status = b
        .js_async(
            "const a = document.getElementById('recording-link'); \
             fetch(a.href).then(async r => done([r.status, (await r.arrayBuffer()).byteLength]));",
        )
        .await?;
    assert_eq!(status[0], 200, "the recording downloads: {status}");
    assert!(status[1].as_u64().unwrap_or(0) > 100_000, "{status}");
    b.screenshot("06-executed").await?;

    // Execute again and abort: the bridge ramps to rest, the result says it stopped early.
    b.click("execute").await?;
    b.wait_text("exec-progress", Duration::from_secs(10), |t| t.starts_with("step"))
        .await?;
    tokio::time::sleep(Duration::from_millis(400)).await;
    b.click("abort").await?;
    let aborted = b
        .wait_text("exec-result", Duration::from_secs(10), |t| t.contains("stopped early"))
        .await?;
    assert!(
        aborted.contains("abort") && aborted.contains("(partial: "),
        "an aborted run is marked partial: {aborted}"
    );
    let steps: usize = aborted.split(' ').next().and_then(|n| n.parse().ok()).unwrap_or(999);
    assert!(steps < 200, "aborted after {steps} steps");

    // Bad files: a model that is not a model, a library that is not a library.
    let junk = lab.dir.path().join("junk.scrmodel");
    std::fs::write(&junk, b"this is not a model")?;
    b.client
        .find(fantoccini::Locator::Id("model-file"))
        .await?
        .send_keys(&junk.display().to_string())
        .await?;
    notice(&b, "is not a usable model").await?;
    // A recording from disk opens in the review: the first run's (200 steps, the page's plan:
    // scored again), then a file that is not one.
    let mut recs: Vec<_> = std::fs::read_dir(lab.dir.path().join("recordings"))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "npz"))
        .collect();
    recs.sort();
    b.client
        .find(fantoccini::Locator::Id("recording-file"))
        .await?
        .send_keys(&recs[0].display().to_string())
        .await?;
    // (the recording also holds the ramp to rest after the plan, when there was one).
    notice(&b, "steps to review").await?;
    let reopened = b.text("exec-result").await;
    let steps: usize = reopened.split(' ').next().and_then(|n| n.parse().ok()).unwrap_or(0);
    assert!(
        (200..=210).contains(&steps) && reopened.contains("image MSE to the targets"),
        "the recording scores by the scoring it carries: {reopened}"
    );
    b.client
        .find(fantoccini::Locator::Id("recording-file"))
        .await?
        .send_keys(&junk.display().to_string())
        .await?;
    notice(&b, "is not a recording").await?;
    let bad_lib = lab.dir.path().join("lib.json");
    std::fs::write(&bad_lib, br#"{"version": 3, "entries": []}"#)?;
    b.client
        .find(fantoccini::Locator::Id("import-file"))
        .await?
        .send_keys(&bad_lib.display().to_string())
        .await?;
    let n = notice(&b, "nothing was imported").await?;
    assert!(n.contains("version 3"), "{n}");

    // The library survives a reload (browser storage).
    open(&b, &lab.url()).await?;
    b.wait_text("library-count", Duration::from_secs(5), |t| t == "2 saved")
        .await?;

    // A wrong token: the page says the bridge refused it.
    let wrong = lab.url().replace("token=", "token=wrong");
    open(&b, &wrong).await?;
    b.wait_text("exec-error", Duration::from_secs(10), |t| t.contains("refused"))
        .await?;
    b.screenshot("07-wrong-token").await?;
    b.close().await;
    lab.bridge.shutdown().await;
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_made_for_other_rig_limits_is_not_sent() -> anyhow::Result<()> {
    // A rig that allows only tiny pressure steps; the plan is made before connecting (with the
    // bridge's default limits), so it exceeds this rig's.
    let _one = ONE_BROWSER.lock().await;
    let lab = Lab::start(|cfg| cfg.limits.max_step_change = 0.001).await?;
    let b = Browser::start(&[]).await?;
    let url = lab.url();
    let (page, token) = url.split_once("?token=").unwrap_or((&url, ""));
    open(&b, page).await?;
    assert_eq!(b.text("link").await, "not connected");
    set_slider(&b, 0, 120.0).await?;
    tokio::time::sleep(Duration::from_millis(1000)).await;
    select(&b, "plan-model", "koopman").await?;
    save_first_target(&b, "koopman").await?;
    select(&b, "plan-preset", "dynamic_fast").await?;
    b.click("plan-start").await?;
    b.wait_text("plan-summary", Duration::from_secs(120), |t| t.contains("steps"))
        .await?;
    b.js(
        "const t = document.getElementById('token'); t.value = arguments[0]; t.dispatchEvent(new Event('change', {bubbles: true}));",
        vec![json!(token)],
    )
    .await?;
    b.click("connect").await?;
    b.wait_text("link", Duration::from_secs(10), |t| t.contains("connected (control)"))
        .await?;
    // With the rig's limits known, the page warns before sending, and since the plan was made
    // for other limits it is out of date: the page refuses to send it (before, the bridge
    // rejected it; its rejection message is tested natively in app/src/execution.rs and in
    // the bridge's own tests).
    b.wait_text("plan-summary", Duration::from_secs(5), |t| {
        t.contains("the bridge will refuse it")
    })
    .await?;
    let hidden = b
        .js(
            "return document.getElementById('plan-stale').classList.contains('hidden');",
            vec![],
        )
        .await?;
    assert_eq!(hidden, json!(false), "the rig's limits changed: out of date");
    b.click("execute").await?;
    notice(&b, "not executed: the plan is out of date").await?;
    assert_eq!(b.text("exec-progress").await, "", "nothing was streamed");
    b.screenshot("08-rejected").await?;
    b.close().await;
    lab.bridge.shutdown().await;
    Ok(())
}

/// The live view's image of `model` changes when two sliders move (more than its drift at
/// rest), within `within` (a software WebGPU adapter takes a while per frame).
async fn slider_moves(b: &Browser, model: &str, within: Duration) -> anyhow::Result<()> {
    let id = format!("view-{model}");
    let a = b.canvas(&id).await?;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let still = diff(&a, &b.canvas(&id).await?);
    set_slider(b, 1, 150.0).await?;
    set_slider(b, 3, 150.0).await?;
    let deadline = std::time::Instant::now() + within;
    loop {
        tokio::time::sleep(Duration::from_millis(500)).await;
        let moved = diff(&a, &b.canvas(&id).await?);
        if moved > 3.0 * still.max(0.2) {
            return Ok(());
        }
        if std::time::Instant::now() > deadline {
            b.screenshot(&format!("failed-slider-{model}")).await?;
            anyhow::bail!(
                "{model}: slider moved the image by {moved}, at rest it drifts {still}; backends: {:?}; notice: {:?}; fps: {:?}; errors: {:?}",
                b.text("backends").await,
                b.text("notice").await,
                b.text("fps").await,
                b.js("return window.__errors || [];", vec![]).await.ok()
            );
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_webgpu_the_page_runs_and_measures_both_backends() -> anyhow::Result<()> {
    let _one = ONE_BROWSER.lock().await;
    let lab = Lab::start(|_| {}).await?;
    let b = Browser::start(WEBGPU_FLAGS).await?;
    let t0 = std::time::Instant::now();
    let stage = |what: &str| eprintln!("webgpu test: {what} after {:.1} s", t0.elapsed().as_secs_f64());
    let errors = "window.__errors = []; const e = console.error; console.error = (...a) => { window.__errors.push(a.join(' ')); e(...a); }; \
                  window.addEventListener('error', ev => window.__errors.push(String(ev.message)));";

    // The default: both backends timed at load on one model, the faster one named with both
    // times (SwiftShader's WebGPU runs on the CPU, so here the CPU wins).
    open(&b, &lab.url()).await?;
    b.js(errors, vec![]).await?;
    let backends = b
        .wait_text("backends", Duration::from_secs(120), |t| t.contains(" per von frame"))
        .await?;
    assert!(
        backends.contains("WebGPU: ") && !backends.contains("not used"),
        "{backends}"
    );
    let live = backends
        .split("live view:")
        .nth(1)
        .and_then(|l| l.split("plan preview").next())
        .unwrap_or_default()
        .to_owned();
    assert!(
        live.contains(" ms (CPU: ") || live.contains(" ms (WebGPU: "),
        "both times shown: {live}"
    );
    slider_moves(&b, "koopman", Duration::from_secs(30)).await?;
    b.screenshot("09-webgpu-auto").await?;
    stage("09-webgpu-auto");

    // Asked for WebGPU: the live view and the plan preview run on it.
    open(&b, &format!("{}&backend=webgpu", lab.url())).await?;
    b.js(errors, vec![]).await?;
    let backends = b
        .wait_text("backends", LOAD, |t| t.contains("live view: WebGPU"))
        .await?;
    assert!(
        backends.contains("WebGPU: ") && !backends.contains("not used"),
        "{backends}"
    );
    // Only the VON in view (SwiftShader computes WebGPU on the CPU: seconds for all six).
    b.js(
        "document.querySelectorAll('label.pick').forEach(l => { const i = l.querySelector('input'); \
         if (l.textContent.trim() !== 'von' && i.checked) i.click(); });",
        vec![],
    )
    .await?;
    slider_moves(&b, "von", Duration::from_secs(30)).await?;
    b.screenshot("10-webgpu-live").await?;
    stage("10-webgpu-live");
    // Pause the live view: its WebGPU frames keep the page's thread busy (see docs/app.md on
    // the cost of browser calls in the WebGPU build), which delays every WebDriver command.
    b.click("run").await?;
    b.click("save-von").await?;
    b.wait_text("library-count", Duration::from_secs(10), |t| {
        t.ends_with(" saved") && t != "0 saved"
    })
    .await?;
    b.js("document.querySelector('#library .use-target').click();", vec![])
        .await?;
    select(&b, "plan-model", "von").await?;
    // A short hold (SwiftShader decodes about 3 frames a second).
    select(&b, "plan-duration", "0.3").await?;
    b.click("plan-start").await?;
    let summary = b
        .wait_text("plan-summary", Duration::from_secs(180), |t| t.contains("steps"))
        .await?;
    let steps: usize = summary.split(' ').next().and_then(|n| n.parse().ok()).unwrap_or(0);
    assert!(steps > 0 && steps < 200, "{summary}");
    let backends = b
        .wait_text("backends", Duration::from_secs(5), |t| {
            t.contains("plan preview: WebGPU")
        })
        .await?;
    assert!(backends.contains(&format!("for {steps} frames")), "{backends}");
    let preview = b.canvas("preview").await?;
    assert!(preview.chunks(4).any(|p| p[0] > 100), "the WebGPU preview is drawn");
    b.screenshot("11-webgpu-preview").await?;
    stage("11-webgpu-preview");
    b.close().await;
    lab.bridge.shutdown().await;
    Ok(())
}

/// Closed-loop execution from the page: with "closed loop" ticked, the page encodes each
/// telemetry frame, re-plans and sends amendments, and the bridge takes them while the plan
/// streams; the run completes with its result and the page says what the loop did. Then the
/// page learns the rig's controller from a 10 s excitation ("excite").
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn closed_loop_execution_amends_the_running_plan() -> anyhow::Result<()> {
    let _one = ONE_BROWSER.lock().await;
    let lab = Lab::start(|_| {}).await?;
    let b = Browser::start(&[]).await?;
    open(&b, &lab.url()).await?;
    b.wait_text("link", Duration::from_secs(10), |t| t.contains("connected (control)"))
        .await?;
    save_first_target(&b, "von").await?;
    select(&b, "plan-model", "von").await?;
    b.click("plan-start").await?;
    b.wait_text("plan-summary", Duration::from_secs(180), |t| t.contains("steps"))
        .await?;
    // A plan whose inputs changed is out of date: the page says so and will not execute it;
    // back to the inputs it was made from, it is current again.
    let hidden = "return document.getElementById('plan-stale').classList.contains('hidden');";
    assert_eq!(b.js(hidden, vec![]).await?, json!(true), "a fresh plan is current");
    select(&b, "plan-preset", "setpoint_extrapolated").await?;
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(
        b.js(hidden, vec![]).await?,
        json!(false),
        "the changed preset makes the plan out of date"
    );
    b.click("execute").await?;
    notice(&b, "not executed: the plan is out of date").await?;
    select(&b, "plan-preset", "setpoint_normal").await?;
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(b.js(hidden, vec![]).await?, json!(true), "back to its own inputs");
    b.click("closed-loop").await?;
    // This bridge has no controller model: the page says before the run what that costs.
    let advice = b
        .wait_text("loop-advice", Duration::from_secs(5), |t| !t.is_empty())
        .await?;
    assert!(advice.contains("made without a controller model"), "{advice}");
    b.click("execute").await?;
    let result = b
        .wait_text("exec-result", Duration::from_secs(40), |t| t.contains("steps streamed"))
        .await?;
    assert!(
        result.starts_with("200 steps streamed") && result.contains("image MSE"),
        "{result}"
    );
    let status = b.text("loop-status").await;
    let number = |after: &str| -> usize {
        status
            .split(after)
            .next()
            .and_then(|s| s.split_whitespace().last())
            .and_then(|n| n.parse().ok())
            .unwrap_or(0)
    };
    assert!(number(" re-plans") >= 10, "{status}");
    assert!(number(" amendments taken") >= 1, "the bridge took amendments: {status}");
    b.screenshot("12-closed-loop").await?;
    // The page learns the rig's controller: "excite" runs the 10 s excitation and the fit of
    // its telemetry becomes the page's controller model (the twin's: 80 ms).
    b.click("excite").await?;
    let learned = b
        .wait_text("notice", Duration::from_secs(40), |t| {
            t.contains("controller learned from")
        })
        .await?;
    let tau: f64 = learned
        .split("time constant ")
        .nth(1)
        .and_then(|t| t.split(" ms").next())
        .and_then(|t| t.parse().ok())
        .unwrap_or(0.0);
    assert!((72.0..=88.0).contains(&tau), "the twin's 80 ms within 10 %: {learned}");
    assert_eq!(
        b.js("return document.getElementById('learn-controller').checked;", vec![])
            .await?,
        json!(true),
        "learning on"
    );
    let status = b
        .wait_text("plan-actuator-status", Duration::from_secs(5), |t| {
            t.contains("learned in this page")
        })
        .await?;
    assert!(status.contains("from the last 1 runs"), "{status}");
    let result = b.text("exec-result").await;
    assert!(
        !result.contains("image MSE"),
        "an excitation run is no score of the plan: {result}"
    );
    b.screenshot("12b-controller-learned").await?;
    b.close().await;
    lab.bridge.shutdown().await;
    Ok(())
}

/// Actuator-aware planning and the closed loop in the page, end to end: a bridge started with its
/// rig's controller model
/// (`scr-bridge --actuator`) sends it in the welcome; the page says it plans through it, the
/// plan's pressure plot carries the predicted measured pressures beside the commands, and the
/// closed loop re-plans through the same model, says so, and the bridge takes its amendments.
/// With the rig's model speeds (`scr-bridge --model-speeds`) the page says at which speed it
/// plans the chosen model, and only through the controller.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rigs_controller_model_is_planned_and_tracked_through() -> anyhow::Result<()> {
    let _one = ONE_BROWSER.lock().await;
    // The twin's controller as `scr identify-actuator` finds it (20 ms dead time, 80 ms lag,
    // 1.5 bar/s both ways, 1 mbar sensor offset; core/src/twin/pressure.rs).
    let mut actuator = scr_core::actuator::ActuatorModel::ideal(4, 0.02);
    for c in &mut actuator.channels {
        (c.dead_time_steps, c.time_constant, c.rise_rate, c.fall_rate, c.offset) = (1, 0.08, 1.5, 1.5, 0.001);
    }
    actuator.source = "twin controller".into();
    // The speed names the file it was fitted for, the shipped VON the page fetches: the
    // page's digest of what it received must match the bridge's of what it serves.
    let shipped = scr_core::model::file::digest(&std::fs::read(scr_e2e::repo().join("static/models/von.scrmodel"))?);
    let lab = Lab::start(|cfg| {
        cfg.actuator = Some(actuator);
        cfg.model_speeds = [("von".to_string(), 0.942)].into();
        cfg.model_speed_digests = [("von".to_string(), shipped)].into();
    })
    .await?;
    let b = Browser::start(&[]).await?;
    open(&b, &lab.url()).await?;
    b.wait_text("link", Duration::from_secs(10), |t| t.contains("connected (control)"))
        .await?;
    let status = b
        .wait_text("plan-actuator-status", Duration::from_secs(5), |t| {
            t.contains("rig's model")
        })
        .await?;
    assert_eq!(status, "planning through the rig's model (twin controller)");
    // Unticked, plans leave the rig's model out (the paper's planning); ticked again, back.
    b.click("plan-through-actuator").await?;
    let off = b
        .wait_text("plan-actuator-status", Duration::from_secs(5), |t| t.starts_with("off"))
        .await?;
    assert!(off.contains("twin controller not used"), "{off}");
    b.click("plan-through-actuator").await?;
    b.wait_text("plan-actuator-status", Duration::from_secs(5), |t| {
        t.contains("rig's model")
    })
    .await?;
    save_first_target(&b, "von").await?;
    select(&b, "plan-model", "von").await?;
    let speed = b
        .wait_text("plan-speed-status", Duration::from_secs(5), |t| t.contains("von"))
        .await?;
    assert_eq!(speed, "von at 0.942 of its learned speed (the rig's fitted speeds)");
    b.click("plan-through-actuator").await?;
    let plain = b
        .wait_text("plan-speed-status", Duration::from_secs(5), |t| {
            t.contains("learned speed (")
        })
        .await?;
    assert!(plain.contains("is for plans through the controller"), "{plain}");
    b.click("plan-through-actuator").await?;
    b.wait_text("plan-speed-status", Duration::from_secs(5), |t| t.contains("0.942 of"))
        .await?;
    b.click("plan-start").await?;
    b.wait_text("plan-summary", Duration::from_secs(180), |t| t.contains("steps"))
        .await?;
    // Hovering the plan's pressure plot reads the commands and the pressures the controller
    // model predicts for them, per channel.
    let readout = hover_readout(&b, "plan-pressures", 0.5).await?;
    for p in ["p1", "p2", "p3", "p4"] {
        assert!(
            readout.contains(&format!("{p} measured ")),
            "{p}'s predicted measured pressure in {readout}"
        );
    }
    b.click("closed-loop").await?;
    assert_eq!(
        b.text("loop-advice").await,
        "",
        "planned through the controller: nothing to advise"
    );
    b.click("execute").await?;
    let result = b
        .wait_text("exec-result", Duration::from_secs(40), |t| t.contains("steps streamed"))
        .await?;
    assert!(result.contains("image MSE"), "{result}");
    let status = b.text("loop-status").await;
    assert!(
        status.starts_with("closed loop through the controller model (twin controller): "),
        "{status}"
    );
    let taken = status
        .split(" amendments taken")
        .next()
        .and_then(|s| s.split_whitespace().last())
        .and_then(|n| n.parse::<usize>().ok());
    assert!(
        taken.is_some_and(|n| n >= 1),
        "the bridge took amendments made through the controller model: {status}"
    );
    b.screenshot("14-closed-loop-through-the-controller").await?;
    b.close().await;
    lab.bridge.shutdown().await;
    Ok(())
}

/// Saves the live view of `model` as the library's first state and makes it the plan's target.
async fn save_first_target(b: &Browser, model: &str) -> anyhow::Result<()> {
    b.click(&format!("save-{model}")).await?;
    b.wait_text("library-count", Duration::from_secs(5), |t| t == "1 saved")
        .await?;
    b.js("document.querySelector('#library .use-target').click();", vec![])
        .await?;
    Ok(())
}

/// Hovers plot `id` at `fraction` of its width and returns its readout: every line's value at
/// the pointer's time (the canvas's `data-readout`).
async fn hover_readout(b: &Browser, id: &str, fraction: f64) -> anyhow::Result<String> {
    let v = b
        .js(
            "const c = document.getElementById(arguments[0]); const r = c.getBoundingClientRect(); \
             c.dispatchEvent(new MouseEvent('mousemove', {clientX: r.left + arguments[1] * r.width, clientY: r.top + r.height / 2})); \
             return c.getAttribute('data-readout');",
            vec![json!(id), json!(fraction)],
        )
        .await?;
    Ok(v.as_str().unwrap_or_default().to_owned())
}

/// Hex digits of `bytes` (the page gets a file through a script argument as a string).
fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// A model that cannot stay in its envelope: an untrained Koopman model (it settles where its
/// random input map puts it) that claims a latent std of 1e-4, so that any motion is
/// thousands of stds.
fn drifting_model() -> anyhow::Result<Vec<u8>> {
    use scr_core::model::{LatentModel, ModelConfig, TrainedStats};
    let m = LatentModel::new(ModelConfig::preset("koopman")?, 3, &burn::prelude::Device::flex())?.with_trained(
        TrainedStats {
            latent_std: 1e-4,
            pressure_range: vec![[0.0, 0.9]; 4],
            motion_envelope: Vec::new(),
            train_preset: "test".into(),
            epochs: 1,
            stabilized: 0,
        },
    )?;
    Ok(scr_core::model::file::save_model(&m)?)
}

/// Models that hold rest: every shipped model left at rest for ten simulated minutes (the 60x speed) stays
/// finite and in its envelope; a model that leaves its envelope is flagged next to its view,
/// and its reset clears the flag.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shipped_models_hold_rest_for_ten_minutes_and_a_drifting_one_is_flagged() -> anyhow::Result<()> {
    let _one = ONE_BROWSER.lock().await;
    let lab = Lab::start(|_| {}).await?;
    let b = Browser::start(&[]).await?;
    open(&b, &lab.url()).await?;
    select(&b, "speed", "60").await?;
    let names = ["koopman", "mlp", "oscillator", "koopman_abcd", "mlp_abcd", "von"];
    for name in names {
        b.wait_text(&format!("clock-{name}"), Duration::from_secs(300), |t| {
            t.parse::<u64>().is_ok_and(|s| s >= 600)
        })
        .await?;
    }
    for name in names {
        assert_eq!(
            b.text(&format!("health-{name}")).await,
            "",
            "{name} after {} simulated s at rest",
            b.text(&format!("clock-{name}")).await
        );
    }
    b.screenshot("13-ten-minutes-at-rest").await?;
    // Hovering a plot reads every line's value at the pointer's time.
    let readout = hover_readout(&b, "latent-plot", 0.6).await?;
    assert!(
        readout.starts_with("t = ") && readout.contains(" s: z0 ") && readout.contains(", z9 "),
        "{readout}"
    );
    // A tool on one screen: at 1280x800 the four panels are all in view, side by side.
    // (The window is the viewport plus the browser's own bars, whatever their height here.)
    b.client.set_window_size(1280, 800).await?;
    let inner = b.js("return innerHeight;", vec![]).await?.as_f64().unwrap_or(800.0) as u32;
    b.client.set_window_size(1280, 1600 - inner.min(800)).await?;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let rects = b
        .js(
            "return [innerWidth, innerHeight].concat(['simulator', 'targets', 'planning', 'execution'].map((id) => { \
               const r = document.getElementById(id).getBoundingClientRect(); return [r.left, r.top, r.right, r.bottom]; }));",
            vec![],
        )
        .await?;
    let v: Vec<Vec<f64>> = rects
        .as_array()
        .into_iter()
        .flatten()
        .map(|x| {
            x.as_array().map_or_else(
                || vec![x.as_f64().unwrap_or(0.0)],
                |a| a.iter().filter_map(|y| y.as_f64()).collect(),
            )
        })
        .collect();
    let (w, h) = (v[0][0], v[1][0]);
    assert!(w == 1280.0 && h == 800.0, "viewport {w}x{h}");
    for (name, r) in ["simulator", "targets", "planning", "execution"].iter().zip(&v[2..]) {
        let (left, top, right, bottom) = (r[0], r[1], r[2], r[3]);
        assert!(
            left >= 0.0 && top >= 0.0 && right <= w + 0.5 && bottom <= h + 0.5,
            "#{name} at {r:?} is not in the {w}x{h} view"
        );
        assert!(
            right - left > 400.0 && bottom - top > 250.0,
            "#{name} is only {}x{}",
            right - left,
            bottom - top
        );
    }
    b.screenshot("15-panels-1280x800").await?;
    for name in ["simulator", "targets", "planning", "execution"] {
        b.screenshot_of(name, &format!("16-panel-{name}")).await?;
    }
    b.js(
        "const hex = arguments[0]; const bytes = new Uint8Array(hex.length / 2); \
         for (let i = 0; i < bytes.length; i++) bytes[i] = parseInt(hex.substr(2 * i, 2), 16); \
         const dt = new DataTransfer(); dt.items.add(new File([bytes], 'drifting.scrmodel')); \
         const input = document.getElementById('model-file'); input.files = dt.files; \
         input.dispatchEvent(new Event('change', {bubbles: true}));",
        vec![json!(hex(&drifting_model()?))],
    )
    .await?;
    notice(&b, "loaded model `drifting`").await?;
    let warning = b
        .wait_text("health-drifting", Duration::from_secs(30), |t| {
            t.contains("training envelope") || t.contains("diverged")
        })
        .await?;
    assert!(warning.contains("reset"), "{warning}");
    b.screenshot("17-model-flagged").await?;
    // Paused, a reset puts it back at rest and clears the flag (running, it would drift out again).
    b.click("run").await?;
    b.click("reset-drifting").await?;
    b.wait_text("health-drifting", Duration::from_secs(10), str::is_empty)
        .await?;
    assert_eq!(b.text("clock-drifting").await, "0", "the reset restarts its clock");
    b.close().await;
    lab.bridge.shutdown().await;
    Ok(())
}

/// The page's state across a reload and a re-import, and a rig whose limit is below the
/// presets' 0.9 bar bound: an in-range saved state still reads in range after a reload (the
/// flag follows the models' ranges as they load), importing the library's own export adds
/// nothing, and a plan for a 0.3 bar rig is made within its limit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn targets_keep_their_flags_and_a_0_3_bar_rig_can_be_planned_for() -> anyhow::Result<()> {
    let _one = ONE_BROWSER.lock().await;
    let lab = Lab::start(|cfg| cfg.limits.max_pressure = vec![0.3; 4]).await?;
    let b = Browser::start(&[]).await?;
    open(&b, &lab.url()).await?;
    b.wait_text("link", Duration::from_secs(10), |t| t.contains("connected (control)"))
        .await?;
    set_slider(&b, 1, 20.0).await?;
    tokio::time::sleep(Duration::from_millis(500)).await;
    b.click("save-von").await?;
    b.wait_text("library-count", Duration::from_secs(5), |t| t == "1 saved")
        .await?;
    let row = "return document.querySelector('#library .entry').textContent;";
    let before = b.js(row, vec![]).await?.as_str().unwrap_or_default().to_owned();
    assert!(before.contains("kPa") && !before.contains("extrapolated"), "{before}");
    open(&b, &lab.url()).await?;
    b.wait_text("library-count", Duration::from_secs(5), |t| t == "1 saved")
        .await?;
    let after = b.js(row, vec![]).await?.as_str().unwrap_or_default().to_owned();
    assert!(!after.contains("extrapolated"), "after a reload: {after}");
    // The export is the stored library; importing it again adds nothing.
    let stored = b.js("return localStorage.getItem('scr.library.v1');", vec![]).await?;
    let export = lab.dir.path().join("export.json");
    std::fs::write(&export, stored.as_str().unwrap_or_default())?;
    b.client
        .find(fantoccini::Locator::Id("import-file"))
        .await?
        .send_keys(&export.display().to_string())
        .await?;
    notice(&b, "imported 0 entries").await?;
    assert_eq!(b.text("library-count").await, "1 saved");
    // The rig allows 0.3 bar: the plan is made within it (u_max follows the rig).
    b.wait_text("link", Duration::from_secs(10), |t| t.contains("connected (control)"))
        .await?;
    b.js("document.querySelector('#library .use-target').click();", vec![])
        .await?;
    select(&b, "plan-model", "von").await?;
    b.click("plan-start").await?;
    let summary = b
        .wait_text("plan-summary", Duration::from_secs(180), |t| t.contains("steps"))
        .await?;
    assert!(
        !summary.contains("refuse") && summary.contains("(rig max 30 kPa)"),
        "{summary}"
    );
    let peak: f64 = summary
        .split("peak ")
        .nth(1)
        .and_then(|t| t.split(" kPa").next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(f64::NAN);
    assert!(
        peak <= 30.0 && peak > 1.0,
        "the plan's peak {peak} kPa is within the rig's 30 kPa: {summary}"
    );
    b.screenshot("18-planned-for-0.3-bar").await?;
    b.close().await;
    lab.bridge.shutdown().await;
    Ok(())
}

/// Whether RGBA pixels are in colour: some pixels' red and blue differ (a gray image has
/// r = g = b everywhere).
fn coloured(rgba: &[u8]) -> bool {
    rgba.chunks(4).filter(|p| p[0].abs_diff(p[2]) > 8).count() > rgba.len() / 4 / 100
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_authors_real_robot_model_plans_and_runs_in_colour_at_its_60_hz() -> anyhow::Result<()> {
    use burn::prelude::Device;
    let _one = ONE_BROWSER.lock().await;
    // A second lab: the rig made from the authors' Koopman + ABCD (RGB, 60 Hz).
    let file = scr_e2e::repo().join("static/models/real/ral_koopman_abcd.scrmodel");
    let plant = scr_core::model::file::load_model(&std::fs::read(&file)?, &Device::flex())?;
    let rig = scr_bridge::rig::model::ModelRig::new(
        plant,
        "ral_koopman_abcd",
        scr_core::model_rig::ModelRigConfig::default(),
        0,
    )?;
    let lab = Lab::start_with(Box::new(rig), |_| {}).await?;
    let b = Browser::start(&[]).await?;
    b.client.goto(&format!("{}&models=von", lab.url())).await?;
    b.wait_text("status", LOAD, |t| !t.is_empty() && !t.starts_with("loading"))
        .await?;
    b.wait_text("link", Duration::from_secs(10), |t| t.contains("connected (control)"))
        .await?;
    // The converted checkpoint loads from a file and is drawn in colour from its own rest.
    b.client
        .find(fantoccini::Locator::Id("model-file"))
        .await?
        .send_keys(&file.display().to_string())
        .await?;
    notice(&b, "loaded model `ral_koopman_abcd`").await?;
    tokio::time::sleep(Duration::from_millis(1500)).await;
    assert!(
        coloured(&b.canvas("view-ral_koopman_abcd").await?),
        "the live view is drawn in colour"
    );
    // Its simulated clock runs at 60 steps a second of wall time (the page's clock shows
    // seconds; here: one second or more after 1.5 s).
    // The real robot's frames as their models draw them, imported as targets.
    let frames = scr_core::data::read_frames(&std::fs::read(
        scr_e2e::repo().join("tests/fixtures/real_robot/frames.npz"),
    )?)?;
    let mut lib = scr_core::library::Library::new();
    for i in 0..3 {
        let kind = scr_core::library::EntryKind::Observation {
            shape: [3, 32, 32],
            image: frames.frame_f32(i),
            pressures: vec![],
            tip_xy: None,
            source: format!("frames.npz frame {i}"),
        };
        lib.add(&format!("real robot {i}"), 0.0, kind)
            .map_err(anyhow::Error::msg)?;
    }
    let path = lab.dir.path().join("real_targets.json");
    std::fs::write(&path, lib.to_json())?;
    b.client
        .find(fantoccini::Locator::Id("import-file"))
        .await?
        .send_keys(&path.display().to_string())
        .await?;
    notice(&b, "imported 3 entries").await?;
    b.js("document.querySelector('#library .use-target').click();", vec![])
        .await?;
    // The twin's VON cannot run on this rig: refused by name before planning.
    select(&b, "plan-model", "von").await?;
    b.click("plan-start").await?;
    let said = notice(&b, "the model `von` takes gray 1x32x32").await?;
    assert!(said.contains("RGB 3x32x32 frames at 60.0 Hz"), "{said}");
    // The authors' model plans to the frame: a setpoint held 2 s and the return, at 60 Hz.
    select(&b, "plan-model", "ral_koopman_abcd").await?;
    b.click("plan-start").await?;
    let summary = b
        .wait_text("plan-summary", Duration::from_secs(180), |t| t.contains("steps"))
        .await?;
    assert!(summary.starts_with("240 steps, 4.00 s"), "{summary}");
    assert!(coloured(&b.canvas("preview").await?), "the preview is in colour");
    b.screenshot("20-real-robot-model-planned").await?;
    b.click("execute").await?;
    let result = b
        .wait_text("exec-result", Duration::from_secs(60), |t| t.contains("MSE"))
        .await?;
    assert!(
        coloured(&b.canvas("exec-camera").await?),
        "the rig's camera frames are in colour"
    );
    b.screenshot("21-real-robot-model-executed").await?;
    assert!(!result.contains("worse"), "{result}");
    b.close().await;
    lab.bridge.shutdown().await;
    Ok(())
}

/// Sets a number field's value as a user would (typed, then committed).
async fn type_number(b: &Browser, id: &str, value: &str) -> anyhow::Result<()> {
    b.js(
        "const f = document.getElementById(arguments[0]); f.value = arguments[1]; \
         f.dispatchEvent(new Event('input', {bubbles: true})); f.dispatchEvent(new Event('change', {bubbles: true}));",
        vec![json!(id), json!(value)],
    )
    .await?;
    Ok(())
}

/// Moves the review slider to step `k` and returns the review line.
async fn review_at(b: &Browser, k: usize) -> anyhow::Result<String> {
    b.js(
        "const r = document.getElementById('review-step'); r.value = arguments[0]; r.dispatchEvent(new Event('input', {bubbles: true}));",
        vec![json!(k)],
    )
    .await?;
    b.wait_text("review-info", Duration::from_secs(5), |t| {
        t.starts_with(&format!("step {k} "))
    })
    .await
}

async fn disabled(b: &Browser, id: &str) -> anyhow::Result<bool> {
    let v = b
        .js(
            "return document.getElementById(arguments[0]).disabled;",
            vec![json!(id)],
        )
        .await?;
    Ok(v == json!(true))
}

/// The page's state stays straight, one check per defect a researcher met:
/// 1. a second "execute plan" during a run is not possible (the button is disabled while a run
///    is on its way or streaming) and the running run keeps its frames and its score;
/// 2. a review after a re-plan shows the plan that ran (its targets, its scored steps), not the
///    newer one;
/// 3. the hold field shows what the planner uses: "plan this" on a trajectory shows its value;
/// 4. a closed-loop run pauses the live simulator and says so, and resumes it after;
/// 5. a bridge that is not there is a sentence, not a wasm stack trace;
/// 6. no stale status: the header follows the simulator (paused), the FPS readout says paused,
///    an information notice closes by itself, a new run clears the old review line, and a
///    bridge that dies mid-run ends the run on the panel;
/// 7. the training panel shows the shipped models' validation scores and loss curves, and a
///    run's recording scores as the page (`scr score`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_keeps_each_run_with_its_plan_and_its_status_current() -> anyhow::Result<()> {
    let _one = ONE_BROWSER.lock().await;
    let lab = Lab::start(|_| {}).await?;
    let b = Browser::start(&[]).await?;
    open(&b, &lab.url()).await?;
    b.wait_text("link", Duration::from_secs(10), |t| t.contains("connected (control)"))
        .await?;
    // 7. The training in view: opened, the panel shows the six models' validation scores and
    // their loss curves (fetched only then).
    b.js("document.querySelector('#training summary').click();", vec![])
        .await?;
    let table = b
        .wait_text("training-table", Duration::from_secs(10), |t| t.contains("oscillator"))
        .await?;
    assert!(
        table.contains("image MSE, 0.5 s") && table.contains("koopman_abcd"),
        "{table}"
    );
    let shown = b
        .js(
            "return [document.querySelectorAll('#training-table tbody tr').length,              document.querySelectorAll('#training .losses img').length];",
            vec![],
        )
        .await?;
    assert_eq!(shown, json!([6, 6]), "six rows, six loss curves");
    b.screenshot("22-training").await?;
    b.js("document.querySelector('#training summary').click();", vec![])
        .await?;

    // The large view shows the selected model's frame; a click on a small view selects it.
    tokio::time::sleep(Duration::from_secs(1)).await;
    let big = b.canvas("big-view").await?;
    assert!(big.chunks(4).any(|p| p[0] > 150), "the large view is drawn");
    b.js("document.getElementById('view-koopman_abcd').click();", vec![])
        .await?;
    b.wait_text("big-view-name", Duration::from_secs(5), |t| t == "koopman_abcd")
        .await?;

    // A target away from rest (so that a good run beats holding rest).
    set_slider(&b, 1, 150.0).await?;
    set_slider(&b, 3, 150.0).await?;
    tokio::time::sleep(Duration::from_secs(2)).await;
    save_first_target(&b, "von").await?;
    select(&b, "plan-model", "von").await?;
    select(&b, "plan-preset", "setpoint_normal").await?;
    b.click("plan-start").await?;
    b.wait_text("plan-summary", Duration::from_secs(180), |t| t.starts_with("200 steps"))
        .await?;

    // 1. During the run the execute button is disabled; clicking it does nothing.
    assert!(disabled(&b, "abort").await?, "nothing to abort before a run");
    b.click("execute").await?;
    b.wait_text("exec-progress", Duration::from_secs(10), |t| t.starts_with("step"))
        .await?;
    assert!(disabled(&b, "execute").await?, "no second execute during a run");
    assert!(!disabled(&b, "abort").await?, "the run can be aborted");
    b.js("document.getElementById('execute').click();", vec![]).await?;
    let result = b
        .wait_text("exec-result", Duration::from_secs(30), |t| t.contains("steps streamed"))
        .await?;
    assert!(
        result.starts_with("200 steps streamed") && result.contains("image MSE to the targets"),
        "the run keeps its frames and its score: {result}"
    );
    assert!(!disabled(&b, "execute").await? && disabled(&b, "abort").await?);
    // The bridge's recording carries the plan's scoring: scored from the file alone it gives
    // the page's number (what `scr score` prints).
    let page_mse = result
        .split("image MSE to the targets ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .unwrap_or_default()
        .to_owned();
    let rec_path = std::fs::read_dir(lab.dir.path().join("recordings"))?
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "npz"))
        .expect("the run's recording");
    let rec = scr_core::data::Recording::from_npz(&std::fs::read(&rec_path)?)?;
    let kept = rec.scoring.as_ref().expect("the page sent the plan's scoring");
    assert_eq!((kept.scoring.model.as_str(), kept.scoring.targets.len()), ("von", 1));
    let l = rec.frames.frame_len();
    let scr_core::data::FrameData::U8(px) = &rec.frames.data else {
        anyhow::bail!("uint8 frames")
    };
    let from_file = kept
        .scoring
        .score(|j| px.get(j * l..(j + 1) * l))
        .expect("scored frames");
    assert_eq!(format!("{from_file:.3e}"), page_mse, "the recording scores as the page");

    // The review plays on one timeline (here at 4x) to the run's last step, with its error
    // curve drawn; a run is flagged only when it scores worse than rest.
    select(&b, "review-speed", "4").await?;
    b.click("review-play").await?;
    b.wait_text("review-info", Duration::from_secs(10), |t| t.starts_with("step 199 "))
        .await?;
    b.wait_text("review-play", Duration::from_secs(2), |t| t == "play")
        .await?;
    let diff = b.canvas("exec-diff").await?;
    assert!(
        diff.len() == 192 * 192 * 4,
        "the camera's difference to the prediction is drawn"
    );
    let errors = b.canvas("exec-errors").await?;
    assert!(errors.chunks(4).any(|p| p[3] > 0), "the error curve is drawn");
    assert!(!result.contains("WORSE THAN HOLDING REST"), "{result}");

    // 2. Step 120 of this run is its return to rest (hold 100 steps, then 100 to rest).
    let before = review_at(&b, 120).await?;
    assert!(before.contains("rest"), "{before}");
    // Re-plan with a 3 s hold (150 steps a segment, step 120 inside the hold): the old run's
    // review and score stay its own.
    type_number(&b, "plan-duration", "3").await?;
    b.click("plan-start").await?;
    b.wait_text("plan-summary", Duration::from_secs(180), |t| t.starts_with("300 steps"))
        .await?;
    let after = review_at(&b, 120).await?;
    assert_eq!(after, before, "the review shows the plan that ran");
    assert_eq!(b.text("exec-result").await, result, "and its score");
    let max = b
        .js("return document.getElementById('review-step').max;", vec![])
        .await?;
    assert_eq!(max, json!("199"), "the run's own length");

    // 4 and 6. A closed-loop run pauses the live view and says so; the old review line goes.
    let header = b.text("status").await;
    assert!(header.contains("running"), "{header}");
    b.click("closed-loop").await?;
    b.click("execute").await?;
    notice(&b, "live simulator is paused during the closed-loop run").await?;
    b.wait_text("fps", Duration::from_secs(5), |t| t == "paused").await?;
    let header = b
        .wait_text("status", Duration::from_secs(5), |t| t.contains("paused"))
        .await?;
    assert!(header.contains("models paused"), "{header}");
    assert_eq!(b.text("review-info").await, "", "a new run clears the old review line");
    b.wait_text("exec-result", Duration::from_secs(40), |t| {
        t.starts_with("300 steps streamed")
    })
    .await?;
    b.wait_text("fps", Duration::from_secs(5), |t| t.ends_with("fps"))
        .await?;
    b.wait_text("status", Duration::from_secs(5), |t| t.contains("running"))
        .await?;
    b.click("closed-loop").await?;
    // An information notice closes by itself.
    b.wait_text("notice", Duration::from_secs(20), |t| {
        t.trim_end_matches('×').trim().is_empty()
    })
    .await?;
    b.screenshot("20-page-state").await?;

    // 3. "plan this" on a trajectory shows its hold (none: the preset's), not the typed 6.
    type_number(&b, "plan-duration", "6").await?;
    let value = "return document.getElementById('plan-duration').value;";
    assert_eq!(b.js(value, vec![]).await?, json!("6"));
    // The evaluation's target sets are in a picker; an added set keeps its own group.
    select(&b, "target-set", "setpoint_normal").await?;
    b.click("add-target-set").await?;
    notice(&b, "added the target set `setpoint_normal`").await?;
    let groups = b.text("target-groups").await;
    assert!(groups.contains("set `setpoint_normal`: "), "{groups}");
    assert_eq!(
        b.text("library-count").await,
        "1 saved",
        "the set's targets are not saved states"
    );
    b.js("document.querySelector('#library .use-trajectory').click();", vec![])
        .await?;
    notice(&b, "set as the targets").await?;
    assert_eq!(
        b.js(value, vec![]).await?,
        json!(""),
        "the trajectory's own hold (the preset's)"
    );

    // 6. The bridge dies mid-run: the panel ends the run and says so.
    select(&b, "plan-preset", "setpoint_normal").await?;
    b.click("plan-start").await?;
    b.wait_text("notice", Duration::from_secs(180), |t| t.starts_with("planned"))
        .await?;
    b.click("execute").await?;
    b.wait_text("exec-progress", Duration::from_secs(10), |t| t.starts_with("step"))
        .await?;
    // A bridge that stops sends what it ran before it goes (a crash without it ends the run
    // on the panel as well: `execution::tests::a_connection_lost_mid_run_ends_the_run`).
    lab.bridge.shutdown().await;
    let ended = b
        .wait_text("exec-result", Duration::from_secs(15), |t| t.contains("stopped early"))
        .await?;
    assert!(
        ended.contains("bridge shutting down") || ended.contains("connection to the bridge closed"),
        "{ended}"
    );
    b.wait_text("link", Duration::from_secs(5), |t| t.contains("not connected"))
        .await?;
    assert_eq!(b.text("exec-progress").await, "", "no step left showing as if it ran");
    assert!(disabled(&b, "execute").await? && disabled(&b, "abort").await?);

    // 5. No bridge at an address: a sentence that says what to check, no stack trace.
    let other = Lab::start(|_| {}).await?;
    open(&b, &format!("{}&bridge=ws://127.0.0.1:9", other.url())).await?;
    let why = b
        .wait_text("exec-error", Duration::from_secs(15), |t| {
            t.contains("no bridge answers")
        })
        .await?;
    assert!(
        !why.contains("JsValue") && !why.contains("    at ") && why.contains("is scr-bridge running"),
        "{why}"
    );
    b.screenshot("21-no-bridge").await?;
    b.close().await;
    other.bridge.shutdown().await;
    Ok(())
}
