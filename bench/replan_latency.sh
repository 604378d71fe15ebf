#!/usr/bin/env bash
# Closed-loop re-plan latency against the 20 ms step. Runs the closed-loop
# control evaluation (`scr evaluate control --closed-loop`, the tracker's defaults) of the VON
# and Koopman+ABCD on every trajectory of the six target sets, in-process on the twin (or,
# with BRIDGE=URL, through a running scr-bridge, so the amendments go over the WebSocket to the
# 50 Hz stream), from an empty folder, then prints per model and trajectory type: re-plans,
# the mean and worst time of one re-plan (encode the camera frame, update the estimate,
# optimise the next 50 steps' commands), that worst time against the 20 ms step, and the
# amendments applied, late or refused. With ACTUATOR=actuator.json the plans are made and
# re-planned through that pressure-controller model (`--actuator`); with TRACKER=file.toml the
# tracker takes those settings (e.g. `input_gains = [1.0]`: one observer, no candidate gains).
# Usage: bench/replan_latency.sh [OUT_DIR]   (default: a temporary folder)
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
[ -n "${SCR:-}" ] || cargo build --release --locked -p scr-cli
scr="${SCR:-$CARGO_TARGET_DIR/release/scr}"
out="${1:-$(mktemp -d)}"
bridge=(); [ -z "${BRIDGE:-}" ] || bridge=(--bridge "$BRIDGE")
actuator=(); [ -z "${ACTUATOR:-}" ] || actuator=(--actuator "$ACTUATOR")
tracker=(); [ -z "${TRACKER:-}" ] || tracker=(--tracker "$TRACKER")
echo "machine: $(nproc) cores, load $(cut -d' ' -f1-3 /proc/loadavg); output in $out"
start=$(date +%s)
"$scr" evaluate control --models static/models/von.scrmodel static/models/koopman_abcd.scrmodel \
  --out "$out" --closed-loop "${tracker[@]}" "${bridge[@]}" "${actuator[@]}" >/dev/null
echo "wall time $(( $(date +%s) - start )) s"
dir="$out/cells/control_closed"; [ -z "${BRIDGE:-}" ] || dir="$out/cells/control_bridge_closed"
python3 - "$dir" <<'PY'
import json, os, sys
from collections import defaultdict
rows = defaultdict(lambda: {"replans": 0, "sum": 0.0, "max": 0.0, "applied": 0, "late": 0, "refused": 0})
for name in sorted(os.listdir(sys.argv[1])):
    if not name.endswith(".json"):
        continue
    cell = json.load(open(os.path.join(sys.argv[1], name))).get("value") or {}
    loop = cell.get("closed_loop")
    if not loop:
        continue
    r = rows[(cell["model"], cell["kind"])]
    r["replans"] += loop["replans"]
    r["sum"] += loop["replan_ms"][0] * loop["replans"]
    r["max"] = max(r["max"], loop["replan_ms"][1])
    for k in ("applied", "late", "refused"):
        r[k] += loop["amends"][k]
print("| model | type | re-plans | mean ms | worst ms | worst / 20 ms step | applied | late | refused |")
print("|---|---|---|---|---|---|---|---|---|")
for (model, kind), r in sorted(rows.items()):
    mean = r["sum"] / max(r["replans"], 1)
    print(f"| {model} | {kind} | {r['replans']} | {mean:.1f} | {r['max']:.1f} | {r['max'] / 20:.2f} | {r['applied']} | {r['late']} | {r['refused']} |")
PY
