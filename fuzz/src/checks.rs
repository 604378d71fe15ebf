//! What must hold for any input to the bridge's two parsers: `cargo fuzz` drives these with
//! libFuzzer's inputs, `bridge/tests/fuzz_corpus.rs` with the corpus and seeded mutations of
//! it (the same functions: the file is included there by path).

use scr_bridge::serial::frame::{LineReader, MAX_LINE, decode, encode};
use scr_core::protocol::{decode_client, encode_client, refused_upload};

/// Any bytes as a WebSocket text message: decoding never panics, and a message that decodes
/// survives its own encoding unchanged.
pub fn client_message(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let _ = refused_upload(text);
    if let Ok(msg) = decode_client(text) {
        let line = encode_client(&msg);
        assert_eq!(decode_client(&line).as_ref(), Ok(&msg), "{text} -> {line}");
    }
}

/// Any bytes from a serial line: one line decodes without panicking and a frame that decodes
/// survives its own encoding; as a byte stream in chunks, the line reader yields only frames
/// whose encoding fits a line.
pub fn serial_frame(data: &[u8]) {
    if let Ok(f) = decode(data) {
        let line = encode(&f);
        assert_eq!(decode(line.trim_end().as_bytes()).as_ref(), Ok(&f), "{line}");
    }
    let mut reader = LineReader::new();
    let step = 1 + data.first().map_or(0, |b| *b as usize % 13);
    for chunk in data.chunks(step) {
        for f in reader.push(chunk).into_iter().flatten() {
            assert!(encode(&f).len() <= MAX_LINE + 1, "{f:?} does not fit a line");
        }
    }
}
