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
