//! Which burn backend runs the models in the page: the CPU backend (flex, wasm SIMD) always,
//! and burn's wgpu backend on WebGPU where the browser offers it (builds with the `webgpu`
//! feature, as `app/build.sh` makes them). The page measures both for each use (the live view's
//! batch-1 steps, the plan preview's batch decode) and runs each on the faster one.
//!
//! WebGPU buffers can only be read asynchronously in the browser, so everything the page reads
//! back goes through `into_data_async`; on the CPU backend that future is ready at once and
//! [`ready_now`] takes its value without an executor.

use std::future::Future;
use std::pin::pin;
use std::task::{Context, Poll, Waker};

use burn::prelude::*;
use serde::{Deserialize, Serialize};

/// A backend the page can run a model on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Backend {
    /// burn's CPU backend (flex), single-threaded wasm with SIMD128.
    #[default]
    Cpu,
    /// burn's wgpu backend on the browser's WebGPU adapter.
    WebGpu,
}

impl Backend {
    /// The name shown in the page.
    pub fn label(self) -> &'static str {
        match self {
            Backend::Cpu => "CPU (burn flex, wasm SIMD)",
            Backend::WebGpu => "WebGPU (burn wgpu)",
        }
    }
}

/// Which backend each use runs on and what was measured, as the page shows it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// The WebGPU adapter, or why there is none (`Err`); `None` while still looking.
    pub webgpu: Option<Result<String, String>>,
    /// The live view's backend.
    pub live: Backend,
    /// Live view, ms per frame of one model (batch 1): (CPU, WebGPU).
    pub live_ms: (Option<f64>, Option<f64>),
    /// The model those frames were timed on.
    pub live_probe: String,
    /// Both backends are being timed for the live view right now.
    pub measuring: bool,
    /// The plan preview's backend, once the first plan has measured it.
    pub preview: Option<Backend>,
    /// Plan preview decode, ms for the whole plan: (CPU, WebGPU including its start in the
    /// planner worker).
    pub preview_ms: (Option<f64>, Option<f64>),
    /// Preview frames decoded in that measurement.
    pub preview_frames: usize,
}

fn versus(ms: (Option<f64>, Option<f64>), chosen: Backend) -> String {
    if ms == (None, None) {
        return "not measured".into();
    }
    let f = |v: Option<f64>| v.map_or("not measured".to_string(), |v| format!("{v:.1} ms"));
    match chosen {
        Backend::Cpu => format!("{} (WebGPU: {})", f(ms.0), f(ms.1)),
        Backend::WebGpu => format!("{} (CPU: {})", f(ms.1), f(ms.0)),
    }
}

impl Report {
    /// One line per use, for the page.
    pub fn describe(&self) -> Vec<String> {
        let mut lines = vec![match &self.webgpu {
            None => "WebGPU: looking for an adapter…".to_string(),
            Some(Ok(a)) => format!("WebGPU: {a}"),
            Some(Err(why)) => format!("WebGPU: not used ({why}); everything runs on the CPU"),
        }];
        lines.push(match self.live_ms {
            _ if self.measuring => "live view: timing the CPU and WebGPU…".to_string(),
            (None, None) => format!("live view: {}", self.live.label()),
            ms => format!(
                "live view: {} — {} per {} frame",
                self.live.label(),
                versus(ms, self.live),
                self.live_probe
            ),
        });
        lines.push(match self.preview {
            None => "plan preview: measured on the first plan".to_string(),
            Some(b) => format!(
                "plan preview: {} — {} for {} frames",
                b.label(),
                versus(self.preview_ms, b),
                self.preview_frames
            ),
        });
        lines
    }
}

/// What the user asked for in the URL (`?backend=cpu`, `?backend=webgpu`; default: measure).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Choice {
    /// Measure both and use the faster one for each use.
    Auto,
    /// Always this backend (WebGPU falls back to the CPU, with a notice, when it is absent).
    Force(Backend),
}

/// Reads `backend=` from a query string (`?a=b&backend=webgpu`).
pub fn choice_from_search(search: &str) -> Result<Choice, String> {
    let value = scr_core::query::param(search, "backend");
    match value.as_deref() {
        None | Some("auto") => Ok(Choice::Auto),
        Some("cpu") => Ok(Choice::Force(Backend::Cpu)),
        Some("webgpu") => Ok(Choice::Force(Backend::WebGpu)),
        Some(other) => Err(format!(
            "unknown backend `{other}` in the URL (use backend=cpu, backend=webgpu or backend=auto)"
        )),
    }
}

/// The backend to use given the choice, what was measured (ms per unit of work) and whether
/// WebGPU is there at all.
pub fn pick(choice: Choice, cpu_ms: Option<f64>, webgpu_ms: Option<f64>, webgpu: bool) -> Backend {
    match choice {
        Choice::Force(Backend::WebGpu) if webgpu => Backend::WebGpu,
        Choice::Force(_) => Backend::Cpu,
        Choice::Auto => match (cpu_ms, webgpu_ms) {
            (Some(c), Some(g)) if webgpu && g < c => Backend::WebGpu,
            (None, Some(_)) if webgpu => Backend::WebGpu,
            _ => Backend::Cpu,
        },
    }
}

/// The value of a future that needs no waiting (a CPU backend readback), polled once without
/// an executor; `None` when it would have to wait (a WebGPU readback).
pub fn ready_now<F: Future>(f: F) -> Option<F::Output> {
    let mut f = pin!(f);
    match f.as_mut().poll(&mut Context::from_waker(Waker::noop())) {
        Poll::Ready(v) => Some(v),
        Poll::Pending => None,
    }
}

/// Reads a tensor back as f32 (asynchronously: the only way on WebGPU).
pub async fn read<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>, String> {
    t.into_data_async()
        .await
        .map_err(|e| format!("reading a tensor back failed: {e:?}"))?
        .convert::<f32>()
        .try_into_vec::<f32>()
        .map_err(|e| format!("reading a tensor back failed: {e:?}"))
}

/// A WebGPU device, found and initialised (asynchronously, as the browser requires), with the
/// adapter's description.
#[derive(Clone, Debug)]
pub struct WebGpu {
    /// The burn device.
    pub device: Device,
    /// What the adapter says it is (vendor, architecture, description).
    pub adapter: String,
}

/// Finds the browser's WebGPU adapter and initialises burn's wgpu runtime on it; the error
/// says why not (no `navigator.gpu`, no adapter, a build without the `webgpu` feature, ...).
/// Works in the page and in a Web Worker.
pub async fn init_webgpu() -> Result<WebGpu, String> {
    #[cfg(all(feature = "webgpu", target_arch = "wasm32"))]
    {
        let adapter = probe_adapter().await?;
        let device = Device::wgpu_options()
            .init_async()
            .await
            .map_err(|e| format!("WebGPU is offered but burn's wgpu runtime did not start: {e}"))?;
        // A first operation and readback: shaders compile and the queue works (or we know now).
        let t = Tensor::<1>::from_floats([1.0, 2.0, 3.0], &device);
        let v = read(t.mul_scalar(2.0)).await?;
        if v != [2.0, 4.0, 6.0] {
            return Err(format!("WebGPU computed {v:?} for 2 x [1, 2, 3]; not used"));
        }
        Ok(WebGpu { device, adapter })
    }
    #[cfg(not(all(feature = "webgpu", target_arch = "wasm32")))]
    {
        // The page's loader (static/index.html) says why it chose this build.
        const NO_WEBGPU: &str = "this build of the app has no WebGPU backend (built without the `webgpu` feature)";
        #[cfg(target_arch = "wasm32")]
        let reason = js_sys::Reflect::get(&js_sys::global(), &"SCR_BUILD".into())
            .and_then(|b| js_sys::Reflect::get(&b, &"reason".into()))
            .ok()
            .and_then(|r| r.as_string())
            .filter(|r| !r.is_empty())
            .unwrap_or_else(|| NO_WEBGPU.into());
        #[cfg(not(target_arch = "wasm32"))]
        let reason = NO_WEBGPU.to_string();
        Err(reason)
    }
}

/// Asks `navigator.gpu` for an adapter (so a missing WebGPU is reported plainly instead of
/// wgpu falling back to another API) and describes it.
#[cfg(all(feature = "webgpu", target_arch = "wasm32"))]
async fn probe_adapter() -> Result<String, String> {
    use js_sys::{Function, Promise, Reflect};
    use wasm_bindgen::{JsCast, JsValue};
    let get = |o: &JsValue, k: &str| Reflect::get(o, &JsValue::from_str(k)).unwrap_or(JsValue::UNDEFINED);
    let navigator = get(&js_sys::global().into(), "navigator");
    let gpu = get(&navigator, "gpu");
    if gpu.is_undefined() || gpu.is_null() {
        return Err("the browser offers no WebGPU (navigator.gpu is absent)".into());
    }
    let request: Function = get(&gpu, "requestAdapter")
        .dyn_into()
        .map_err(|_| "navigator.gpu.requestAdapter is not a function".to_string())?;
    let promise: Promise = request
        .call0(&gpu)
        .map_err(|e| format!("requestAdapter failed: {}", crate::browser::js_error(&e)))?
        .dyn_into()
        .map_err(|_| "requestAdapter returned no promise".to_string())?;
    let adapter = wasm_bindgen_futures::JsFuture::from(promise)
        .await
        .map_err(|e| format!("requestAdapter failed: {}", crate::browser::js_error(&e)))?;
    if adapter.is_null() || adapter.is_undefined() {
        return Err("the browser has WebGPU but no adapter (requestAdapter returned null)".into());
    }
    let info = get(&adapter, "info");
    let parts: Vec<String> = ["vendor", "architecture", "description"]
        .iter()
        .filter_map(|k| get(&info, k).as_string())
        .filter(|s| !s.is_empty())
        .collect();
    Ok(if parts.is_empty() {
        "unnamed adapter".into()
    } else {
        parts.join(" ")
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_url_chooses_and_the_faster_backend_wins() {
        assert_eq!(choice_from_search(""), Ok(Choice::Auto));
        assert_eq!(
            choice_from_search("?token=x&backend=webgpu"),
            Ok(Choice::Force(Backend::WebGpu))
        );
        assert_eq!(choice_from_search("?backend=cpu"), Ok(Choice::Force(Backend::Cpu)));
        let e = choice_from_search("?backend=gpu").unwrap_err();
        assert!(e.contains("`gpu`") && e.contains("backend=webgpu"), "{e}");
        // Auto: the faster measured one, CPU without WebGPU or without a WebGPU time.
        assert_eq!(pick(Choice::Auto, Some(4.0), Some(9.0), true), Backend::Cpu);
        assert_eq!(pick(Choice::Auto, Some(40.0), Some(9.0), true), Backend::WebGpu);
        assert_eq!(pick(Choice::Auto, Some(40.0), Some(9.0), false), Backend::Cpu);
        assert_eq!(pick(Choice::Auto, Some(4.0), None, true), Backend::Cpu);
        // Forced: WebGPU only where it exists.
        assert_eq!(
            pick(Choice::Force(Backend::WebGpu), Some(1.0), Some(9.0), true),
            Backend::WebGpu
        );
        assert_eq!(pick(Choice::Force(Backend::WebGpu), None, None, false), Backend::Cpu);
        assert_eq!(
            pick(Choice::Force(Backend::Cpu), Some(40.0), Some(1.0), true),
            Backend::Cpu
        );
    }

    #[test]
    fn the_report_names_the_chosen_backend_and_both_times() {
        let mut r = Report {
            webgpu: Some(Ok("google swiftshader".into())),
            live: Backend::Cpu,
            live_ms: (Some(4.56), Some(31.0)),
            live_probe: "von".into(),
            ..Report::default()
        };
        let d = r.describe();
        assert_eq!(d[0], "WebGPU: google swiftshader");
        assert!(
            d[1].starts_with("live view: CPU") && d[1].contains("4.6 ms (WebGPU: 31.0 ms) per von frame"),
            "{}",
            d[1]
        );
        assert!(d[2].contains("first plan"));
        r.preview = Some(Backend::WebGpu);
        r.preview_ms = (Some(300.0), Some(120.0));
        r.preview_frames = 200;
        assert!(r.describe()[2].contains("WebGPU (burn wgpu) — 120.0 ms (CPU: 300.0 ms) for 200 frames"));
        r.measuring = true;
        assert!(r.describe()[1].contains("timing the CPU and WebGPU"));
        r.webgpu = Some(Err("navigator.gpu is absent".into()));
        assert!(r.describe()[0].contains("not used (navigator.gpu is absent)"));
    }

    #[test]
    fn cpu_readback_is_ready_at_once() {
        let t = Tensor::<1>::from_floats([1.5, -2.0], &Device::flex());
        assert_eq!(ready_now(read(t)), Some(Ok(vec![1.5, -2.0])));
        // A future that waits is reported, not blocked on.
        assert_eq!(ready_now(std::future::pending::<()>()), None);
    }

    #[test]
    fn without_the_feature_webgpu_says_why() {
        let e = ready_now(init_webgpu()).unwrap().unwrap_err();
        assert!(e.contains("webgpu"), "{e}");
    }
}
