//! libFuzzer target: bytes on the serial line from the firmware ([`scr_fuzz::checks::serial_frame`]).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| scr_fuzz::checks::serial_frame(data));
