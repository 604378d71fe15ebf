//! `scr-bridge`: the lab-PC daemon between the browser app and the robot's pressure
//! controller, laid out like tokio's mini-redis:
//!
//! * [`server`]: bind, accept under the caps of [`admission`], shut down on SIGINT/SIGTERM;
//! * [`routes`]: what is served where (Host check, static files streamed, recordings behind
//!   the token), on the wire format of [`http`];
//! * [`session`]: one WebSocket client (Origin and token, hello, role, release), its socket
//!   read under the [`budget`] of what a session may hold of a message on its way in;
//! * [`cmd`]: one file per message with its `apply`; [`plans`]: a session's plans;
//! * [`protocol`]: the versioned JSON wire format (in `scr-core`, shared with the app);
//! * [`safety`]: the one plan check and the rate-limited ramp to rest;
//! * [`stream`]: the 50 Hz executor on absolute deadlines; [`state`]: what they share;
//!   [`control`]: who controls the rig, read by both;
//! * [`rig`]: rig drivers behind one trait (twin, serial; the emulator is a binary), with
//!   [`camera`] sources for rigs without one (V4L2, replay), and
//!   [`serial`] their framed line protocol; [`recordings`]: every run in the npz layout;
//! * [`config`]: the settings.

pub mod admission;
pub mod budget;
pub mod camera;
pub mod cmd;
pub mod config;
pub mod control;
pub mod http;
pub mod plans;
/// The wire format, shared with the browser app (it lives in `scr-core`, which builds for wasm).
pub use scr_core::protocol;
pub mod recordings;
pub mod rig;
pub mod routes;
pub mod safety;
pub mod serial;
pub mod server;
pub mod session;
pub mod state;
pub mod stream;
pub mod token;
