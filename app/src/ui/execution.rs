//! Execution: connect to the bridge with the token, see the rig, send the plan, watch commanded
//! vs measured pressure and the camera next to the prediction, abort; then the image MSE to the
//! targets and the recording's link.

use std::time::Duration;

use leptos::prelude::*;
use wasm_bindgen::JsCast;
use wasm_bindgen::prelude::*;

use super::Shared;
use crate::browser::{self, Line};
use crate::execution::{Link, recording_url, socket_url, token_from_search};
use crate::plot::COLOURS;

fn send(sh: &Shared, text: &str) -> bool {
    match sh.socket.read_value().as_ref() {
        Some(ws) if ws.ready_state() == web_sys::WebSocket::OPEN => ws.send_with_str(text).is_ok(),
        _ => false,
    }
}

fn draw_pressures(sh: &Shared) {
    sh.session.with_untracked(|s| {
        let m = s.commanded.iter().map(|r| r.len()).max().unwrap_or(0);
        let mut series = Vec::new();
        for c in 0..m {
            series.push((c, false, s.commanded.iter().map(|r| r.get(c).copied().unwrap_or(f64::NAN)).collect::<Vec<f64>>()));
            series.push((c, true, s.measured.iter().map(|r| r.get(c).copied().unwrap_or(f64::NAN)).collect::<Vec<f64>>()));
        }
        let lines: Vec<Line> = series
            .iter()
            .map(|(c, dashed, v)| Line { values: v, colour: COLOURS[*c], dashed: *dashed })
            .collect();
        browser::plot("exec-pressures", &lines, None, "commanded (solid) and measured (dashed) pressure, bar");
    });
}

fn on_message(sh: &Shared, text: &str) {
    let mut telemetry_step = None;
    sh.session.update(|s| {
        let result = sh.plan.with_untracked(|p| {
            let targets = p.as_ref().map(|p| (&p.plan, &p.target_images[..], &p.rest_image[..]));
            s.handle(text, targets)
        });
        if let Err(e) = result {
            s.error = Some(e);
        }
        telemetry_step = s.frames.len().checked_sub(1);
        if let Some(k) = telemetry_step
            && let Some(Some(frame)) = s.frames.get(k)
        {
            browser::put_gray_u8("exec-camera", frame, (frame.len() as f64).sqrt() as u32);
        }
    });
    if let Some(k) = telemetry_step {
        sh.plan.with_untracked(|p| {
            if let Some(p) = p {
                let px = p.rest_image.len();
                if px > 0 && p.preview.len() >= (k + 1) * px {
                    browser::put_gray_u8("exec-predicted", &p.preview[k * px..(k + 1) * px], (px as f64).sqrt() as u32);
                }
            }
        });
        if k % 5 == 0 {
            draw_pressures(sh);
        }
    }
    if text.contains("\"completed\"") {
        draw_pressures(sh);
    }
}

fn connect(sh: &Shared, token: &str) {
    if let Some(old) = sh.socket.write_value().take() {
        let _ = old.close();
    }
    let (_, origin) = browser::location();
    let url = socket_url(&origin, token);
    let ws = match web_sys::WebSocket::new(&url) {
        Ok(ws) => ws,
        Err(e) => return sh.say(true, format!("cannot open {url}: {e:?}")),
    };
    let hello = sh.session.try_update(|s| s.hello(token)).unwrap_or_default();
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
        let onmessage = Closure::<dyn FnMut(web_sys::MessageEvent)>::new(move |ev: web_sys::MessageEvent| {
            if let Some(text) = ev.data().as_string() {
                on_message(&sh, &text);
            }
        });
        ws.set_onmessage(Some(onmessage.as_ref().unchecked_ref()));
        onmessage.forget();
    }
    {
        let sh = *sh;
        let onclose = Closure::<dyn FnMut(web_sys::CloseEvent)>::new(move |ev: web_sys::CloseEvent| {
            sh.session.update(|s| s.closed(&format!("code {}", ev.code())));
            sh.socket.write_value().take();
        });
        ws.set_onclose(Some(onclose.as_ref().unchecked_ref()));
        onclose.forget();
    }
    *sh.socket.write_value() = Some(ws);
}

/// The section.
pub fn section(sh: Shared) -> impl IntoView {
    let (search, _) = browser::location();
    let token = RwSignal::new(token_from_search(&search).unwrap_or_default());
    let session = sh.session;
    let plan = sh.plan;
    // Heartbeats keep the bridge's watchdog from venting while we are in control.
    {
        set_interval(
            move || {
                if matches!(sh.session.with_untracked(|s| s.link.clone()), Link::Ready(_)) {
                    let hb = sh.session.try_update(|s| s.heartbeat()).unwrap_or_default();
                    send(&sh, &hb);
                }
            },
            Duration::from_millis(250),
        );
    }
    if !token.get_untracked().is_empty() {
        connect(&sh, &token.get_untracked());
    }
    let connect_click = {
        move |_| connect(&sh, &token.get_untracked())
    };
    let execute = {
        move |_| {
            let msgs = sh.plan.with_untracked(|p| {
                p.as_ref().map(|p| {
                    let id = format!("{}-{}", p.plan.model, (browser::epoch_ms() / 1000.0) as u64);
                    sh.session.try_update(|s| s.execute(&p.plan, &id)).unwrap_or_default()
                })
            });
            match msgs {
                Some(msgs) => {
                    for m in msgs {
                        if !send(&sh, &m) {
                            return sh.say(true, "not connected to the bridge");
                        }
                    }
                }
                None => sh.say(true, "plan first, then execute"),
            }
        }
    };
    let abort = {
        move |_| {
            let msg = sh.session.with_untracked(|s| s.abort());
            send(&sh, &msg);
        }
    };
    let link_text = move || {
        session.with(|s| match &s.link {
            Link::Closed => "not connected".to_string(),
            Link::Connecting => "connecting…".to_string(),
            Link::Ready(role) => match &s.rig {
                Some(r) => format!("connected ({role:?}); rig {} ({}) {:?}", r.kind, r.firmware, r.state).to_lowercase(),
                None => format!("connected ({role:?})"),
            },
        })
    };
    let ready = move || session.with(|s| matches!(s.link, Link::Ready(_)));

    view! {
        <section class="panel" id="execution">
            <h2>"Execution"</h2>
            <div class="buttons">
                <label>"token "<input type="text" id="token" size="34" prop:value=move || token.get()
                    on:change=move |ev| token.set(event_target_value(&ev)) /></label>
                <button id="connect" on:click=connect_click>"connect"</button>
                <span id="link">{link_text}</span>
            </div>
            <p class="legend">{move || session.with(|s| s.limits.as_ref().map(|l| format!(
                "limits: max {:?} bar, max change {} bar per step, at most {} steps of {} s",
                l.max_pressure, l.max_step_change, l.max_steps, l.dt)).unwrap_or_default())}</p>
            <div class="buttons">
                <button id="execute" disabled=move || !ready() || plan.with(|p| p.is_none()) on:click=execute>"execute plan"</button>
                <button id="abort" class="danger" disabled=move || !ready() on:click=abort>"abort"</button>
                <span id="exec-progress">{move || session.with(|s| if s.commanded.is_empty() { String::new() } else { format!("step {}", s.commanded.len()) })}</span>
            </div>
            <p class="error" id="exec-error">{move || session.with(|s| s.error.clone().unwrap_or_default())}</p>
            <div class="views">
                <figure><canvas id="exec-camera" class="view" width="192" height="192"></canvas><figcaption>"camera (twin)"</figcaption></figure>
                <figure><canvas id="exec-predicted" class="view" width="192" height="192"></canvas><figcaption>"predicted"</figcaption></figure>
            </div>
            <canvas id="exec-pressures" class="plot" width="640" height="160"></canvas>
            <p id="exec-result">{move || session.with(|s| s.result.as_ref().map(|r| {
                let mse = r.mse.map(|m| format!("image MSE to the targets {m:.3e}")).unwrap_or_else(|| "no camera frames to score".into());
                let timing = r.timing.map(|t| format!("; schedule p99 {:.3} ms, max {:.3} ms", t.p99_ms, t.max_ms)).unwrap_or_default();
                let aborted = r.aborted.as_ref().map(|a| format!(" — stopped early: {a}")).unwrap_or_default();
                view! {
                    <span>{format!("{} steps streamed{aborted}; {mse}{timing}. ", r.steps)}</span>
                    <a id="recording-link" href=recording_url(&r.recording_id, &token.get_untracked())>{format!("recording {}", r.recording_id)}</a>
                }
            }))}</p>
        </section>
    }
}
