//! The properties the fuzz targets check ([`checks`]), shared with the bounded corpus run
//! of `bridge/tests/fuzz_corpus.rs`.

pub mod checks;
