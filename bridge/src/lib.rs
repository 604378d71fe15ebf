//! `scr-bridge`: the lab-PC daemon between the browser app and the robot's pressure
//! controller.
//!
//! * [`protocol`]: the versioned JSON WebSocket protocol (wire format only);
//! * [`safety`]: plan validation against the rig's limits;
//! * [`serial`]: the framed line protocol spoken with the firmware;
//! * [`rig`]: rig drivers behind one trait (twin, serial; the emulator is a binary);
//! * [`stream`]: the 50 Hz executor on absolute deadlines, ramp-to-rest and vent;
//! * [`recordings`]: every run recorded in the recordings' npz layout;
//! * [`http`], [`server`]: one port for the app, recordings and the WebSocket, with the
//!   Origin and token checks before the upgrade, one controller, and the watchdog.

pub mod http;
/// The wire format, shared with the browser app (it lives in `scr-core`, which builds for wasm).
pub use scr_core::protocol;
pub mod recordings;
pub mod rig;
pub mod safety;
pub mod serial;
pub mod server;
pub mod stream;
