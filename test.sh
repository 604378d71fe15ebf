#!/usr/bin/env bash
# Runs every test on a fresh machine (only the Rust toolchain needed): installs the wasm
# target, wasm-bindgen-cli 0.2.130, headless Chromium + chromedriver (apt) and a small numpy
# venv for the file-format checks; checks formatting, clippy's lints and the docs; builds the browser app; then the native tests (the browser
# end-to-end tests included), the app's wasm unit tests in Chromium, and benchmark builds.
# Screenshots of the browser tests are kept in artifacts/browser/. Usage: ./test.sh
set -euo pipefail
cd "$(dirname "$0")"
# One shared target dir outside the clone, so repeated runs (and CI) reuse builds.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"

echo "== setup"
rustup target add wasm32-unknown-unknown
rustup component add rustfmt clippy
if ! [ -x /usr/bin/chromium ] || ! [ -x /usr/bin/chromedriver ]; then
  sudo=""; [ "$(id -u)" = 0 ] || sudo="sudo"
  $sudo apt-get update -qq && $sudo apt-get install -y -qq chromium chromium-driver
fi
if ! .venv/bin/python -c "import numpy" 2>/dev/null; then
  python3 -m venv .venv
  .venv/bin/pip install --quiet "numpy==2.4.6"
fi
export SCR_PYTHON="$PWD/.venv/bin/python"

echo "== lint: rustfmt, clippy (warnings are errors), rustdoc (broken links are errors)"
cargo fmt --all --check
cargo clippy --release --locked --workspace --all-targets -- -D warnings
RUSTDOCFLAGS="-D warnings" cargo doc --release --locked --workspace --no-deps

echo "== the browser app: scr-core and scr-app for wasm32-unknown-unknown, into static/pkg; the static site into dist/"
app/build.sh --site dist

echo "== native tests of every crate: the app's logic and the browser end-to-end tests included"
cargo test --release --locked --workspace

echo "== the app's page glue in headless Chromium (wasm-bindgen-test)"
(cd app && CHROMEDRIVER=/usr/bin/chromedriver WASM_BINDGEN_TEST_TIMEOUT=300 \
  CARGO_TARGET_WASM32_UNKNOWN_UNKNOWN_RUNNER=wasm-bindgen-test-runner \
  cargo test --release --locked -p scr-app --features webgpu --target wasm32-unknown-unknown)

echo "== benchmarks compile (run them with: cargo bench -p scr-core --bench twin)"
cargo bench --locked --workspace --no-run

echo "== all tests passed"
