//! Execution: connect to a bridge (the one serving the page, or any named in `?bridge=` or the
//! field) with the token, see the rig, send the plan, watch commanded vs measured pressure and
//! the camera next to the prediction, abort; then the image MSE to the targets and the
//! recording's link. A failed connection is explained from the bridge's `/probe`.

use std::time::Duration;

use leptos::prelude::*;
use wasm_bindgen::JsCast;
use wasm_bindgen::prelude::*;

use super::Shared;
use crate::address::{self, BridgeAddress, Probe};
use crate::browser::{self, Line};
use crate::closed_loop::{LoopStats, PageLoop};
use crate::execution::{Link, Phase, RunRecord, Session, token_from_search};
use crate::learned_controller::{EXCITATION_ID, PageLearner, describe};
use crate::plot::COLOURS;
use scr_core::protocol::{ServerMessage, decode_server};

fn send(sh: &Shared, text: &str) -> bool {
    match sh.run.socket.read_value().as_ref() {
        Some(ws) if ws.ready_state() == web_sys::WebSocket::OPEN => ws.send_with_str(text).is_ok(),
        _ => false,
    }
}

fn draw_pressures(sh: &Shared, marker: Option<usize>) {
    sh.run.session.with_untracked(|s| {
        let m = s.commanded.iter().map(|r| r.len()).max().unwrap_or(0);
        let kpa = |rows: &[Vec<f64>], c: usize| {
            rows.iter()
                .map(|r| r.get(c).map_or(f64::NAN, |&p| crate::units::kpa(p)))
                .collect::<Vec<f64>>()
        };
        let mut series = Vec::new();
        for c in 0..m {
            series.push((c, false, kpa(&s.commanded, c)));
            series.push((c, true, kpa(&s.measured, c)));
        }
        let names = ["p1", "p2", "p3", "p4"];
        let lines: Vec<Line> = series
            .iter()
            .map(|(c, dashed, v)| Line {
                values: v,
                colour: COLOURS[*c % COLOURS.len()],
                dashed: *dashed,
                name: if *dashed {
                    ""
                } else {
                    names.get(*c).copied().unwrap_or("")
                },
            })
            .collect();
        // The rig's step (the twin's 20 ms before a welcome).
        let dt = s.limits.as_ref().map_or(scr_core::control::DT, |l| l.dt);
        let marks: Vec<f64> = s
            .run
            .as_ref()
            .map_or_else(Vec::new, |r| r.target_steps().iter().map(|&k| k as f64).collect());
        let axes = browser::Axes {
            title: "pressure: commanded (solid), measured (dashed); green: when a target is due",
            y: "kPa",
            dt,
            unnamed: "p",
            marks: &marks,
        };
        browser::plot("exec-pressures", &lines, marker.map(|k| k as f64), &axes);
    });
}

/// Where recent bridges are remembered in browser storage.
const RECENT_KEY: &str = "scr.bridges";

/// The closed loop of the running plan, if execution asked for one, and what it did.
#[derive(Clone, Copy)]
struct Loop {
    run: StoredValue<Option<PageLoop>, leptos::reactive::owner::LocalStorage>,
    stats: RwSignal<Option<LoopStats>>,
    /// The run paused the live simulator (it resumes when the run ends).
    paused_live: StoredValue<bool>,
}

impl Loop {
    /// The run ended: the live simulator resumes if the run paused it.
    fn ended(&self, sh: &Shared) {
        if self.paused_live.get_value() {
            self.paused_live.set_value(false);
            sh.live.running.set(true);
        }
    }
}

impl Loop {
    /// Feeds one bridge message to the closed loop: frames may give an amendment to send.
    fn feed(&self, sh: &Shared, msg: &ServerMessage) {
        if self.run.with_value(Option::is_none) {
            return;
        }
        let out = self.run.try_update_value(|lp| {
            let lp = lp.as_mut()?;
            Some((lp.feed_message(msg, &browser::now_ms), lp.stats.clone()))
        });
        let Some(Some((fed, stats))) = out else { return };
        match fed {
            Ok((amend, done)) => {
                if let Some(m) = amend {
                    send(sh, &m);
                }
                if done {
                    self.run.set_value(None);
                }
            }
            // The loop stops; the plan runs on open loop, and the page says why.
            Err(e) => {
                self.run.set_value(None);
                sh.say(true, format!("closed loop stopped, the plan runs on open loop: {e}"));
            }
        }
        self.stats.set(Some(stats));
    }
}

fn on_message(sh: &Shared, text: &str, addr: &BridgeAddress, lp: Loop) {
    // Decoded once, for the closed loop and the session both.
    let msg = decode_server(text).map_err(|e| e.message);
    if let Ok(m) = &msg {
        lp.feed(sh, m);
    }
    let mut telemetry_step = None;
    let was_ready = sh.run.session.with_untracked(|s| matches!(s.link, Link::Ready(_)));
    sh.run.session.update(|s| {
        if let Err(e) = msg.and_then(|m| s.apply(m)) {
            s.error = Some(e);
        }
        if !was_ready && matches!(s.link, Link::Ready(_)) {
            let mut recent: Vec<String> = browser::load_setting(RECENT_KEY).unwrap_or_default();
            address::remember(&mut recent, addr);
            browser::save_setting(RECENT_KEY, &recent);
        }
        telemetry_step = s.frames.len().checked_sub(1);
        if let Some(k) = telemetry_step {
            if let Some(Some(frame)) = s.frames.get(k) {
                browser::put_frame_u8("exec-camera", frame);
            }
            // The prediction of the plan that runs (not of a plan made since), and where the
            // camera differs from it.
            if let Some(f) = s.run.as_ref().and_then(|r| r.predicted(k)) {
                browser::put_frame_u8("exec-predicted", f);
                if let Some(Some(cam)) = s.frames.get(k)
                    && let Some(d) = crate::execution::difference(cam, f)
                {
                    browser::put_frame_u8("exec-diff", &d);
                }
            }
        }
    });
    if telemetry_step.is_some_and(|k| k % 5 == 0) {
        draw_pressures(sh, None);
    }
    if text.contains("\"completed\"") {
        lp.ended(sh);
        draw_pressures(sh, None);
        draw_errors(sh, None);
        if sh.run.learning.get_untracked() {
            learn_from_run(sh);
        }
    }
}

/// The finished run goes to the page's learner; a fit becomes the page's controller model
/// (as a loaded file does: plans and the closed loop go through it, the plan is out of date).
fn learn_from_run(sh: &Shared) {
    let fitted = sh
        .run
        .session
        .with_untracked(|s| sh.run.learner.try_update_value(|l| l.take(s)));
    match fitted {
        Some(Ok(model)) => {
            sh.say(false, format!("{}; plan again to plan through it", describe(&model)));
            sh.planning.actuator.set(Some(model));
        }
        Some(Err(e)) => sh.say(
            true,
            format!("no controller learned yet: {e} (\"excite\" runs a 10 s excitation)"),
        ),
        None => {}
    }
}

/// Runs the excitation the learner starts from (10 s within the rig's limits) and turns
/// learning on.
fn excite(sh: Shared) {
    let Some(limits) = sh.run.session.with_untracked(|s| s.limits.clone()) else {
        return sh.say(true, "connect to the bridge first");
    };
    let plan = PageLearner::excitation(&limits);
    let id = format!("{EXCITATION_ID}-{}", (browser::epoch_ms() / 1000.0) as u64);
    // An excitation run is no run of the page's plan: it has no score.
    let record = RunRecord {
        plan_id: id,
        plan,
        targets: Vec::new(),
        rest: Vec::new(),
        preview: Vec::new(),
        scored: false,
        model_digest: String::new(),
    };
    let msgs = match sh.run.session.try_update(|s| s.execute(record)) {
        Some(Ok(msgs)) => msgs,
        Some(Err(e)) => return sh.say(true, e),
        None => return,
    };
    sh.run.learning.set(true);
    for m in msgs {
        if !send(&sh, &m) {
            return sh.say(true, "not connected to the bridge");
        }
    }
}

/// Shows step `k` of the last run (or opened recording): its camera frame, and where the
/// run has its plan (every run of the page; a recording opened with the plan that made it),
/// the prediction and the target of that step side by side; the pressure plot's cursor at
/// it. Returns the step's line.
fn show_review(sh: &Shared, k: usize) -> String {
    let text = sh.run.session.with_untracked(|s| {
        let frame = s.frames.get(k)?.clone();
        if let Some(f) = &frame {
            browser::put_frame_u8("exec-camera", f);
        }
        let planned = s.review(k).map(|r| {
            if let Some(f) = s.run.as_ref().and_then(|run| run.predicted(k)) {
                browser::put_frame_u8("exec-predicted", f);
                if let Some(d) = frame.as_deref().and_then(|cam| crate::execution::difference(cam, f)) {
                    browser::put_frame_u8("exec-diff", &d);
                }
            }
            if let Some(t) = &r.target {
                let t: Vec<u8> = t.iter().map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
                browser::put_frame_u8("exec-target", &t);
            }
            r.describe(s.run.as_ref().map_or(scr_core::control::DT, |run| run.plan.dt))
        });
        Some(planned.unwrap_or_else(|| {
            let dt = s.limits.as_ref().map_or(scr_core::control::DT, |l| l.dt);
            format!(
                "step {k} (t = {:.2} s): camera only (no plan of this page made this run)",
                (k + 1) as f64 * dt
            )
        }))
    });
    draw_pressures(sh, Some(k));
    draw_errors(sh, Some(k));
    text.unwrap_or_else(|| "nothing to review yet: execute a plan or open a recording".into())
}

/// The review's error curve: each step's frame MSE to the target it is scored against or
/// approaches next, with the review's cursor.
fn draw_errors(sh: &Shared, marker: Option<usize>) {
    sh.run.session.with_untracked(|s| {
        let values: Vec<f64> = s.step_errors().into_iter().map(|e| e.unwrap_or(f64::NAN)).collect();
        let dt = s.limits.as_ref().map_or(scr_core::control::DT, |l| l.dt);
        let before: Vec<f64> = s
            .previous
            .as_ref()
            .map_or_else(Vec::new, |(_, e)| e.iter().map(|e| e.unwrap_or(f64::NAN)).collect());
        let before_name = s
            .previous
            .as_ref()
            .map(|(id, _)| format!("the run before ({id})"))
            .unwrap_or_default();
        let mut lines = vec![Line {
            values: &values,
            colour: COLOURS[0],
            dashed: false,
            name: "this run: frame MSE to its target",
        }];
        if !before.is_empty() {
            lines.push(Line {
                values: &before,
                colour: COLOURS[1],
                dashed: true,
                name: &before_name,
            });
        }
        let marks: Vec<f64> = s
            .run
            .as_ref()
            .map_or_else(Vec::new, |r| r.target_steps().iter().map(|&k| k as f64).collect());
        let axes = browser::Axes {
            title: "image error per step (frame to the target it is scored against or approaches next)",
            y: "MSE",
            dt,
            unnamed: "e",
            marks: &marks,
        };
        browser::plot("exec-errors", &lines, marker.map(|k| k as f64), &axes);
    });
}

/// The review's playback: the step shown, whether it plays, and its timer.
#[derive(Clone, Copy)]
struct Playback {
    step: RwSignal<usize>,
    playing: RwSignal<bool>,
    timer: StoredValue<Option<leptos::prelude::IntervalHandle>>,
}

impl Playback {
    /// Stops playing (its timer with it).
    fn stop(&self) {
        self.playing.set(false);
        if let Some(h) = self.timer.write_value().take() {
            h.clear();
        }
    }

    /// Plays the review from the step shown (from the start at its end) at `speed` times the
    /// rig's real time, until the last step, a pause, or a new run.
    fn play(self, sh: Shared, review: RwSignal<String>, speed: f64) {
        self.stop();
        let (n, dt) = sh.run.session.with_untracked(|s| {
            (
                s.frames.len(),
                s.limits.as_ref().map_or(scr_core::control::DT, |l| l.dt),
            )
        });
        if n == 0 {
            return;
        }
        if self.step.get_untracked() + 1 >= n {
            self.step.set(0);
        }
        self.playing.set(true);
        // One tick of about 33 ms (a page frame) shows as many steps as the speed covers.
        let per_tick = ((0.033 / dt) * speed).max(1.0).round() as usize;
        let handle = set_interval_with_handle(
            move || {
                if sh.run.session.with_untracked(|s| s.phase != Phase::Reviewing) {
                    return self.stop();
                }
                let k = (self.step.get_untracked() + per_tick).min(n - 1);
                self.step.set(k);
                review.set(show_review(&sh, k));
                if k + 1 >= n {
                    self.stop();
                }
            },
            Duration::from_millis(33),
        );
        self.timer.set_value(handle.ok());
    }
}

/// The run record of the page's plan `p`, uploaded as `plan_id`.
fn record_of(sh: &Shared, p: &crate::planner::PlanOutcome, plan_id: &str) -> RunRecord {
    RunRecord {
        plan_id: plan_id.to_owned(),
        plan: p.plan.clone(),
        targets: p.target_images.clone(),
        rest: p.rest_image.clone(),
        preview: p.preview.clone(),
        scored: true,
        model_digest: sh
            .live
            .models
            .with_untracked(|ms| super::planning::model_digest(ms, &p.plan.model)),
    }
}

/// Reads a recording chosen in the file input into the run review.
fn open_recording(sh: Shared, ev: leptos::ev::Event, review: RwSignal<String>) {
    use wasm_bindgen::JsCast;
    let Some(input) = ev.target().and_then(|t| t.dyn_into::<web_sys::HtmlInputElement>().ok()) else {
        return;
    };
    leptos::task::spawn_local(async move {
        match browser::read_file(&input).await {
            Ok((name, bytes)) => {
                let record = sh
                    .planning
                    .plan
                    .with_untracked(|p| p.as_ref().map(|p| record_of(&sh, p, &name)));
                let opened = sh.run.session.try_update(|s| s.open_recording(&bytes, &name, record));
                match opened {
                    Some(Ok(steps)) => {
                        sh.say(false, format!("opened {name}: {steps} steps to review"));
                        review.set(show_review(&sh, 0));
                    }
                    Some(Err(e)) => sh.say(true, e),
                    None => {}
                }
            }
            Err(e) => sh.say(true, e),
        }
        input.set_value("");
    });
}

/// What the bridge's `/probe` says, or why it could not be asked.
async fn probe(addr: &BridgeAddress) -> Result<Probe, String> {
    let bytes = crate::fetch::bytes(&addr.probe_url()).await?;
    serde_json::from_slice(&bytes).map_err(|e| format!("{} is not a bridge's answer ({e})", addr.probe_url()))
}

fn connect(sh: &Shared, bridge: &str, token: &str, connected: RwSignal<Option<BridgeAddress>>, lp: Loop) {
    if let Some(old) = sh.run.socket.write_value().take() {
        let _ = old.close();
    }
    let addr = match BridgeAddress::parse(bridge) {
        Ok(a) => a,
        Err(e) => return sh.run.session.update(|s| s.error = Some(e)),
    };
    let (_, origin) = browser::location();
    if let Some(why) = address::blocked(&origin, &addr) {
        return sh.run.session.update(|s| s.error = Some(why));
    }
    let url = addr.socket_url(token);
    let ws = match web_sys::WebSocket::new(&url) {
        Ok(ws) => ws,
        Err(e) => {
            return sh.run.session.update(|s| {
                s.error = Some(format!(
                    "the browser will not open {}: {}",
                    addr.as_str(),
                    browser::js_error(&e)
                ))
            });
        }
    };
    connected.set(Some(addr.clone()));
    let hello = sh.run.session.try_update(|s| {
        s.error = None;
        s.hello(token)
    });
    let hello = hello.unwrap_or_default();
    {
        let ws2 = ws.clone();
        let onopen = Closure::<dyn FnMut()>::new(move || {
            let _ = ws2.send_with_str(&hello);
        });
        ws.set_onopen(Some(onopen.as_ref().unchecked_ref()));
        onopen.forget();
    }
    {
        let sh = *sh;
        let addr = addr.clone();
        let onmessage = Closure::<dyn FnMut(web_sys::MessageEvent)>::new(move |ev: web_sys::MessageEvent| {
            if let Some(text) = ev.data().as_string() {
                on_message(&sh, &text, &addr, lp);
            }
        });
        ws.set_onmessage(Some(onmessage.as_ref().unchecked_ref()));
        onmessage.forget();
    }
    {
        let sh = *sh;
        let token = token.to_owned();
        let onclose = Closure::<dyn FnMut(web_sys::CloseEvent)>::new(move |ev: web_sys::CloseEvent| {
            // Closed before `welcome`: the upgrade was refused or nothing listens; the
            // browser hides which, so ask the bridge.
            let refused = sh
                .run
                .session
                .with_untracked(|s| s.link == Link::Connecting && s.error.is_none());
            sh.run.session.update(|s| s.closed(&format!("code {}", ev.code())));
            lp.ended(&sh);
            sh.run.socket.write_value().take();
            if refused {
                let (addr, token) = (addr.clone(), token.clone());
                leptos::task::spawn_local(async move {
                    let (_, origin) = browser::location();
                    let why = address::diagnose(&origin, &addr, probe(&addr).await, &token);
                    sh.run.session.update(|s| s.error = Some(why));
                });
            }
        });
        ws.set_onclose(Some(onclose.as_ref().unchecked_ref()));
        onclose.forget();
    }
    *sh.run.socket.write_value() = Some(ws);
}

/// The closed loop for plan `p` uploaded as `id`: the plan's model loaded afresh on the CPU
/// (the live copy may be on WebGPU and busy with the live view), the rig's limits.
fn start_loop(sh: &Shared, p: &crate::planner::PlanOutcome, id: &str) -> Result<PageLoop, String> {
    let limits = sh
        .run
        .session
        .with_untracked(|s| s.limits.clone())
        .ok_or("not connected to a rig")?;
    let bytes = sh
        .live
        .bytes
        .with_value(|b| b.get(&p.plan.model).cloned())
        .ok_or_else(|| format!("model `{}` is not loaded", p.plan.model))?;
    let model = scr_core::model::file::load_model(&bytes, &burn::prelude::Device::flex()).map_err(|e| e.to_string())?;
    let aim = p.latent_rest.as_ref().map(|rest| (p.latent_targets.as_slice(), rest));
    let speed = p.inputs.as_ref().map_or(1.0, |job| job.speed);
    let mut lp = PageLoop::new(
        model,
        speed,
        &p.plan,
        id,
        &p.rest_image,
        &limits,
        scr_core::control::mpc::TrackerConfig::default(),
        aim,
    )?;
    // A plan made through the controller model is tracked through it too.
    if let Some(a) = p.inputs.as_ref().and_then(|job| job.actuator.clone()) {
        lp.through_actuator(a)?;
    }
    Ok(lp)
}

/// The bridge to offer first: `?bridge=` (a bad one is said in `error`), else the page's own
/// origin where a bridge serves the page (asked at `probe`), else none (a static site).
fn initial_bridge(sh: Shared, bridge: RwSignal<String>, served: RwSignal<Option<bool>>) {
    let (search, origin) = browser::location();
    match address::from_search(&search) {
        Some(Ok(a)) => bridge.set(a.as_str()),
        Some(Err(e)) => sh.run.session.update(|s| s.error = Some(e)),
        None => {}
    }
    leptos::task::spawn_local(async move {
        let here = match BridgeAddress::of_page(&origin) {
            Ok(a) => probe(&a).await.is_ok_and(|p| p.bridge == "scr-bridge"),
            Err(_) => false,
        };
        served.set(Some(here));
        if here
            && bridge.get_untracked().is_empty()
            && let Ok(a) = BridgeAddress::of_page(&origin)
        {
            bridge.set(a.as_str());
        }
    });
}

/// Heartbeats every 250 ms keep the bridge's watchdog from venting while we are in control.
fn send_heartbeats(sh: Shared) {
    set_interval(
        move || {
            if matches!(sh.run.session.with_untracked(|s| s.link.clone()), Link::Ready(_)) {
                let hb = sh.run.session.try_update(|s| s.heartbeat()).unwrap_or_default();
                send(&sh, &hb);
            }
        },
        Duration::from_millis(250),
    );
}

/// Uploads and executes the current plan, starting the closed loop first when it is ticked
/// (a loop that cannot start leaves the plan to run open loop, with a notice).
fn execute_plan(sh: Shared, lp: Loop, closed: bool, review: RwSignal<String>) {
    // Only a plan made from the page's inputs as they are now goes to the robot.
    let inputs = sh
        .planning
        .plan
        .with_untracked(|p| p.as_ref().and_then(|p| p.inputs.clone()));
    if let Some(inputs) = inputs
        && super::planning::current_job(&sh).map_or(true, |now| !now.same_inputs(&inputs))
    {
        return sh.say(true, format!("not executed: the plan is {}", super::planning::STALE));
    }
    // A plan of a model of another camera or rate than the rig's is refused by name.
    let model = sh
        .planning
        .plan
        .with_untracked(|p| p.as_ref().map(|p| p.plan.model.clone()))
        .unwrap_or_default();
    let format = sh
        .live
        .sim
        .with_value(|sim| sim.iter().find(|m| m.name == model).map(|m| m.model.config().format()));
    if let (Some(mine), Some(rig)) = (format, sh.run.session.with_untracked(|s| s.rig_format()))
        && let Err(e) = mine.check_against(&rig, &format!("the model `{model}`"), "the connected rig")
    {
        return sh.say(true, format!("not executed: {e}"));
    }
    let Some(record) = sh.planning.plan.with_untracked(|p| {
        p.as_ref().map(|p| {
            record_of(
                &sh,
                p,
                &format!("{}-{}", p.plan.model, (browser::epoch_ms() / 1000.0) as u64),
            )
        })
    }) else {
        return sh.say(true, "plan first, then execute");
    };
    let id = record.plan_id.clone();
    let msgs = match sh.run.session.try_update(|s| s.execute(record)) {
        Some(Ok(msgs)) => msgs,
        Some(Err(e)) => return sh.say(true, e),
        None => return,
    };
    review.set(String::new());
    lp.stats.set(None);
    lp.run.set_value(None);
    if closed {
        let started = sh
            .planning
            .plan
            .with_untracked(|p| p.as_ref().map(|p| start_loop(&sh, p, &id)));
        match started {
            Some(Ok(l)) => {
                lp.run.set_value(Some(l));
                // The live view yields the page's thread to the tracker while the run lasts
                // (with both running, re-plans came late); it resumes after the run.
                if sh.live.running.get_untracked() {
                    sh.live.running.set(false);
                    lp.paused_live.set_value(true);
                    sh.say(
                        false,
                        "the live simulator is paused during the closed-loop run (it resumes after it)",
                    );
                }
            }
            Some(Err(e)) => sh.say(true, format!("closed loop not started, the plan runs open loop: {e}")),
            None => {}
        }
    }
    for m in msgs {
        if !send(&sh, &m) {
            return sh.say(true, "not connected to the bridge: connect, then execute");
        }
    }
}

/// After a run: steps streamed, why it stopped early, the image MSE to the targets, the
/// schedule's timing and the link to the bridge's recording.
fn run_result(sh: Shared, connected: RwSignal<Option<BridgeAddress>>, token: RwSignal<String>) -> impl IntoView {
    let session = sh.run.session;
    view! {
        <p id="exec-result">{move || session.with(|s| s.result.as_ref().map(|r| {
            let timing = r.timing.map(|t| format!("; schedule p99 {:.3} ms, max {:.3} ms", t.p99_ms, t.max_ms)).unwrap_or_default();
            view! {
                <span>{format!("{}{timing}. ", r.summary())}</span>
                <a id="recording-link" href=connected.with_untracked(|a| a.as_ref().map(|a| a.recording_url(&r.recording_id, &token.get_untracked())).unwrap_or_default())>{format!("recording {}", r.recording_id)}</a>
            }
        }))}</p>
    }
}

/// What the connection is: closed, connecting, or connected in a role to which rig.
fn link_status(s: &Session) -> String {
    match &s.link {
        Link::Closed => "not connected".to_string(),
        Link::Connecting => "connecting…".to_string(),
        Link::Ready(role) => match &s.rig {
            Some(r) => {
                let camera = r
                    .camera
                    .as_deref()
                    .map(|c| format!(", camera {c}"))
                    .unwrap_or_else(|| ", no camera".into());
                format!(
                    "connected ({role:?}); rig {} ({}{camera}) {:?}",
                    r.kind, r.firmware, r.state
                )
                .to_lowercase()
            }
            None => format!("connected ({role:?})"),
        },
    }
}

/// With a token in the URL, connects once, as soon as the bridge to use is known.
fn connect_when_known(
    sh: Shared,
    bridge: RwSignal<String>,
    served: RwSignal<Option<bool>>,
    token: RwSignal<String>,
    connected: RwSignal<Option<BridgeAddress>>,
    lp: Loop,
) {
    Effect::new(move |done: Option<bool>| {
        if done == Some(true) || served.get().is_none() {
            return done.unwrap_or(false);
        }
        let b = bridge.get_untracked();
        if !b.is_empty() {
            connect(&sh, &b, &token.get_untracked(), connected, lp);
        }
        true
    });
}

/// The execution panel: bridge and token, rig status, execute and abort, telemetry and the run's result.
pub fn section(sh: Shared) -> impl IntoView {
    let (search, origin) = browser::location();
    let token = RwSignal::new(token_from_search(&search).unwrap_or_default());
    let bridge = RwSignal::new(String::new());
    let served = RwSignal::new(None::<bool>);
    let connected = RwSignal::new(None::<BridgeAddress>);
    let lp = Loop {
        run: StoredValue::new_local(None),
        stats: RwSignal::new(None),
        paused_live: StoredValue::new(false),
    };
    let closed = RwSignal::new(false);
    // The review line of the step the slider shows (empty until it is moved; cleared by a new run).
    let review = RwSignal::new(String::new());
    // The review's playback and its speed.
    let playback = Playback {
        step: RwSignal::new(0usize),
        playing: RwSignal::new(false),
        timer: StoredValue::new(None),
    };
    let (step, playing) = (playback.step, playback.playing);
    let speed = RwSignal::new(1.0f64);
    let recent: Vec<String> = browser::load_setting(RECENT_KEY).unwrap_or_default();
    initial_bridge(sh, bridge, served);
    let session = sh.run.session;
    let plan = sh.planning.plan;
    send_heartbeats(sh);
    if !token.get_untracked().is_empty() {
        connect_when_known(sh, bridge, served, token, connected, lp);
    }
    let connect_click = {
        let origin = origin.clone();
        move |_| {
            // The field is filled once the page has asked its own origin; before that (or
            // cleared) the bridge serving the page is meant.
            let b = bridge.get_untracked();
            let b = if b.trim().is_empty() { origin.clone() } else { b };
            connect(&sh, &b, &token.get_untracked(), connected, lp)
        }
    };
    let no_bridge_help = move || {
        if served.get() == Some(true) && token.with(String::is_empty) {
            return Some(format!(
                "This bridge needs its access token to run plans: {}.",
                address::WHERE_THE_TOKEN_IS
            ));
        }
        (served.get() == Some(false) && bridge.with(String::is_empty)).then(|| format!(
            "No bridge serves this page: the simulator, library, drawing and planning work here without one. To execute a plan on a rig, start the bridge on the lab PC with `scr-bridge --allow-origin {origin}` and open this page with ?bridge=ws://HOST:8080&token=TOKEN (or fill in both fields)."
        ))
    };
    let execute = move |_| execute_plan(sh, lp, closed.get_untracked(), review);
    let abort = {
        move |_| {
            let msg = sh.run.session.with_untracked(|s| s.abort());
            send(&sh, &msg);
        }
    };
    let link_text = move || session.with(link_status);
    let ready = move || session.with(|s| matches!(s.link, Link::Ready(_)));

    view! {
        <section class="panel" id="execution">
            <h2>"Execution"</h2>
            <p class="help" id="help-execution">"Connect to the bridge on the lab PC (its URL and token), run the plan on the robot open loop (or closed loop), then scrub through the run: camera, prediction and target at every step."</p>
            <p class="help" id="no-bridge">{no_bridge_help}</p>
            <div class="buttons">
                <label>"bridge "<input type="text" id="bridge" size="26" list="recent-bridges" placeholder="ws://HOST:8080"
                    prop:value=move || bridge.get() on:change=move |ev| bridge.set(event_target_value(&ev)) /></label>
                <datalist id="recent-bridges">{recent.into_iter().map(|r| view! { <option value=r></option> }).collect_view()}</datalist>
                <label>"token "<input type="text" id="token" size="34" prop:value=move || token.get()
                    on:change=move |ev| {
                        let t = event_target_value(&ev).trim().to_string();
                        // The address carries the token from now on (a reload or a bookmark keeps it).
                        browser::set_address_param("token", &t);
                        token.set(t);
                    } /></label>
                <button id="connect" on:click=connect_click>"connect"</button>
                <span id="link">{link_text}</span>
            </div>
            <p class="legend">{move || session.with(|s| s.limits.as_ref().map(|l| format!(
                "limits: at most {} kPa, a change of at most {:.1} kPa per step, at most {} steps of {} s",
                l.max_pressure.iter().map(|&p| format!("{:.0}", crate::units::kpa(p))).collect::<Vec<_>>().join(" / "),
                crate::units::kpa(l.max_step_change), l.max_steps, l.dt)).unwrap_or_default())}</p>
            <div class="buttons">
                <button id="execute" disabled=move || !ready() || plan.with(|p| p.is_none()) || !session.with(|s| s.phase.can_execute()) on:click=execute>"execute plan"</button>
                <button id="abort" class="danger" disabled=move || !ready() || !session.with(|s| s.phase.can_abort()) on:click=abort>"abort"</button>
                <label title="re-plan from the camera while the plan runs, sending each re-plan as an amendment (scr_core::control::mpc)">
                    <input type="checkbox" id="closed-loop" prop:checked=move || closed.get() on:change=move |ev| closed.set(event_target_checked(&ev)) />" closed loop"</label>
                <label title="fit the rig's pressure controller to the commanded and measured pressures of every run and plan through it (scr_core::actuator::learned)">
                    <input type="checkbox" id="learn-controller" prop:checked=move || sh.run.learning.get() on:change=move |ev| sh.run.learning.set(event_target_checked(&ev)) />" learn the controller"</label>
                <button id="excite" disabled=move || !ready() || !session.with(|s| s.phase.can_execute()) title="a 10 s excitation within the rig's limits, the first run to learn the controller from" on:click=move |_| excite(sh)>"excite (10 s)"</button>
                <span id="exec-progress">{move || session.with(|s| match s.phase {
                    Phase::Uploading => "sending the plan…".to_string(),
                    Phase::Running => format!("step {}", s.commanded.len()),
                    Phase::Idle | Phase::Reviewing => String::new(),
                })}</span>
            </div>
            <p class="legend" id="loop-advice">{move || crate::closed_loop::advice(closed.get(),
                plan.with(|p| p.as_ref().map(|p| p.inputs.as_ref().is_some_and(|j| j.actuator.is_some())))).unwrap_or_default()}</p>
            <p class="legend" id="loop-status">{move || lp.stats.get().map(|s| s.describe()).unwrap_or_default()}</p>
            <p class="error" id="exec-error">{move || session.with(|s| s.error.clone().unwrap_or_default())}</p>
            <div class="views">
                <figure><canvas id="exec-camera" class="view" width="192" height="192"></canvas><figcaption>"camera"</figcaption></figure>
                <figure><canvas id="exec-predicted" class="view" width="192" height="192"></canvas><figcaption>"predicted"</figcaption></figure>
                <figure><canvas id="exec-diff" class="view" width="192" height="192"></canvas><figcaption>"difference (x2)"</figcaption></figure>
                <figure class:hidden=move || session.with(|s| s.result.is_none())><canvas id="exec-target" class="view" width="192" height="192"></canvas><figcaption>"target (review)"</figcaption></figure>
            </div>
            <div class="buttons" class:hidden=move || session.with(|s| s.result.is_none())>
                <button id="review-play" on:click=move |_| if playing.get_untracked() { playback.stop() } else { playback.play(sh, review, speed.get_untracked()) }>
                    {move || if playing.get() { "pause" } else { "play" }}</button>
                <select id="review-speed" on:change=move |ev| speed.set(event_target_value(&ev).parse().unwrap_or(1.0))>
                    <option value="0.25">"0.25x"</option>
                    <option value="1" selected>"1x"</option>
                    <option value="4">"4x"</option>
                </select>
                <label title="scrub through the last run: camera, prediction and target of each step, the pressure plot's cursor">"review "
                    <input type="range" id="review-step" min="0" prop:max=move || session.with(|s| s.frames.len().saturating_sub(1))
                        prop:value=move || step.get().to_string()
                        on:input=move |ev| { playback.stop(); let k = event_target_value(&ev).parse().unwrap_or(0); step.set(k); review.set(show_review(&sh, k)); } /></label>
                <span id="review-info">{move || review.get()}</span>
                <button id="review-csv" title="every step: time, commanded and measured pressures (bar), its target and frame MSE"
                    on:click=move |_| { let csv = sh.run.session.with_untracked(|s| s.review_csv()); if let Err(e) = browser::download("review.csv", csv.as_bytes(), "text/csv") { sh.say(true, e) } }>"export CSV"</button>
                <button id="review-png" title="the pressure and error plots as PNG"
                    on:click=move |_| for (id, name) in [("exec-pressures", "review-pressures.png"), ("exec-errors", "review-errors.png")] { if let Err(e) = browser::download_canvas(id, name) { sh.say(true, e) } }>"export PNG"</button>
            </div>
            <div class="buttons">
                <label title="a recording from the bridge (or scr record): review it here, scored against the current plan when it has as many steps">"open a recording "
                    <input type="file" id="recording-file" accept=".npz" disabled=move || !session.with(|s| s.phase.can_execute()) on:change=move |ev| open_recording(sh, ev, review) /></label>
            </div>
            <canvas id="exec-pressures" class="plot" width="640" height="160"></canvas>
            <canvas id="exec-errors" class="plot" width="640" height="120" class:hidden=move || session.with(|s| s.result.is_none())></canvas>
            {run_result(sh, connected, token)}
        </section>
    }
}
