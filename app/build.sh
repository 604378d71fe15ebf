#!/usr/bin/env bash
# Builds the browser app: the wasm32 build of scr-app with burn's CPU backend into static/pkg,
# and with burn's CPU and wgpu backends (feature `webgpu`) into static/pkg-webgpu, each with
# wasm-bindgen's JS glue. static/index.html loads the WebGPU build where the browser offers
# a WebGPU adapter, the CPU build elsewhere. Installs wasm-bindgen-cli 0.2.130 on first use
# (about 4 min; the version must equal the lock file's wasm-bindgen). Offline afterwards.
# Then: static/sw.js (the service worker, app/site/sw.js with a hash of every asset as its
# version) and gzip siblings (x.wasm.gz, ...) that scr-bridge serves to browsers taking gzip.
# Usage: app/build.sh               (from anywhere; used by ./demo.sh and ./test.sh)
#        app/build.sh --site DIR    (also writes DIR: the page as a static site for any host)
set -euo pipefail
site=""
case "${1:-}" in
  "") ;;
  --site) site="${2:?--site needs a folder: app/build.sh --site dist/}" ;;
  *) echo "error: unknown argument \`$1\` (usage: app/build.sh [--site DIR])" >&2; exit 2 ;;
esac
[ -z "$site" ] || site="$(mkdir -p "$site" && cd "$site" && pwd)"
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
# browser call; main calls __wasm_call_ctors once so that wasm-ld does not wrap (the training-speed work found it).
for glue in static/pkg/scr-app.js static/pkg-webgpu/scr-app.js; do
  if grep -q _command_export "$glue"; then
    echo "error: $glue wraps exports in __wasm_call_ctors (_command_export): main must call it" >&2
    exit 1
  fi
done

# The service worker's version: one hash of every asset the page may fetch, so any change
# installs a new worker whose fresh cache replaces the old one.
assets=(static/index.html static/styles.css static/worker.js static/pkg/* static/pkg-webgpu/* static/models/*.scrmodel static/models/*.eval.csv static/models/*.loss.png static/models/real/*.scrmodel static/targets/*.json)
assets=($(printf '%s\n' "${assets[@]}" | grep -v '\.gz$'))
version="$(cat "${assets[@]}" app/site/sw.js | sha256sum | cut -c1-16)"
sed "s/@VERSION@/$version/" app/site/sw.js > static/sw.js.tmp && mv static/sw.js.tmp static/sw.js
# Precompressed siblings (gzip -9, no name or time inside, so a rebuild gives the same bytes):
# the bridge sends x.gz for x with Content-Encoding: gzip where the browser takes it.
for f in "${assets[@]}" static/sw.js; do
  gzip -9 -n -k -f "$f"
done
if [ -n "$site" ]; then
  rm -rf "$site"/pkg "$site"/pkg-webgpu "$site"/models "$site"/targets
  mkdir -p "$site/models/real" "$site/targets"
  cp -r static/index.html static/index.html.gz static/styles.css static/styles.css.gz static/worker.js static/worker.js.gz \
    static/sw.js static/sw.js.gz static/pkg static/pkg-webgpu "$site/"
  cp static/models/*.scrmodel static/models/*.scrmodel.gz static/models/*.eval.csv static/models/*.loss.png "$site/models/"
  cp static/models/real/*.scrmodel static/models/real/*.scrmodel.gz "$site/models/real/"
  cp static/targets/*.json static/targets/*.json.gz "$site/targets/"
  echo "static site in $site ($(du -sh "$site" | cut -f1)): serve it from any static host (docs/static-site.md)"
fi
