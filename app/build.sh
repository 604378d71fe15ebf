#!/usr/bin/env bash
# Builds the browser app: the wasm32 build of scr-app with burn's CPU backend into static/pkg,
# and with burn's CPU and wgpu backends (feature `webgpu`) into static/pkg-webgpu, each with
# wasm-bindgen's JS glue. static/index.html loads the WebGPU build where the browser offers
# a WebGPU adapter, the CPU build elsewhere. Installs wasm-bindgen-cli 0.2.130 on first use
# (about 4 min; the version must equal the lock file's wasm-bindgen). Offline afterwards.
# Usage: app/build.sh   (from anywhere; used by ./demo.sh and ./test.sh)
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
rustup target add wasm32-unknown-unknown >/dev/null 2>&1 || true
if [ "$(wasm-bindgen --version 2>/dev/null)" != "wasm-bindgen 0.2.130" ]; then
  cargo install wasm-bindgen-cli --version 0.2.130
fi
# Two builds (index.html loads pkg-webgpu only where the browser offers a WebGPU adapter).
out="$CARGO_TARGET_DIR/wasm32-unknown-unknown/release/scr-app.wasm"
cargo build --release --locked -p scr-app --target wasm32-unknown-unknown
wasm-bindgen --target web --no-typescript --out-dir static/pkg "$out"
cargo build --release --locked -p scr-app --features webgpu --target wasm32-unknown-unknown
wasm-bindgen --target web --no-typescript --out-dir static/pkg-webgpu "$out"
# Every export wrapped in a run of all constructors (command-style linkage) costs ~0.3 ms per
# browser call; main calls __wasm_call_ctors once so that wasm-ld does not wrap (issue 20).
for glue in static/pkg/scr-app.js static/pkg-webgpu/scr-app.js; do
  if grep -q _command_export "$glue"; then
    echo "error: $glue wraps exports in __wasm_call_ctors (_command_export): main must call it" >&2
    exit 1
  fi
done
