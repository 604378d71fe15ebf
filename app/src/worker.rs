//! The planner's Web Worker, both sides. The page posts `{job: <PlanJob JSON>, model: bytes}`;
//! the worker (the same wasm, started by `static/worker.js`, where `main` finds no window)
//! loads the model, runs [`crate::planner::run_job`] and posts `{kind: "progress", done,
//! total}` about a hundred times, decodes the preview (on the job's backend, or on both, timed,
//! keeping the faster: [`decode_where_faster`]), then posts `{kind: "done", outcome: <JSON>,
//! preview: bytes}` or `{kind: "error", message}`. Cancelling terminates the worker (the optimiser never yields,
//! so a message could not reach it); the next plan starts a fresh one.

use burn::prelude::*;
use js_sys::{Object, Reflect, Uint8Array};
use leptos::prelude::*;
use leptos::reactive::owner::LocalStorage;
use scr_core::model::file::load_model;
use wasm_bindgen::JsCast;
use wasm_bindgen::prelude::*;

use crate::backend::{Backend, Choice, init_webgpu, pick};
use crate::planner::{PlanJob, PlanOutcome, decode_preview_each, run_job};

/// Decodes the plan preview on `want` (falling back to the CPU where WebGPU does not start),
/// or, with `want` `None`, on both backends, timing each (WebGPU including its start in this
/// fresh worker), and keeps the faster one's frames. Returns the frames, the backend used and
/// the times (CPU, WebGPU) measured.
pub async fn decode_where_faster(
    model: &scr_core::model::LatentModel,
    latent: &[Vec<f32>],
    want: Option<Backend>,
    now_ms: &dyn Fn() -> f64,
    on_batch: &mut dyn FnMut(usize, &[u8]),
) -> Result<(Vec<u8>, Backend, (Option<f64>, Option<f64>)), String> {
    let gpu = if want == Some(Backend::Cpu) {
        None
    } else {
        let t0 = now_ms();
        match init_webgpu().await {
            Ok(g) => decode_preview_each(&model.clone().to_device(&g.device), latent, &g.device, on_batch)
                .await
                .ok()
                .map(|px| (px, now_ms() - t0)),
            Err(_) => None,
        }
    };
    let gpu_ms = gpu.as_ref().map(|g| g.1);
    if want == Some(Backend::WebGpu)
        && let Some((px, ms)) = gpu
    {
        return Ok((px, Backend::WebGpu, (None, Some(ms))));
    }
    // The CPU: asked for, WebGPU absent or failed, or timed against it.
    let t0 = now_ms();
    let px = decode_preview_each(model, latent, &Device::flex(), on_batch).await?;
    let ms = now_ms() - t0;
    let choice = want.map_or(Choice::Auto, Choice::Force);
    match (pick(choice, Some(ms), gpu_ms, gpu.is_some()), gpu) {
        (Backend::WebGpu, Some((gpx, _))) => Ok((gpx, Backend::WebGpu, (Some(ms), gpu_ms))),
        _ => Ok((px, Backend::Cpu, (Some(ms), gpu_ms))),
    }
}

fn set(obj: &Object, key: &str, v: &JsValue) {
    let _ = Reflect::set(obj, &JsValue::from_str(key), v);
}

fn get(obj: &JsValue, key: &str) -> JsValue {
    Reflect::get(obj, &JsValue::from_str(key)).unwrap_or(JsValue::UNDEFINED)
}

fn worker_now() -> f64 {
    js_sys::global()
        .dyn_into::<web_sys::WorkerGlobalScope>()
        .ok()
        .and_then(|g| g.performance())
        .map_or(0.0, |p| p.now())
}

/// Inside the worker: answers plan jobs.
pub fn install() {
    let Ok(scope) = js_sys::global().dyn_into::<web_sys::DedicatedWorkerGlobalScope>() else {
        return;
    };
    let post_scope = scope.clone();
    let handler = Closure::<dyn FnMut(web_sys::MessageEvent)>::new(move |ev: web_sys::MessageEvent| {
        let data = ev.data();
        let post = |o: &Object| {
            let _ = post_scope.post_message(o);
        };
        let fail = |message: String| {
            let o = Object::new();
            set(&o, "kind", &"error".into());
            set(&o, "message", &message.into());
            post(&o);
        };
        let job: PlanJob = match get(&data, "job").as_string().map(|s| serde_json::from_str(&s)) {
            Some(Ok(j)) => j,
            Some(Err(e)) => return fail(format!("bad plan job: {e}")),
            None => return fail("bad plan job: no `job`".into()),
        };
        let bytes = Uint8Array::new(&get(&data, "model")).to_vec();
        let model = match load_model(&bytes, &Device::flex()) {
            Ok(m) => m,
            Err(e) => return fail(format!("model `{}`: {e}", job.model)),
        };
        let mut last = -1i64;
        let mut progress = |done: usize, total: usize| {
            let pct = (100 * done / total.max(1)) as i64;
            if pct != last {
                last = pct;
                let o = Object::new();
                set(&o, "kind", &"progress".into());
                set(&o, "done", &(done as f64).into());
                set(&o, "total", &(total as f64).into());
                post(&o);
            }
            true
        };
        let mut outcome = match run_job(&model, &job, &mut progress, &worker_now) {
            Ok(o) => o,
            Err(e) => return fail(e),
        };
        let scope = post_scope.clone();
        wasm_bindgen_futures::spawn_local(async move {
            // Each decoded batch goes to the page at once: the preview shows while the rest
            // decodes (a 10 s plan's 500 frames take seconds on the CPU).
            let frames_scope = scope.clone();
            let mut on_batch = move |from: usize, px: &[u8]| {
                let o = Object::new();
                set(&o, "kind", &"frames".into());
                set(&o, "from", &(from as f64).into());
                set(&o, "preview", &Uint8Array::from(px).into());
                let _ = frames_scope.post_message(&o);
            };
            let o = Object::new();
            match decode_where_faster(
                &model,
                &outcome.plan.latent,
                job.preview_backend,
                &worker_now,
                &mut on_batch,
            )
            .await
            {
                Ok((px, backend, ms)) => {
                    outcome.preview_backend = backend;
                    outcome.preview_ms = ms;
                    set(&o, "kind", &"done".into());
                    set(
                        &o,
                        "outcome",
                        &serde_json::to_string(&outcome).unwrap_or_default().into(),
                    );
                    set(&o, "preview", &Uint8Array::from(&px[..]).into());
                }
                Err(e) => {
                    set(&o, "kind", &"error".into());
                    set(&o, "message", &format!("decoding the preview: {e}").into());
                }
            }
            let _ = scope.post_message(&o);
        });
    });
    scope.set_onmessage(Some(handler.as_ref().unchecked_ref()));
    handler.forget();
}

/// What the page hears from the worker.
pub enum Event {
    /// Iterations done of total.
    Progress(usize, usize),
    /// Preview frames from this frame on, decoded (before [`Event::Done`]).
    Frames(usize, Vec<u8>),
    /// The plan.
    Done(Box<PlanOutcome>),
    /// A refusal or failure.
    Failed(String),
}

type Slot = StoredValue<Option<(web_sys::Worker, Closure<dyn FnMut(web_sys::MessageEvent)>)>, LocalStorage>;

/// Ends the worker once its answer is in. The handler that calls this is part of the slot, so
/// it is released on the next tick rather than while it runs.
fn finish(slot: Slot) {
    if let Some((w, _)) = slot.read_value().as_ref() {
        w.terminate();
    }
    wasm_bindgen_futures::spawn_local(async move {
        let running = slot.write_value().take();
        drop(running);
    });
}

/// The page's handle on the planner worker.
#[derive(Clone, Copy)]
pub struct Planner {
    /// The running worker and its message handler (dropped together when it ends).
    worker: Slot,
}

impl Planner {
    /// No worker yet (one starts per plan).
    pub fn new() -> Self {
        Self {
            worker: StoredValue::new_local(None),
        }
    }

    /// Starts `job` with the model's bytes; `on_event` hears progress and the result.
    pub fn start(&self, job: &PlanJob, model: &[u8], on_event: impl Fn(Event) + 'static) -> Result<(), String> {
        self.cancel();
        let opts = web_sys::WorkerOptions::new();
        opts.set_type(web_sys::WorkerType::Module);
        // The worker loads the same build as the page (index.html: pkg or pkg-webgpu).
        let script = if cfg!(feature = "webgpu") {
            "worker.js?pkg=pkg-webgpu"
        } else {
            "worker.js?pkg=pkg"
        };
        let worker = web_sys::Worker::new_with_options(script, &opts)
            .map_err(|e| format!("cannot start the planner worker: {}", crate::browser::js_error(&e)))?;
        let slot = self.worker;
        let handler = Closure::<dyn FnMut(web_sys::MessageEvent)>::new(move |ev: web_sys::MessageEvent| {
            let d = ev.data();
            let kind = get(&d, "kind").as_string().unwrap_or_default();
            match kind.as_str() {
                "progress" => on_event(Event::Progress(
                    get(&d, "done").as_f64().unwrap_or(0.0) as usize,
                    get(&d, "total").as_f64().unwrap_or(1.0) as usize,
                )),
                "frames" => on_event(Event::Frames(
                    get(&d, "from").as_f64().unwrap_or(0.0) as usize,
                    Uint8Array::new(&get(&d, "preview")).to_vec(),
                )),
                "done" => {
                    let text = get(&d, "outcome").as_string().unwrap_or_default();
                    match serde_json::from_str::<PlanOutcome>(&text) {
                        Ok(mut o) => {
                            o.preview = Uint8Array::new(&get(&d, "preview")).to_vec();
                            on_event(Event::Done(Box::new(o)));
                        }
                        Err(e) => on_event(Event::Failed(format!("bad answer from the planner: {e}"))),
                    }
                    finish(slot);
                }
                _ => {
                    on_event(Event::Failed(
                        get(&d, "message")
                            .as_string()
                            .unwrap_or_else(|| "the planner failed".into()),
                    ));
                    finish(slot);
                }
            }
        });
        worker.set_onmessage(Some(handler.as_ref().unchecked_ref()));
        let msg = Object::new();
        set(
            &msg,
            "job",
            &serde_json::to_string(job).map_err(|e| e.to_string())?.into(),
        );
        set(&msg, "model", &Uint8Array::from(model).into());
        worker
            .post_message(&msg)
            .map_err(|e| format!("cannot send the job to the planner: {}", crate::browser::js_error(&e)))?;
        *self.worker.write_value() = Some((worker, handler));
        Ok(())
    }

    /// Stops a running plan (terminates the worker).
    pub fn cancel(&self) -> bool {
        let running = self.worker.write_value().take();
        match running {
            Some((w, _handler)) => {
                w.terminate();
                true
            }
            None => false,
        }
    }
}
