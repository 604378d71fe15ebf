//! The serial rig: the framed line protocol spoken with the pressure controller firmware.

pub mod frame;
