//! libFuzzer target: a WebSocket text message to the bridge ([`scr_fuzz::checks::client_message`]).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| scr_fuzz::checks::client_message(data));
