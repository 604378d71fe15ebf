#!/usr/bin/env bash
# Benchmark of `scr evaluate control` for the six shipped models: the whole control
# table in-process on the twin, then through a real scr-bridge on the twin rig (plans stream in
# real time at 50 Hz, so the bridge run is bounded below by the plans' total duration). Prints
# wall time and the per-stage sums (planning, execution, scoring) from the CSVs. Each run starts
# from an empty output folder (no cached cells).
# Usage: bench/evaluate.sh [--in-process-only]
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
cargo build --release --locked -p scr-cli -p scr-bridge
bin="$CARGO_TARGET_DIR/release"
mkdir -p data
[ -f data/twin_steps.npz ] || "$bin/scr" record --kind steps --minutes 15 --seed 2 --out data/twin_steps.npz
work=$(mktemp -d)
trap 'kill ${bridge_pid:-} 2>/dev/null || true; rm -rf "$work"' EXIT
stages() {  # sums of plan_s, exec_s, score_s over the ok rows of a control CSV
  awk -F, 'NR > 1 && $4 == "ok" { n++; p += $11; e += $12; s += $13 }
           END { printf "  %d trajectories: planning %.1f s, execution %.1f s, scoring %.2f s\n", n, p, e, s }' "$1"
}
echo "== in-process (the twin in the scr process), $(nproc) cores"
start=$(date +%s%N)
"$bin/scr" evaluate control --models static/models --out "$work/inproc" >/dev/null
echo "  wall $(( ($(date +%s%N) - start) / 1000000 )) ms"
stages "$work/inproc/control.csv"
[ "${1:-}" = "--in-process-only" ] && exit 0
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
"$bin/scr-bridge" --rig twin --listen "127.0.0.1:$port" --token bench-0123456789ab --static-dir static \
  --recordings-dir "$work/recordings" 2>/dev/null &
bridge_pid=$!
sleep 1
echo "== through scr-bridge (twin rig, real-time 50 Hz streaming)"
start=$(date +%s%N)
"$bin/scr" evaluate control --models static/models --out "$work/bridge" --bridge "http://127.0.0.1:$port/?token=bench-0123456789ab" >/dev/null
echo "  wall $(( ($(date +%s%N) - start) / 1000000 )) ms"
stages "$work/bridge/control_bridge.csv"
