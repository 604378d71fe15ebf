#!/usr/bin/env bash
# The main job: builds the browser app, then runs the bridge with the physics-twin rig serving
# the app and the shipped models
# (static/) on http://127.0.0.1:8080; it prints the URL with this start's access token.
# First run on a fresh machine: also installs wasm-bindgen-cli 0.2.130 (about 4 min).
# Also records the twin datasets into data/ and identifies the twin's pressure controller
# from them if they are missing (a few seconds).
# Usage: ./demo.sh [scr-bridge flags...]   e.g. ./demo.sh --rig emulator
#        SCR_DEMO_DRY_RUN=1 ./demo.sh [flags]  prints the bridge command it would run
set -euo pipefail
cd "$(dirname "$0")"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
# The twin's pressure controller as `scr identify-actuator` finds it in the step recording
# (dead time, lag, rate limits; about 10 s): the bridge hands it to the page, which then plans
# through it and closes the loop through it (docs/planning.md). Not for another rig or twin
# variant: a flag naming one (or the user's own --actuator) leaves it out.
controller=(--actuator data/twin_actuator.json)
# Each shipped model's speed against this twin (`scr fit-speed` on a bridge's recordings of 16
# plans' runs, studies/speed_study.sh): plans through the controller run each model at it (the
# VON's upswing 0.37 -> 0.14 of the plain plan). Fitted for these models on the default twin:
# left out for another rig or variant as the controller model is (and for the user's own
# --model-speeds); each fit names its model file, so after retraining the bridge drops the
# stale ones with a warning (refit them: studies/speed_study.sh).
speeds=()
[ -f static/models/speeds.json ] && speeds=(--model-speeds static/models/speeds.json)
for a in "$@"; do
  case "$a" in --twin-config* | --serial-port* | serial | --rig=serial) controller=() speeds=() ;; esac
  case "$a" in --actuator*) controller=() ;; --model-speeds*) speeds=() ;; esac
  # A rig made from a model keeps the twin's pressure loop (so its controller model) but not
  # the twin's models' speeds (fitted against the twin's robot).
  case "$a" in model:* | --rig=model:*) speeds=() ;; esac
done
if [ -n "${SCR_DEMO_DRY_RUN:-}" ]; then
  # Prints the bridge's command line and stops (no build, no data): tests/demo.rs checks
  # which rig models a flag leaves out.
  echo scr-bridge --rig twin --static-dir static --recordings-dir recordings "${controller[@]}" "${speeds[@]}" "$@"
  exit 0
fi
rustup target add wasm32-unknown-unknown >/dev/null 2>&1 || true
cargo build --release --locked -p scr-cli -p scr-bridge
bin="$CARGO_TARGET_DIR/release"
app/build.sh
mkdir -p data
[ -f data/twin_smooth.npz ] || "$bin/scr" record --kind smooth --minutes 15 --seed 1 --out data/twin_smooth.npz
[ -f data/twin_steps.npz ] || "$bin/scr" record --kind steps --minutes 15 --seed 2 --out data/twin_steps.npz
[ -f data/twin_static.npz ] || "$bin/scr" record --kind static --from data/twin_steps.npz --out data/twin_static.npz
[ -f data/twin_actuator.json ] || "$bin/scr" identify-actuator --recording data/twin_steps.npz --out data/twin_actuator.json
echo "shipped models: $(ls static/models/*.scrmodel 2>/dev/null | xargs -n1 basename 2>/dev/null | tr '\n' ' ')"
echo "recordings of executed plans go to recordings/ (listed at /recordings on the bridge)"
exec "$bin/scr-bridge" --rig twin --static-dir static --recordings-dir recordings "${controller[@]}" "${speeds[@]}" "$@"
