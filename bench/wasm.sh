#!/usr/bin/env bash
# Model speed in WebAssembly (Node.js, single thread) next to native, on this machine.
# Usage: bench/wasm.sh
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
rustup target add wasm32-wasip1
cargo build --release --locked -p scr-core --example model_speed --target wasm32-wasip1
echo "== wasm32 (Node.js $(node --version), WASI)"
node --no-warnings bench/run_wasi.mjs "$CARGO_TARGET_DIR/wasm32-wasip1/release/examples/model_speed.wasm"
echo "== native (burn flex, single-threaded build of scr-core)"
cargo run --release --locked -p scr-core --example model_speed
