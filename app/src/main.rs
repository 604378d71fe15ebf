//! The browser app (Leptos, client-side rendering), served by `scr-bridge`.
//!
//! The page runs the six shipped models (`models/*.scrmodel`) in wasm: a live simulator under
//! four pressure sliders (kPa), saved states and drawn targets kept in browser storage, target
//! design, planning in a Web Worker, and execution on the rig through the bridge's WebSocket.
//! The same wasm starts in the planner worker (`static/worker.js`), where `main` finds no
//! window and installs the job handler instead of the page.
//!
//! Modules that decide something (`library`, `drawing`, `design`, `planner`, `execution`,
//! `live`, `plot`, `units`) are plain Rust, tested natively; `browser`, `worker`, `fetch` and
//! `ui` are the page glue.

mod backend;
mod browser;
mod design;
mod drawing;
mod execution;
mod fetch;
mod library;
mod live;
mod planner;
mod plot;
mod ui;
mod units;
#[cfg(all(test, target_arch = "wasm32"))]
mod wasm_tests;
mod worker;

fn main() {
    if web_sys::window().is_some() {
        leptos::mount::mount_to_body(ui::App);
    } else {
        worker::install();
    }
}
