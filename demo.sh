#!/usr/bin/env bash
# The main job. For now: record the lab datasets on the physics twin (15 min smooth
# excitation for training, 15 min steps for validation, the static set derived from the
# steps) and say where they went. Usage: ./demo.sh [OUT_DIR]   (default: data/)
set -euo pipefail
cd "$(dirname "$0")"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
out="${1:-data}"
mkdir -p "$out"
cargo build --release --locked -p scr-cli
scr="$CARGO_TARGET_DIR/release/scr"
"$scr" record --kind smooth --minutes 15 --seed 1 --out "$out/twin_smooth.npz"
"$scr" record --kind steps --minutes 15 --seed 2 --out "$out/twin_steps.npz"
"$scr" record --kind static --from "$out/twin_steps.npz" --out "$out/twin_static.npz"
echo
echo "Recordings (the authors' scr_match2 npz layout) are in $(cd "$out" && pwd):"
ls -l "$out"/twin_*.npz
echo "Load them in Python with: numpy.load('$out/twin_smooth.npz')"
