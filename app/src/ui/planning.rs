//! Planning: the target design (order, timing, preset, duration), the optimiser in the Web
//! Worker with progress and cancel, and the result: pressures with the rate limit, predicted
//! latent paths, and the decoded preview animated next to the targets.

use leptos::prelude::*;
use scr_core::control::CONTROL_PRESETS;

use super::Shared;
use crate::browser::{self, Line};
use crate::plot::COLOURS;
use crate::rig_speeds::{RigSpeed, RigSpeeds};
use crate::worker::Event;

/// Shows the preview frame for time `t` (ms, looping at 50 Hz).
pub fn animate_preview(sh: &Shared, t: f64) {
    sh.planning.plan.with_untracked(|p| {
        let Some(p) = p else { return };
        let n = p.plan.pressures.len();
        let px = p.rest_image.len();
        if n == 0 || px == 0 || p.preview.len() < n * px {
            return;
        }
        // The preview plays at the plan's own rate.
        let idx = ((t - sh.planning.preview_t0.get_value()) / (1000.0 * p.plan.dt)).max(0.0) as usize % n;
        browser::put_frame_u8("preview", &p.preview[idx * px..(idx + 1) * px]);
    });
}

/// The first `n` columns of row-major `rows`, as series.
fn columns(rows: &[Vec<f32>], n: usize) -> Vec<Vec<f64>> {
    (0..n)
        .map(|c| {
            rows.iter()
                .map(|r| r.get(c).copied().unwrap_or(f32::NAN) as f64)
                .collect()
        })
        .collect()
}

/// One solid line per series, in the plot colours (no legend: the latents are numbered by
/// colour as in the live plot).
fn lines(series: &[Vec<f64>]) -> Vec<Line<'_>> {
    series
        .iter()
        .enumerate()
        .map(|(i, s)| Line {
            values: s,
            colour: COLOURS[i % COLOURS.len()],
            dashed: false,
            name: "",
        })
        .collect()
}

/// One line of the pressure plot: channel, dashed (a predicted measured pressure), values.
pub type Series = (usize, bool, Vec<f64>);

/// The plan's pressure plot: per channel the commands (solid) and, for a plan made through
/// a controller model, the measured pressures it predicts (dashed, same colour); and the
/// plot's label.
pub fn pressure_series(plan: &scr_core::control::Plan) -> (Vec<Series>, &'static str) {
    let m = plan.pressures.first().map_or(0, |r| r.len());
    let commanded = columns(&plan.pressures, m);
    let measured = plan.measured.as_ref().map(|p| columns(p, m));
    let mut out = Vec::new();
    for (c, s) in commanded.into_iter().enumerate() {
        out.push((c, false, s));
        if let Some(p) = &measured {
            out.push((c, true, p[c].clone()));
        }
    }
    let label = if measured.is_some() {
        "planned pressure: commanded (solid), predicted measured (dashed)"
    } else {
        "planned pressure"
    };
    (out, label)
}

fn draw_result(sh: &Shared) {
    sh.planning.plan.with_untracked(|p| {
        let Some(p) = p else { return };
        let (series, label) = pressure_series(&p.plan);
        // The page shows kPa; plans are in bar.
        let kpa: Vec<(usize, bool, Vec<f64>)> = series
            .into_iter()
            .map(|(c, d, v)| (c, d, v.into_iter().map(crate::units::kpa).collect()))
            .collect();
        let names = ["p1", "p2", "p3", "p4"];
        let pressure_lines: Vec<Line> = kpa
            .iter()
            .map(|(c, dashed, v)| Line {
                values: v,
                colour: COLOURS[c % COLOURS.len()],
                dashed: *dashed,
                name: if *dashed {
                    ""
                } else {
                    names.get(*c).copied().unwrap_or("")
                },
            })
            .collect();
        let dt = p.plan.dt;
        browser::plot(
            "plan-pressures",
            &pressure_lines,
            None,
            &browser::Axes {
                title: label,
                y: "kPa",
                dt,
                unnamed: "p",
                marks: &[],
            },
        );
        let l = p.plan.latent.first().map_or(0, |r| r.len() / 2);
        let zs = columns(&p.plan.latent, l);
        browser::plot(
            "plan-latents",
            &lines(&zs),
            None,
            &browser::Axes {
                title: "predicted latents z (colours as in the live plot)",
                y: "latent",
                dt,
                unnamed: "z",
                marks: &[],
            },
        );
        for (k, img) in p.target_images.iter().enumerate() {
            let px: Vec<u8> = img.iter().map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
            browser::put_frame_u8(&format!("plan-target-{k}"), &px);
        }
    });
}

/// Largest change of any channel between consecutive steps, bar.
pub fn max_step_change(pressures: &[Vec<f32>]) -> f64 {
    pressures
        .windows(2)
        .flat_map(|w| w[0].iter().zip(&w[1]).map(|(a, b)| (b - a).abs() as f64))
        .fold(0.0, f64::max)
}

/// The planning panel: model, preset, targets and their times, plan, preview and plots.
pub fn section(sh: Shared) -> impl IntoView {
    let design = sh.planning.design;
    let models = sh.live.models;
    let plan_model = sh.planning.plan_model;
    let plan = sh.planning.plan;
    let progress = sh.planning.progress;
    let session = sh.run.session;
    {
        Effect::new(move |_| {
            plan.track();
            // After the page has rendered the result's canvases.
            request_animation_frame(move || draw_result(&sh));
        });
    }
    let start = move |_| start_plan(sh);
    let cancel = {
        move |_| {
            if sh.planning.planner.cancel() {
                sh.planning.progress.set(None);
                sh.say(false, "planning cancelled");
            }
        }
    };
    let download = {
        move |_| {
            let json = sh
                .planning
                .plan
                .with_untracked(|p| p.as_ref().map(|p| serde_json::to_vec_pretty(&p.plan)));
            if let Some(Ok(bytes)) = json {
                let _ = browser::download("plan.json", &bytes, "application/json");
            }
        }
    };
    let actuator = sh.planning.actuator;
    let through = sh.planning.through_actuator;
    let on_actuator_file = move |ev: leptos::ev::Event| load_actuator(sh, ev);
    let dynamic = move || !design.with(|d| d.preset.starts_with("setpoint"));

    view! {
        <section class="panel" id="planning">
            <h2>"Planning"</h2>
            <p class="help" id="help-planning">"Pick a model and a preset, then plan: the optimiser finds the pressures that take the model to the targets, and the preview shows what it predicts."</p>
            <div class="buttons">
                <label>"model "
                    <select id="plan-model" on:change=move |ev| plan_model.set(event_target_value(&ev))>
                        {move || models.get().into_iter().map(|m| {
                            let sel = m.name == plan_model.get_untracked();
                            view! { <option value=m.name.clone() selected=sel>{m.name.clone()}</option> }
                        }).collect_view()}
                    </select>
                </label>
                <label>"preset "
                    <select id="plan-preset" prop:value=move || design.with(|d| d.preset.clone()) on:change=move |ev| design.update(|d| d.preset = event_target_value(&ev))>
                        {CONTROL_PRESETS.iter().map(|p| view! { <option value=*p>{*p}</option> }).collect_view()}
                    </select>
                </label>
                <label>{move || if dynamic() { "duration, s " } else { "hold per target, s " }}
                    <input type="number" id="plan-duration" min="0.1" step="0.1" placeholder="preset"
                        prop:value=move || design.with(|d| d.duration_s.map(|v| v.to_string()).unwrap_or_default())
                        on:change=move |ev| design.update(|d| d.duration_s = event_target_value(&ev).parse().ok()) />
                </label>
            </div>
            <div class="buttons">
                <label title="scr identify-actuator writes it: plans are then optimised through the rig's pressure controller">"controller model "
                    <input type="file" id="plan-actuator" accept=".json" on:change=on_actuator_file />
                </label>
                <label title="unticked, the model sees the commands as measured pressures, as in the paper">
                    <input type="checkbox" id="plan-through-actuator" prop:checked=move || through.get()
                        on:change=move |ev| through.set(event_target_checked(&ev)) />" plan through it"</label>
                <span id="plan-actuator-status">{move || actuator_status(actuator.get().as_ref(), session.with(|s| s.actuator.clone()).as_ref(), through.get())}</span>
                <button disabled=move || actuator.with(|a| a.is_none()) on:click=move |_| actuator.set(None)>"clear"</button>
                <span id="plan-speed-status">{move || {
                    // The plan goes through a controller model exactly when this chooses one.
                    let on = chosen_actuator(actuator.get().as_ref(), session.with(|s| s.actuator.clone()).as_ref(), through.get()).is_some();
                    // The models signal tracks a model loaded under the same name.
                    let name = plan_model.get();
                    let digest = sh.live.models.with(|ms| model_digest(ms, &name));
                    session.with(|s| speed_status(&s.model_speeds, &name, &digest, on))
                }}</span>
            </div>
            {target_list(sh)}
            <p class="legend">{move || if design.with(|d| d.items.is_empty()) { "No targets yet: save states in the simulator or drawings, then \"use as target\"." } else if dynamic() { "Dynamic: rest → targets in order → rest; times (s) are optional (default: evenly spaced)." } else { "Setpoints: each target is held, then the robot returns to rest (setpoint_normal and setpoint_extrapolated plan alike: they name the paper's two target sets, inside and outside the training pressures)." }}</p>
            <div class="buttons">
                <button id="plan-start" disabled=move || progress.get().is_some() on:click=start>"plan"</button>
                <button id="plan-cancel" disabled=move || progress.get().is_none() on:click=cancel>"cancel"</button>
                <progress id="plan-progress" max="1" prop:value=move || progress.get().map_or(0.0, |(d, t)| d as f64 / t.max(1) as f64)></progress>
                <span id="plan-progress-label">{move || progress.get().map(|(d, t)| {
                    let decoded = sh.planning.decoded.get();
                    if decoded > 0 { format!("optimised; preview: {decoded} frames decoded…") } else { progress_label(d, t) }
                }).unwrap_or_default()}</span>
                <button disabled=move || plan.with(|p| p.is_none()) on:click=download>"download plan.json"</button>
            </div>
            {plan_result(sh)}
        </section>
    }
}

/// What a plan takes from the session: the rig's limits, its controller model and each
/// model's speed against it.
pub type RigInputs = (
    Option<scr_core::protocol::Limits>,
    Option<scr_core::actuator::ActuatorModel>,
    RigSpeeds,
);

/// The job the page's inputs ask for now: the design on the chosen model, within the
/// connected rig's limits (without a connection the bridge's defaults), through the user's or
/// the rig's controller model. Also what a made plan is compared with (out of date?).
pub fn current_job(sh: &Shared) -> Result<crate::planner::PlanJob, String> {
    let model = sh.planning.plan_model.get_untracked();
    let (rig_max, rig_step) = sh
        .run
        .session
        .with_untracked(|s| {
            s.limits.as_ref().map(|l| {
                (
                    l.max_pressure.iter().copied().fold(f64::MAX, f64::min),
                    l.max_step_change,
                )
            })
        })
        .unwrap_or((0.9, 0.1));
    let (rest, dt) = sh
        .live
        .sim
        .with_value(|sim| {
            sim.iter()
                .find(|m| m.name == model)
                .map(|m| (m.rest_image.clone(), m.model.config().dt))
        })
        .ok_or_else(|| format!("the model `{model}` is not loaded"))?;
    let mut job = sh.targets.library.with_untracked(|lib| {
        sh.planning
            .design
            .with_untracked(|d| crate::design::job(d, lib, &model, (&rest, dt), rig_max, Some(rig_step)))
    })?;
    let user = sh.planning.actuator.get_untracked();
    let rig = sh.run.session.with_untracked(|s| s.actuator.clone());
    job.actuator = chosen_actuator(
        user.as_ref(),
        rig.as_ref(),
        sh.planning.through_actuator.get_untracked(),
    )
    .cloned();
    let digest = sh.live.models.with_untracked(|ms| model_digest(ms, &job.model));
    job.speed = sh
        .run
        .session
        .with_untracked(|s| chosen_speed(&s.model_speeds, &job.model, &digest, job.actuator.is_some()));
    Ok(job)
}

/// Whether the plan shown was made from other inputs than the page's now (tracks them, but
/// the session only through `rig`: its limits and controller model, the plan inputs it
/// holds; the session itself changes with every telemetry message, 50 times a second).
pub fn plan_is_stale(sh: &Shared, rig: Memo<RigInputs>) -> bool {
    sh.planning.design.track();
    sh.targets.library.track();
    sh.planning.plan_model.track();
    sh.planning.actuator.track();
    sh.planning.through_actuator.track();
    // Read, not `track()`ed: `track` subscribes without running a memo, and a memo that never
    // ran never subscribed to the session, so it would never change.
    rig.with(|_| ());
    sh.planning.plan.with(|p| {
        let Some(inputs) = p.as_ref().and_then(|p| p.inputs.as_ref()) else {
            return false;
        };
        current_job(sh).map_or(true, |now| !now.same_inputs(inputs))
    })
}

/// Starts the planner worker on the design (the connected rig's limits, or the bridge's
/// defaults without a connection) and reports its progress, result or failure. A failed or
/// cancelled planning leaves the last plan, which executes only while its inputs are unchanged.
fn start_plan(sh: Shared) {
    let model = sh.planning.plan_model.get_untracked();
    // A model of another camera, rate or chamber count than the connected rig's is refused by
    // name: its plan could not run there.
    let Some(format) = sh
        .live
        .sim
        .with_value(|sim| sim.iter().find(|m| m.name == model).map(|m| m.model.config().format()))
    else {
        return sh.say(true, format!("model `{model}` is not loaded"));
    };
    if let Some(rig) = sh.run.session.with_untracked(|s| s.rig_format())
        && let Err(e) = format.check_against(&rig, &format!("the model `{model}`"), "the connected rig")
    {
        return sh.say(true, e.to_string());
    }
    let mut job = match current_job(&sh) {
        Ok(j) => j,
        Err(e) => return sh.say(true, e),
    };
    // A plan the rig cannot take is refused before minutes of optimising.
    let max_steps = sh
        .run
        .session
        .with_untracked(|s| s.limits.as_ref().map(|l| l.max_steps))
        .unwrap_or(30_000);
    if let Err(e) = job.check_length(max_steps, format.dt) {
        return sh.say(true, e);
    }
    let inputs = job.clone();
    // Measured once (on the first plan), then the faster backend; or the URL's choice.
    job.preview_backend = sh.preview_backend();
    let Some(bytes) = sh.live.bytes.read_value().get(&model).cloned() else {
        return sh.say(true, format!("model `{model}` is not loaded"));
    };
    let sh2 = sh;
    let model_name = model.clone();
    sh.planning.progress.set(Some((0, 1)));
    sh.planning.decoded.set(0);
    let started = sh.planning.planner.start(&job, &bytes, move |ev| match ev {
        Event::Progress(d, t) => sh2.planning.progress.set(Some((d, t))),
        // The preview shows as it decodes: the newest batch's first frame.
        Event::Frames(from, px) => {
            let per = sh2
                .live
                .sim
                .with_value(|sim| sim.iter().find(|m| m.name == model_name).map(|m| m.rest_image.len()))
                .unwrap_or(0);
            if per > 0 && px.len() >= per {
                browser::put_frame_u8("preview", &px[..per]);
                sh2.planning.decoded.set(from + px.len() / per);
            }
        }
        Event::Done(o) => {
            sh2.planning.progress.set(None);
            sh2.planning.decoded.set(0);
            sh2.say(
                false,
                format!(
                    "planned {} steps ({:.1} s) with {} / {} in {:.1} s; cost {:.3e}",
                    o.plan.pressures.len(),
                    o.plan.pressures.len() as f64 * o.plan.dt,
                    o.plan.model,
                    o.plan.preset,
                    o.millis / 1000.0,
                    o.plan.terms.total()
                ),
            );
            sh2.planning.preview_t0.set_value(browser::now_ms());
            sh2.live.backends.update(|r| {
                r.preview = Some(o.preview_backend);
                if o.preview_ms.0.is_some() || o.preview_ms.1.is_some() {
                    r.preview_ms = o.preview_ms;
                    r.preview_frames = o.plan.pressures.len();
                }
            });
            let mut o = *o;
            o.inputs = Some(inputs.clone());
            sh2.planning.plan.set(Some(o));
        }
        Event::Failed(e) => {
            sh2.planning.progress.set(None);
            sh2.planning.decoded.set(0);
            sh2.say(true, format!("planning failed: {e}"));
        }
    });
    if let Err(e) = started {
        sh.planning.progress.set(None);
        sh.say(true, e);
    }
}

/// What the planning progress bar stands for: the optimiser's iterations, then (full bar)
/// the decode of the preview frames.
pub fn progress_label(done: usize, total: usize) -> String {
    if done >= total && total > 0 {
        "optimised; decoding the preview…".into()
    } else {
        format!("optimising: {done}/{total} iterations")
    }
}

/// Reads a controller model (`scr identify-actuator`'s JSON) chosen in the file input.
fn load_actuator(sh: Shared, ev: leptos::ev::Event) {
    let actuator = sh.planning.actuator;
    use wasm_bindgen::JsCast;
    let Some(input) = ev.target().and_then(|t| t.dyn_into::<web_sys::HtmlInputElement>().ok()) else {
        return;
    };
    leptos::task::spawn_local(async move {
        match browser::read_file(&input).await {
            Ok((name, bytes)) => match std::str::from_utf8(&bytes)
                .map_err(|e| e.to_string())
                .and_then(|t| scr_core::actuator::ActuatorModel::from_json(t, 4).map_err(|e| e.to_string()))
            {
                Ok(m) => {
                    sh.say(
                        false,
                        format!("plans now go through the controller model of {name} ({})", m.source),
                    );
                    actuator.set(Some(m));
                }
                Err(e) => sh.say(true, format!("{name} is not a controller model: {e}")),
            },
            Err(e) => sh.say(true, e),
        }
        input.set_value("");
    });
}

/// The design's targets in order, each with its optional time, move and remove buttons.
fn target_list(sh: Shared) -> impl IntoView {
    let (design, library) = (sh.planning.design, sh.targets.library);
    let dynamic = move || !design.with(|d| d.preset.starts_with("setpoint"));
    view! {
        <ol class="targets" id="plan-targets">
            {move || {
                let items = design.get().items;
                let n = items.len();
                items.into_iter().enumerate().map(|(k, item)| {
                    let label = library.with(|l| l.get(item.entry).map(|e| e.label.clone())).unwrap_or_else(|| "(deleted)".into());
                    let time = item.time_s.map(|t| t.to_string()).unwrap_or_default();
                    view! {
                        <li>
                            <span>{label}</span>
                            <input type="number" class="time" step="0.1" min="0" placeholder="even" prop:value=time
                                disabled=move || !dynamic()
                                on:change=move |ev| design.update(|d| if let Some(i) = d.items.get_mut(k) { i.time_s = event_target_value(&ev).parse().ok() }) />
                            <span class="unit">"s"</span>
                            <button disabled=k == 0 on:click=move |_| design.update(|d| d.items.swap(k, k - 1))>"up"</button>
                            <button disabled=k + 1 == n on:click=move |_| design.update(|d| d.items.swap(k, k + 1))>"down"</button>
                            <button on:click=move |_| design.update(|d| { d.items.remove(k); })>"remove"</button>
                        </li>
                    }
                }).collect_view()
            }}
        </ol>
    }
}

/// The plan's summary (length, largest step against the rig's limit, clipped steps), the
/// animated preview next to the targets, and the pressure and latent plots.
fn plan_result(sh: Shared) -> impl IntoView {
    let (plan, session) = (sh.planning.plan, sh.run.session);
    let limit = move || {
        session
            .with(|s| s.limits.as_ref().map(|l| l.max_step_change))
            .unwrap_or(0.1)
    };
    let max_pressure = move || {
        session.with(|s| {
            s.limits
                .as_ref()
                .map(|l| l.max_pressure.iter().copied().fold(f64::MAX, f64::min))
        })
    };
    let rig = Memo::new(move |_| session.with(|s| (s.limits.clone(), s.actuator.clone(), s.model_speeds.clone())));
    let stale = Memo::new(move |_| plan_is_stale(&sh, rig));
    view! {
        // Shown from the preview's first decoded frames on (a first plan's preview shows as it
        // decodes too).
        <div class="result" class:hidden=move || plan.with(|p| p.is_none()) && sh.planning.decoded.get() == 0>
            <p id="plan-summary">{move || plan.with(|p| p.as_ref().map(|p| {
                let du = max_step_change(&p.plan.pressures);
                let peak = p.plan.pressures.iter().flatten().fold(f64::NEG_INFINITY, |a, &v| a.max(v as f64));
                format!("{} steps, {:.2} s; peak {:.0} kPa{}; largest step change {:.1} kPa (rig limit {:.1} kPa{}){}",
                    p.plan.pressures.len(), p.plan.pressures.len() as f64 * p.plan.dt, crate::units::kpa(peak),
                    max_pressure().map(|m| format!(" (rig max {:.0} kPa)", crate::units::kpa(m))).unwrap_or_default(),
                    crate::units::kpa(du), crate::units::kpa(limit()),
                    if du > limit() + 1e-6 { ": the bridge will refuse it" } else { "" },
                    match p.plan.rate_limited_steps { 0 => String::new(), 1 => "; 1 step clipped to the rate limit".into(), n => format!("; {n} steps clipped to the rate limit") })
            }).unwrap_or_default())}</p>
            <p id="plan-stale" class="warning" class:hidden=move || !stale.get()>{STALE}</p>
            <div class="views">
                <figure><canvas id="preview" class="view" width="192" height="192"></canvas><figcaption>"predicted (preview)"</figcaption></figure>
                {move || target_figures(plan.with(|p| p.as_ref().map(|p| p.target_images.len()).unwrap_or(0)))}
            </div>
            <canvas id="plan-pressures" class="plot" width="640" height="160"></canvas>
            <canvas id="plan-latents" class="plot" width="640" height="160"></canvas>
        </div>
    }
}

/// What the page says of a plan made from other inputs than today's.
pub const STALE: &str = "out of date: the targets, model, preset, duration, rig limits, controller model or model speeds changed since this plan was made; plan again to execute";

/// The controller model plans go through: the user's file, else the rig's (from the
/// bridge's `welcome`), else none; none as well where the user unticked "plan through it"
/// (the paper's planning, e.g. to compare with it on a rig that has a model).
pub fn chosen_actuator<'a>(
    user: Option<&'a scr_core::actuator::ActuatorModel>,
    rig: Option<&'a scr_core::actuator::ActuatorModel>,
    through: bool,
) -> Option<&'a scr_core::actuator::ActuatorModel> {
    if through { user.or(rig) } else { None }
}

/// The speed a plan runs `model` at: the rig's fitted speed for it (`scr-bridge
/// --model-speeds`) when the plan goes through a controller model, else the model's own (1).
/// Only through the controller: such a plan is timed to the model's speed and gains from it
/// (the upswing 0.37 -> 0.14 of the plain plan for the VON, docs/studies/model_speeds.md), while a plain
/// plan hardly changes with it (0.84-1.20) and unticking "plan through it" asks for the
/// paper's planning. `digest`: the page's file of `model`; a fit made for another file of
/// that name (the user loaded their own `von.scrmodel`) is not taken.
pub fn chosen_speed(rig: &RigSpeeds, model: &str, digest: &str, through_actuator: bool) -> f64 {
    match rig.of(model, digest) {
        RigSpeed::Fitted(r) if through_actuator => r,
        _ => 1.0,
    }
}

/// What [`chosen_speed`] chose, in words (empty at the model's own speed with nothing to say).
pub fn speed_status(rig: &RigSpeeds, model: &str, digest: &str, through_actuator: bool) -> String {
    match (rig.of(model, digest), through_actuator) {
        (RigSpeed::Fitted(r), true) => format!("{model} at {r:.3} of its learned speed (the rig's fitted speeds)"),
        (RigSpeed::Fitted(r), false) => {
            format!("{model} at its learned speed (the rig's fit, {r:.3}, is for plans through the controller)")
        }
        (RigSpeed::OtherFile(r), _) => format!(
            "{model} at its learned speed (the rig's fit, {r:.3}, was made for another {model} file than this one)"
        ),
        (RigSpeed::NoFit, _) if !rig.is_empty() => {
            format!("{model} at its learned speed (the rig's speeds have no fit for it)")
        }
        (RigSpeed::NoFit, _) => String::new(),
    }
}

/// The digest of the page's file of model `name` among `models` (empty where it has none).
pub(super) fn model_digest(models: &[super::ModelInfo], name: &str) -> String {
    models
        .iter()
        .find(|m| m.name == name)
        .map(|m| m.digest.clone())
        .unwrap_or_default()
}

/// What [`chosen_actuator`] chose, in words.
pub fn actuator_status(
    user: Option<&scr_core::actuator::ActuatorModel>,
    rig: Option<&scr_core::actuator::ActuatorModel>,
    through: bool,
) -> String {
    let name = |a: &scr_core::actuator::ActuatorModel| {
        if a.source.is_empty() {
            "a controller model".to_string()
        } else {
            a.source.clone()
        }
    };
    match (user, rig, through) {
        (Some(a), _, true) => format!("planning through the loaded model ({})", name(a)),
        (None, Some(a), true) => format!("planning through the rig's model ({})", name(a)),
        (Some(a), _, false) | (None, Some(a), false) => {
            format!("off: the model sees the commands as measured ({} not used)", name(a))
        }
        (None, None, _) => "none: the model sees the commands as measured".into(),
    }
}

fn target_figures(n: usize) -> impl IntoView {
    (0..n)
        .map(|k| view! { <figure><canvas id=format!("plan-target-{k}") class="view small" width="96" height="96"></canvas><figcaption>{format!("target {}", k + 1)}</figcaption></figure> })
        .collect_view()
}

#[cfg(test)]
mod tests {
    use super::{actuator_status, chosen_actuator, chosen_speed, pressure_series, progress_label, speed_status};
    use crate::rig_speeds::RigSpeeds;

    #[test]
    fn the_rigs_speed_is_used_only_through_the_controller() {
        let speeds = RigSpeeds {
            speeds: [("von".to_string(), 0.942)].into(),
            digests: Default::default(),
        };
        assert_eq!(chosen_speed(&speeds, "von", "", true), 0.942);
        assert_eq!(
            chosen_speed(&speeds, "von", "", false),
            1.0,
            "unticked: the paper's planning"
        );
        assert_eq!(chosen_speed(&speeds, "mlp", "", true), 1.0, "no fit for the model");
        assert_eq!(
            chosen_speed(&Default::default(), "von", "", true),
            1.0,
            "a bridge without speeds"
        );
        assert_eq!(
            speed_status(&speeds, "von", "", true),
            "von at 0.942 of its learned speed (the rig's fitted speeds)"
        );
        assert!(speed_status(&speeds, "von", "", false).contains("for plans through the controller"));
        assert!(speed_status(&speeds, "mlp", "", true).contains("no fit for it"));
        assert_eq!(speed_status(&Default::default(), "von", "", true), "");
    }

    #[test]
    fn a_model_file_the_rigs_speed_was_not_fitted_for_plans_at_its_own_speed() {
        use scr_core::model::file::digest;
        let shipped = digest(b"the shipped von");
        let speeds = RigSpeeds {
            speeds: [("von".to_string(), 0.942)].into(),
            digests: [("von".to_string(), shipped.clone())].into(),
        };
        assert_eq!(chosen_speed(&speeds, "von", &shipped, true), 0.942);
        let own = digest(b"the user's von");
        assert_eq!(
            chosen_speed(&speeds, "von", &own, true),
            1.0,
            "the user's own file of that name"
        );
        let said = speed_status(&speeds, "von", &own, true);
        assert!(
            said.contains("learned speed") && said.contains("another von file"),
            "{said}"
        );
    }

    #[test]
    fn the_progress_says_when_the_preview_is_decoding() {
        assert_eq!(progress_label(3, 40), "optimising: 3/40 iterations");
        assert_eq!(progress_label(40, 40), "optimised; decoding the preview…");
    }
    use scr_core::control::Plan;

    fn plan(measured: Option<Vec<Vec<f32>>>) -> Plan {
        Plan {
            version: 1,
            model: "m".into(),
            preset: "upswing".into(),
            dt: 0.02,
            pressures: vec![vec![0.1, 0.2, 0.3, 0.4], vec![0.2, 0.3, 0.4, 0.5]],
            latent: vec![],
            cost: vec![],
            terms: Default::default(),
            evaluation: vec![],
            rate_limited_steps: 0,
            measured,
        }
    }

    #[test]
    fn a_plan_through_a_controller_model_shows_commanded_and_measured() {
        let (series, label) = pressure_series(&plan(None));
        assert_eq!(series.len(), 4);
        assert!(series.iter().all(|(_, dashed, _)| !dashed));
        assert!(!label.contains("measured"));
        let (series, label) = pressure_series(&plan(Some(vec![
            vec![0.01, 0.02, 0.03, 0.04],
            vec![0.05, 0.1, 0.2, 0.3],
        ])));
        assert_eq!(series.len(), 8, "both series for every channel");
        let (c, dashed, v) = &series[3];
        assert_eq!((*c, *dashed), (1, true));
        assert!((v[1] - 0.1).abs() < 1e-6, "channel p2's predicted measured pressure");
        let (c, dashed, v) = &series[2];
        assert_eq!((*c, *dashed), (1, false));
        assert!((v[1] - 0.3).abs() < 1e-6, "channel p2's command");
        assert!(label.contains("predicted measured (dashed)"));
    }

    #[test]
    fn the_users_controller_model_comes_before_the_rigs() {
        let mut user = scr_core::actuator::ActuatorModel::ideal(4, 0.02);
        user.source = "mine.json".into();
        let mut rig = user.clone();
        rig.source = "the lab's".into();
        assert!(actuator_status(Some(&user), Some(&rig), true).contains("loaded model (mine.json)"));
        assert!(actuator_status(None, Some(&rig), true).contains("rig's model (the lab's)"));
        assert!(actuator_status(None, None, true).starts_with("none"));
        assert_eq!(
            chosen_actuator(Some(&user), Some(&rig), true).map(|a| a.source.as_str()),
            Some("mine.json")
        );
        assert_eq!(
            chosen_actuator(None, Some(&rig), true).map(|a| a.source.as_str()),
            Some("the lab's")
        );
        assert!(chosen_actuator(None, None, true).is_none());
    }

    #[test]
    fn unticked_no_controller_model_is_used_and_the_status_says_which_is_left_out() {
        let mut rig = scr_core::actuator::ActuatorModel::ideal(4, 0.02);
        rig.source = "the lab's".into();
        assert!(chosen_actuator(Some(&rig), Some(&rig), false).is_none());
        assert!(chosen_actuator(None, Some(&rig), false).is_none());
        let s = actuator_status(None, Some(&rig), false);
        assert!(s.starts_with("off") && s.contains("the lab's not used"), "{s}");
        assert!(actuator_status(None, None, false).starts_with("none"));
    }
}
