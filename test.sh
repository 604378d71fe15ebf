#!/usr/bin/env bash
# Runs every test on a fresh machine (only the Rust toolchain needed): installs the wasm
# target and a small numpy venv for the file-format checks, then tests, wasm builds and
# benchmark builds. Usage: ./test.sh
set -euo pipefail
cd "$(dirname "$0")"
# One shared target dir outside the clone, so repeated runs (and CI) reuse builds.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"

echo "== setup"
rustup target add wasm32-unknown-unknown
if ! .venv/bin/python -c "import numpy" 2>/dev/null; then
  python3 -m venv .venv
  .venv/bin/pip install --quiet "numpy==2.4.6"
fi
export SCR_PYTHON="$PWD/.venv/bin/python"

echo "== native tests of every crate, the app's logic included (release profile, shared with benches and builds)"
cargo test --release --locked --workspace

echo "== scr-core and the app build for wasm32-unknown-unknown"
# One invocation, so both share one feature set and burn is compiled for wasm once.
cargo build --release --locked -p scr-core -p scr-app --target wasm32-unknown-unknown

echo "== benchmarks compile (run them with: cargo bench -p scr-core --bench twin)"
cargo bench --locked --workspace --no-run

echo "== all tests passed"
