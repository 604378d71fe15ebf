//! `scr-bridge`: the lab-PC daemon between the browser app and the robot's pressure
//! controller. So far: the WebSocket protocol ([`protocol`]), plan validation against the
//! rig's limits ([`safety`]) and the serial frame codec ([`serial::frame`]); the server, rig
//! drivers and watchdog build on these.

pub mod protocol;
pub mod safety;
pub mod serial;
