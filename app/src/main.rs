//! The browser app (Leptos, client-side rendering), served by `scr-bridge`.
//!
//! The page runs the shipped models (`models/*.scrmodel`, two on a first visit, the others on
//! a click) in wasm: a live simulator under
//! four pressure sliders (kPa), saved states and drawn targets kept in browser storage, target
//! design, planning in a Web Worker, and execution on the rig through the bridge's WebSocket.
//! The same wasm starts in the planner worker (`static/worker.js`), where `main` finds no
//! window and installs the job handler instead of the page.
//!
//! Modules that decide something (`address`, `closed_loop`, `library`, `drawing`, `design`, `planner`, `execution`,
//! `live`, `plot`, `shipped`, `units`) are plain Rust, tested natively; `browser`, `worker`, `fetch` and
//! `ui` are the page glue.

mod address;
mod backend;
mod browser;
mod closed_loop;
mod design;
mod drawing;
mod execution;
mod fetch;
mod learned_controller;
mod library;
mod live;
mod planner;
mod plot;
mod rig_speeds;
mod shipped;
mod training;
mod ui;
mod units;
#[cfg(all(test, target_arch = "wasm32"))]
mod wasm_tests;
mod worker;

// The WebGPU build links about 4,900 `inventory` constructors (cubecl). A program that
// never calls `__wasm_call_ctors` itself gets "command-style" linkage from wasm-ld: every
// export (malloc, free, closure shims: every browser call that passes an object) is wrapped
// in a call that runs all of them again, about 0.3 ms each time. Calling it once, first, from
// the exported `main` (which the worker runs too) makes wasm-ld leave the exports alone
// (the `inventory` crate's docs, "WebAssembly and constructors"); `app/build.sh` checks the
// glue for the wrappers.
#[cfg(target_family = "wasm")]
unsafe extern "C" {
    fn __wasm_call_ctors();
}

fn main() {
    #[cfg(target_family = "wasm")]
    // SAFETY: the linker's constructor function, run once before anything else, as an
    // embedder of a reactor module would; the constructors are idempotent anyway.
    unsafe {
        __wasm_call_ctors();
    }
    if web_sys::window().is_some() {
        leptos::mount::mount_to_body(ui::App);
    } else {
        worker::install();
    }
}
