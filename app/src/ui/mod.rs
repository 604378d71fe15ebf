//! The page: one [`Shared`] state and five sections (live simulator, library, drawing,
//! planning, execution), with the frame loop that steps the models and animates the preview.

mod drawing;
mod execution;
mod fps_bench;
mod library;
mod planning;
mod simulator;
mod training;

use std::collections::HashMap;
use std::sync::Arc;

use burn::prelude::*;
use leptos::prelude::*;
use leptos::reactive::owner::LocalStorage;
use scr_core::model::file::load_model;

use crate::backend::{self, Backend, Choice, Report, WebGpu};
use crate::browser;
use crate::design::Design;
use crate::drawing::Drawing;
use crate::execution::Session;
use crate::library::Library;
use crate::live::{LiveModel, frame_rgba};
use crate::planner::PlanOutcome;
use crate::units;
use crate::worker::Planner;

pub use crate::shipped::SHIPPED;

/// What the page lists about a loaded model.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelInfo {
    /// Name (file stem).
    pub name: String,
    /// Training summary.
    pub summary: String,
    /// Shown and stepped in the live view.
    pub visible: bool,
    /// Its file's digest ([`scr_core::model::file::digest`]): which of the rig's model
    /// speeds it may take.
    pub digest: String,
}

/// How long an information notice stays, s (an error stays until dismissed).
pub const NOTICE_SECONDS: u64 = 12;

/// A message for the user.
#[derive(Clone, Debug, PartialEq)]
pub struct Notice {
    /// An error (red) or information.
    pub error: bool,
    /// What the notice says.
    pub text: String,
}

/// The live simulator's state: the models, the sliders, the view's settings and flags, and
/// the backends they run on.
#[derive(Clone, Copy)]
pub struct LiveState {
    /// Live models.
    pub sim: StoredValue<Vec<LiveModel>, LocalStorage>,
    /// Each model's file (sent to the planner worker).
    pub bytes: StoredValue<HashMap<String, Vec<u8>>>,
    /// Loaded models.
    pub models: RwSignal<Vec<ModelInfo>>,
    /// Slider pressures, kPa.
    pub kpa: [RwSignal<f64>; 4],
    /// Union of the loaded models' training ranges, bar.
    pub range: RwSignal<Vec<[f64; 2]>>,
    /// Whether the live view steps the models (false when paused).
    pub running: RwSignal<bool>,
    /// Speed factor.
    pub speed: RwSignal<f64>,
    /// Measured frame rate.
    pub fps: RwSignal<f64>,
    /// Draw oscillator centres.
    pub show_centres: RwSignal<bool>,
    /// Draw force arrows.
    pub show_forces: RwSignal<bool>,
    /// Tint the training range of motion.
    pub show_envelope: RwSignal<bool>,
    /// Per live model, why its state is not to be trusted (left its training envelope,
    /// diverged); absent while it is fine.
    pub health: RwSignal<HashMap<String, String>>,
    /// Per live model, whole simulated seconds since its last reset.
    pub clock: RwSignal<HashMap<String, u64>>,
    /// The model whose latents are plotted.
    pub plot_model: RwSignal<String>,
    /// The browser's WebGPU device, once found.
    pub webgpu: StoredValue<Option<WebGpu>, LocalStorage>,
    /// The URL's backend choice.
    pub choice: StoredValue<Choice>,
    /// Which backend each use runs on and what was measured.
    pub backends: RwSignal<Report>,
    /// Who steps or reads back the live models now (see [`Shared::take_models`]).
    pub live_lock: StoredValue<Arc<async_lock::Mutex<()>>>,
}

/// The targets' state: the saved states and drawings, and the drawing canvas.
#[derive(Clone, Copy)]
pub struct TargetState {
    /// Saved states and drawings.
    pub library: RwSignal<Library>,
    /// The drawing canvas.
    pub drawing: StoredValue<Drawing>,
    /// Whether the library from storage was readable (an unreadable one is never overwritten).
    pub library_ok: StoredValue<bool>,
}

/// The planning panel's state: the target design, the model and controller to plan with, the
/// plan and the worker.
#[derive(Clone, Copy)]
pub struct PlanState {
    /// Target design.
    pub design: RwSignal<Design>,
    /// Model to plan with.
    pub plan_model: RwSignal<String>,
    /// The last plan.
    pub plan: RwSignal<Option<PlanOutcome>>,
    /// The rig's pressure controller model the user loaded (`actuator.json`): plans are
    /// optimised through it.
    pub actuator: RwSignal<Option<scr_core::actuator::ActuatorModel>>,
    /// Whether plans go through the controller model at hand (the user's, else the rig's);
    /// unticked, the model sees the commands as measured, as in the paper.
    pub through_actuator: RwSignal<bool>,
    /// Planner progress while running.
    pub progress: RwSignal<Option<(usize, usize)>>,
    /// Preview frames decoded so far of the plan being made (0 before the optimiser ends).
    pub decoded: RwSignal<usize>,
    /// The planner worker.
    pub planner: Planner,
    /// When the preview animation started, ms.
    pub preview_t0: StoredValue<f64>,
}

/// The execution panel's state: the bridge session and its socket.
#[derive(Clone, Copy)]
pub struct RunState {
    /// The bridge session.
    pub session: RwSignal<Session>,
    /// The bridge socket.
    pub socket: StoredValue<Option<web_sys::WebSocket>, LocalStorage>,
    /// Learn the rig's pressure controller from the runs ("learn the controller").
    pub learning: RwSignal<bool>,
    /// The runs learned from (`learned_controller`).
    pub learner: StoredValue<crate::learned_controller::PageLearner, LocalStorage>,
}

/// Everything the sections share, one part per panel: signals for what the page shows, stored
/// values for the engines that only event handlers and the frame loop touch (the page is
/// single-threaded, so the browser objects live in local storage; all of it is `Copy`).
#[derive(Clone, Copy)]
pub struct Shared {
    /// The live simulator.
    pub live: LiveState,
    /// Saved states, drawings and target sets.
    pub targets: TargetState,
    /// Planning.
    pub planning: PlanState,
    /// Execution on the rig.
    pub run: RunState,
    /// The last message.
    pub notice: RwSignal<Option<Notice>>,
}

/// Holds the live models (released on drop): see [`Shared::take_models`].
pub type LiveGuard = async_lock::MutexGuardArc<()>;

impl Shared {
    /// Shows a message: an error until it is dismissed or another message replaces it,
    /// information for [`NOTICE_SECONDS`] (so a notice never outlives what it says).
    pub fn say(&self, error: bool, text: impl Into<String>) {
        let text = text.into();
        self.notice.set(Some(Notice {
            error,
            text: text.clone(),
        }));
        if !error {
            let notice = self.notice;
            set_timeout(
                move || {
                    if notice.with_untracked(|n| n.as_ref().is_some_and(|n| !n.error && n.text == text)) {
                        notice.set(None);
                    }
                },
                std::time::Duration::from_secs(NOTICE_SECONDS),
            );
        }
    }

    /// Edits the library and writes it to browser storage.
    pub fn edit_library(&self, f: impl FnOnce(&mut Library) -> Result<String, String>) {
        let mut lib = self.targets.library.get_untracked();
        match f(&mut lib) {
            Ok(msg) => {
                if self.targets.library_ok.get_value() {
                    if let Err(e) = browser::save_library(&lib) {
                        self.say(true, e);
                    } else if !msg.is_empty() {
                        self.say(false, msg);
                    }
                } else if !msg.is_empty() {
                    self.say(false, format!("{msg} (not written to browser storage: the stored library is unreadable; export to keep it)"));
                }
                self.targets.library.set(lib);
            }
            Err(e) => self.say(true, e),
        }
    }

    /// The current slider pressures, bar.
    pub fn pressures(&self) -> Vec<f64> {
        self.live.kpa.iter().map(|k| units::bar(k.get_untracked())).collect()
    }

    /// Where the planner decodes the preview: the URL's choice, the faster one once measured,
    /// else `None` (measure on this plan).
    pub fn preview_backend(&self) -> Option<Backend> {
        match self.live.choice.get_value() {
            Choice::Force(b) => Some(b),
            Choice::Auto if self.live.webgpu.with_value(Option::is_none) => Some(Backend::Cpu),
            Choice::Auto => self.live.backends.with_untracked(|r| r.preview),
        }
    }

    /// Adds a loaded model to the live view (replacing one of the same name), on the live
    /// view's backend. Models are checked and kept on the CPU; the WebGPU copy runs the loop.
    pub fn add_model(&self, name: &str, bytes: Vec<u8>) -> Result<(), String> {
        let model = load_model(&bytes, &Device::flex()).map_err(|e| format!("{name}: {e}"))?;
        // The model's own rest frame (the twin's for an older twin-trained file).
        let (rest, _) = scr_core::model::rest::rest_frame(model.config()).map_err(|e| format!("{name}: {e}"))?;
        let mut live = LiveModel::new(name, model, &rest)?;
        if self.live.backends.with_untracked(|r| r.live) == Backend::WebGpu
            && let Some(g) = self.live.webgpu.read_value().as_ref()
        {
            live.move_to(Backend::WebGpu, &g.device);
        }
        let cfg = live.model.config().clone();
        let summary = match &cfg.trained {
            Some(t) if t.stabilized > 0 => format!("{} ({} epochs, stability fine-tune)", t.train_preset, t.epochs),
            Some(t) => format!("{} ({} epochs)", t.train_preset, t.epochs),
            None => "untrained (no training statistics)".into(),
        };
        let digest = scr_core::model::file::digest(&bytes);
        // The first model loaded is the one shown large (and whose latents are plotted).
        if self.live.plot_model.with_untracked(String::is_empty) {
            self.live.plot_model.set(name.to_owned());
        }
        self.live.bytes.write_value().insert(name.to_owned(), bytes);
        {
            let mut sim = self.live.sim.write_value();
            sim.retain(|m| m.name != name);
            sim.push(live);
        }
        self.live.models.update(|ms| {
            ms.retain(|m| m.name != name);
            ms.push(ModelInfo {
                name: name.to_owned(),
                summary,
                visible: true,
                digest,
            })
        });
        let ranges: Vec<Vec<[f64; 2]>> = self
            .live
            .sim
            .read_value()
            .iter()
            .filter_map(|m| m.model.config().trained.as_ref().map(|t| t.pressure_range.clone()))
            .collect();
        self.live.range.set(units::union_range(&ranges, 4));
        if self.planning.plan_model.get_untracked().is_empty() {
            self.planning.plan_model.set(name.to_owned());
        }
        if self.live.plot_model.get_untracked().is_empty() {
            self.live.plot_model.set(name.to_owned());
        }
        Ok(())
    }

    /// Fetches shipped model `name` (`models/<name>.scrmodel`, next to the page) and adds it.
    pub async fn load_shipped(&self, name: &str) -> Result<(), String> {
        let bytes = crate::fetch::bytes(&crate::shipped::path_of(name)).await?;
        self.add_model(name, bytes)
    }

    /// Remembers which shipped models are loaded, for the next visit.
    pub fn remember_loaded(&self) {
        let names = self.model_names();
        let shipped: Vec<&str> = SHIPPED
            .iter()
            .chain(crate::shipped::REAL)
            .copied()
            .filter(|s| names.iter().any(|n| n == s))
            .collect();
        browser::save_setting(crate::shipped::STORAGE_KEY, &shipped);
    }

    /// Draws model `m`'s current image (with the overlays that are switched on).
    pub fn draw_model(&self, m: &LiveModel) {
        let cfg = m.model.config();
        let envelope = if self.live.show_envelope.get_untracked() {
            cfg.trained
                .as_ref()
                .map(|t| t.motion_envelope.as_slice())
                .filter(|e| !e.is_empty())
        } else {
            None
        };
        let id = format!("view-{}", m.name);
        browser::put_image(
            &id,
            &frame_rgba(&m.image, cfg.channels, envelope),
            cfg.resolution as u32,
        );
        browser::mark_first_frame();
        if self.live.show_centres.get_untracked()
            && let Some(o) = m.overlay()
        {
            browser::draw_overlay(&id, o, cfg.resolution, self.live.show_forces.get_untracked());
        }
        // The selected model also in the large view (its drawn canvas, overlay included).
        if self.live.plot_model.with_untracked(|p| *p == m.name) {
            browser::copy_canvas(&id, "big-view");
        }
    }
}

/// The shortest simulated time the frame loop hands to the models, ms (below any model's
/// step: the twin's 20 ms, the authors' 16.7 ms).
const MIN_STEP_MS: f64 = 10.0;

/// How far [`step_and_show`] runs the models.
#[derive(Clone, Copy, Debug)]
pub enum Advance {
    /// This many simulated seconds, each model in steps of its own dt (a remainder carried to
    /// the next call); a model with no step due is not read back.
    For(f64),
    /// This many steps of every model (0: read back and draw only).
    Steps(usize),
}

/// Runs the named models under `p` (bar) as `advance` says, reads back their frames
/// (awaiting on WebGPU) and draws them; stops at the first model error. The models are not
/// borrowed across the readback, so the page stays usable while it waits.
pub async fn step_and_show(sh: Shared, names: &[String], p: &[f64], advance: Advance) -> Result<(), String> {
    let plot = sh.live.plot_model.get_untracked();
    for name in names {
        let readout = {
            let mut sim = sh.live.sim.write_value();
            let Some(m) = sim.iter_mut().find(|m| &m.name == name) else {
                continue;
            };
            let steps = match advance {
                Advance::For(s) => m.steps_due(s),
                Advance::Steps(n) => n,
            };
            if steps == 0 && matches!(advance, Advance::For(_)) {
                continue;
            }
            m.advance(p, steps)?;
            m.readout()
        };
        let frame = readout.read().await.map_err(|e| format!("{name}: {e}"))?;
        let mut sim = sh.live.sim.write_value();
        if let Some(m) = sim.iter_mut().find(|m| &m.name == name) {
            m.apply(frame);
            sh.draw_model(m);
            // The page says when a model leaves what it was trained on (only on a change:
            // this runs at 50 Hz).
            let warning = m.check_health().warning();
            if sh.live.health.with_untracked(|h| h.get(name) != warning.as_ref()) {
                sh.live.health.update(|h| match warning {
                    Some(w) => {
                        h.insert(name.clone(), w);
                    }
                    None => {
                        h.remove(name);
                    }
                });
            }
            let seconds = m.simulated_s() as u64;
            if sh.live.clock.with_untracked(|c| c.get(name) != Some(&seconds)) {
                sh.live.clock.update(|c| {
                    c.insert(name.clone(), seconds);
                });
            }
            if m.name == plot {
                simulator::draw_latents(m);
            }
        }
    }
    Ok(())
}

impl Shared {
    /// Reads back and draws the named models' current state (after a reset or a load).
    pub fn show(&self, names: Vec<String>) {
        let sh = *self;
        leptos::task::spawn_local(async move {
            let _live = sh.take_models().await;
            if let Err(e) = step_and_show(sh, &names, &[0.0; 4], Advance::Steps(0)).await {
                sh.say(true, e);
            }
        });
    }

    /// Waits (woken, not polling) until no other task is stepping or reading back the live
    /// models, then holds them until the guard is dropped, on every path out of the holder
    /// (an early return or an error included). One readback at a time: WebGPU maps a staging
    /// buffer per read, and overlapping reads of the same models would also mix their frames.
    pub async fn take_models(&self) -> LiveGuard {
        self.live.live_lock.get_value().lock_arc().await
    }

    /// The live models if nobody holds them now (the frame loop skips a frame otherwise).
    pub fn try_take_models(&self) -> Option<LiveGuard> {
        self.live.live_lock.get_value().try_lock_arc()
    }

    /// All loaded models' names.
    pub fn model_names(&self) -> Vec<String> {
        self.live.sim.read_value().iter().map(|m| m.name.clone()).collect()
    }

    /// Runs the live view on `backend` (with `device`) from now on.
    pub fn move_live(&self, backend: Backend, device: &Device) {
        for m in self.live.sim.write_value().iter_mut() {
            m.move_to(backend, device);
        }
        self.live.backends.update(|r| r.live = backend);
    }
}

/// Times live-view frames of `model` (one step, read back, drawn: the live view's batch-1
/// work per model) on the current backend: `warm` unmeasured ones, then up to `frames` or
/// `budget_ms`, whichever ends first; ms per frame. The models return to rest afterwards.
pub async fn time_live(sh: Shared, model: &str, warm: usize, frames: usize, budget_ms: f64) -> Result<f64, String> {
    let names = [model.to_owned()];
    let p = [0.0, 0.4, 0.0, 0.4];
    for _ in 0..warm {
        step_and_show(sh, &names, &p, Advance::Steps(1)).await?;
    }
    let t0 = browser::now_ms();
    let mut n = 0;
    while n < frames.max(1) && (n == 0 || browser::now_ms() - t0 < budget_ms) {
        step_and_show(sh, &names, &p, Advance::Steps(1)).await?;
        n += 1;
    }
    let ms = (browser::now_ms() - t0) / n as f64;
    for m in sh.live.sim.write_value().iter_mut() {
        m.reset();
    }
    Ok(ms)
}

/// Finds WebGPU and picks the live view's backend: the URL's choice, or both timed on the
/// loaded models (batch 1 each) and the faster kept. Reports in `Shared::live.backends`. The frame
/// loop pauses while the measurement runs (it holds the live models' guard).
pub async fn choose_live_backend(sh: Shared) {
    let choice = sh.live.choice.get_value();
    if choice == Choice::Force(Backend::Cpu) {
        sh.live
            .backends
            .update(|r| r.webgpu = Some(Err("not asked for (backend=cpu in the URL)".into())));
        return;
    }
    let found = backend::init_webgpu().await;
    sh.live
        .backends
        .update(|r| r.webgpu = Some(found.as_ref().map(|g| g.adapter.clone()).map_err(Clone::clone)));
    let Ok(gpu) = found else {
        if choice == Choice::Force(Backend::WebGpu) {
            sh.say(
                true,
                "backend=webgpu was asked for, but WebGPU is not available here; the models run on the CPU",
            );
        }
        return;
    };
    sh.live.webgpu.set_value(Some(gpu.clone()));
    match choice {
        Choice::Force(Backend::Cpu) => {}
        Choice::Force(Backend::WebGpu) => {
            let live = sh.take_models().await;
            sh.move_live(Backend::WebGpu, &gpu.device);
            drop(live);
            sh.show(sh.model_names());
        }
        Choice::Auto => {
            let live = sh.take_models().await;
            sh.live.backends.update(|r| r.measuring = true);
            // One model's frames on each backend (the VON where it is loaded): the page is
            // paused meanwhile, so the measurement is short (a slow adapter shows in one frame).
            let names = sh.model_names();
            let probe = names
                .iter()
                .find(|n| *n == "von")
                .or(names.first())
                .cloned()
                .unwrap_or_default();
            let cpu_ms = time_live(sh, &probe, 3, 20, 300.0).await.ok();
            sh.move_live(Backend::WebGpu, &gpu.device);
            let gpu_ms = match time_live(sh, &probe, 2, 20, 300.0).await {
                Ok(ms) => Some(ms),
                Err(e) => {
                    sh.say(true, format!("WebGPU failed in the live view ({e}); back to the CPU"));
                    None
                }
            };
            let chosen = backend::pick(choice, cpu_ms, gpu_ms, gpu_ms.is_some());
            if chosen == Backend::Cpu {
                sh.move_live(Backend::Cpu, &Device::flex());
            }
            sh.live.backends.update(|r| {
                r.live_ms = (cpu_ms, gpu_ms);
                r.live_probe = probe;
                r.measuring = false;
            });
            drop(live);
            sh.show(sh.model_names());
        }
    }
}

/// One animation frame: step the visible models by the elapsed time (unless the last frame is
/// still being read back), draw them, animate the plan preview, and schedule the next frame.
fn frame(sh: Shared, last: f64, carry: f64, counted: (u32, f64)) {
    let t = browser::now_ms();
    let mut carry = carry;
    let mut counted = counted;
    if sh.live.running.get_untracked() {
        // Simulated ms to run; after a hidden tab or a long stall, no more than 0.2 s. Each
        // model steps at its own rate (the twin's models at 50 Hz, the authors' at 60 Hz).
        let speed = sh.live.speed.get_untracked();
        carry = (carry + (t - last) * speed).min(200.0 * speed.max(1.0));
        if carry >= MIN_STEP_MS
            && let Some(live) = sh.try_take_models()
        {
            let elapsed_s = carry / 1000.0;
            carry = 0.0;
            let p = sh.pressures();
            let visible: Vec<String> = sh
                .live
                .models
                .get_untracked()
                .iter()
                .filter(|m| m.visible)
                .map(|m| m.name.clone())
                .collect();
            leptos::task::spawn_local(async move {
                let _live = live;
                if let Err(e) = step_and_show(sh, &visible, &p, Advance::For(elapsed_s)).await {
                    sh.say(true, e);
                    sh.live.running.set(false);
                }
            });
            counted.0 += 1;
        }
    }
    if t - counted.1 >= 1000.0 {
        sh.live.fps.set(counted.0 as f64 * 1000.0 / (t - counted.1));
        counted = (0, t);
    }
    planning::animate_preview(&sh, t);
    request_animation_frame(move || frame(sh, t, carry, counted));
}

/// The page's state at start: the stored library (or an empty one and a notice when it
/// cannot be read), the twin's rest frame, nothing loaded yet.
fn initial_state() -> Shared {
    let (library, library_ok) = match browser::load_library() {
        Ok(l) => (l, true),
        Err(e) => {
            leptos::logging::error!("{e}");
            (Library::new(), false)
        }
    };
    // Drawings are gray 32x32, over the twin's camera at rest.
    let background = Drawing::background_of(&scr_core::model::rest::twin_rest_frame());
    Shared {
        live: LiveState {
            sim: StoredValue::new_local(Vec::new()),
            bytes: StoredValue::new(HashMap::new()),
            models: RwSignal::new(Vec::new()),
            kpa: std::array::from_fn(|_| RwSignal::new(0.1)),
            range: RwSignal::new(vec![[0.0, 0.0]; 4]),
            running: RwSignal::new(true),
            speed: RwSignal::new(1.0),
            fps: RwSignal::new(0.0),
            show_centres: RwSignal::new(true),
            show_forces: RwSignal::new(false),
            show_envelope: RwSignal::new(false),
            health: RwSignal::new(HashMap::new()),
            clock: RwSignal::new(HashMap::new()),
            plot_model: RwSignal::new(String::new()),
            webgpu: StoredValue::new_local(None),
            choice: StoredValue::new(Choice::Auto),
            backends: RwSignal::new(Report::default()),
            live_lock: StoredValue::new(Arc::new(async_lock::Mutex::new(()))),
        },
        targets: TargetState {
            library: RwSignal::new(library),
            library_ok: StoredValue::new(library_ok),
            drawing: StoredValue::new(Drawing::new(32, background)),
        },
        planning: PlanState {
            design: RwSignal::new(Design {
                preset: "setpoint_normal".into(),
                items: Vec::new(),
                duration_s: None,
            }),
            plan_model: RwSignal::new(String::new()),
            plan: RwSignal::new(None),
            actuator: RwSignal::new(None),
            through_actuator: RwSignal::new(true),
            progress: RwSignal::new(None),
            decoded: RwSignal::new(0),
            planner: Planner::new(),
            preview_t0: StoredValue::new(0.0),
        },
        run: RunState {
            session: RwSignal::new(Session::new()),
            socket: StoredValue::new_local(None),
            learning: RwSignal::new(false),
            learner: StoredValue::new_local(Default::default()),
        },
        notice: RwSignal::new(if library_ok {
            None
        } else {
            Some(Notice {
                error: true,
                text: "the saved library in browser storage cannot be read; it is kept untouched (states saved now live until reload, export them)".into(),
            })
        }),
    }
}

/// Loads the shipped models a visit asks for, then starts the frame loop (or, with
/// `?bench=`, the frame-rate benchmark).
async fn start(sh: Shared, set_status: WriteSignal<String>) {
    let (search, _) = browser::location();
    let (load, unknown) = crate::shipped::to_load(&search, browser::load_setting(crate::shipped::STORAGE_KEY));
    if !unknown.is_empty() {
        sh.say(
            true,
            format!(
                "?models= names {} that is not shipped (shipped: {})",
                unknown.join(", "),
                SHIPPED.join(", ")
            ),
        );
    }
    let mut errors = Vec::new();
    for name in &load {
        if let Err(e) = sh.load_shipped(name).await {
            errors.push(e);
        }
    }
    for m in sh.live.sim.read_value().iter() {
        sh.draw_model(m);
    }
    // The header counts the models live (a model loaded or removed later changes it).
    set_status.set(if errors.is_empty() {
        String::new()
    } else {
        crate::shipped::fetch_failure(&errors, load.len())
    });
    if let Some(which) = scr_core::query::param(&search, "bench") {
        choose_live_backend(sh).await;
        fps_bench::benchmark(sh, &which).await;
    } else {
        let t = browser::now_ms();
        frame(sh, t, 0.0, (0, t));
        choose_live_backend(sh).await;
    }
}

/// The header's status until the first models are loaded.
const LOADING: &str = "loading the shipped models…";

/// The page.
#[component]
pub fn App() -> impl IntoView {
    let sh = initial_state();
    match backend::choice_from_search(&browser::location().0) {
        Ok(c) => sh.live.choice.set_value(c),
        Err(e) => sh.say(true, e),
    }
    let (status, set_status) = signal(String::from(LOADING));
    leptos::task::spawn_local(start(sh, set_status));
    let notice = sh.notice;
    view! {
        <main>
            <header>
                <h1>"SCR latent control"</h1>
                <p class="status" id="status">{move || {
                    let extra = status.get();
                    if extra == LOADING {
                        return extra;
                    }
                    let n = sh.live.models.with(Vec::len);
                    let what = if sh.live.running.get() { "running" } else { "paused" };
                    let count = format!("{n} model{} {what} in wasm", if n == 1 { "" } else { "s" });
                    if extra.is_empty() { count } else { format!("{count}; {extra}") }
                }}</p>
                <ul class="status" id="backends">
                    {move || sh.live.backends.get().describe().into_iter().map(|l| view! { <li>{l}</li> }).collect_view()}
                </ul>
                <p id="notice" class=move || match notice.get() { Some(n) if n.error => "notice error", Some(_) => "notice", None => "notice empty" }>
                    {move || notice.get().map(|n| n.text).unwrap_or_default()}
                    <button class="dismiss" on:click=move |_| notice.set(None)>"×"</button>
                </p>
            </header>
            // Four panels on one screen (styles.css: a 2x2 grid from 1100 px wide, each
            // panel scrolling on its own; one column on a narrow screen).
            <div class="panels">
                {simulator::section(sh)}
                <div class="column" id="targets">
                    {library::section(sh)}
                    {drawing::section(sh)}
                </div>
                {planning::section(sh)}
                {execution::section(sh)}
            </div>
            {training::section(sh)}
        </main>
    }
}
