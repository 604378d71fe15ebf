#!/usr/bin/env bash
# Plans through the pressure controller are timed to the model's speed, and the VON
# and Koopman + ABCD run a few percent fast for the motions such plans make (docs/studies/actuator.md). This study measures
# each model's speed against the twin from recordings of a few plans' runs, never from the
# evaluation's targets, then plans with it:
#
#  1. Training targets, not the evaluation's: the dynamic specs with seed 9001, 4 trajectories
#     each of dynamic normal and dynamic fast, designed by the shipped Koopman.
#  2. The VON and Koopman + ABCD plan each through the twin's identified controller
#     (report/actuator/<twin>.json) and run it on a scr-bridge twin rig, which records every
#     run (16 recordings, ~1 min of real time).
#  3. `scr fit-speed` fits all six shipped models on those recordings (report/speed/<twin>.json
#     and its figure).
#  4. The control evaluation of the six with --model-speeds, through the controller and plain,
#     compared with report/actuator/<twin>_{aware,plain} (the same planner without speeds).
# Done on the default twin and on the slow-controller variant, each from its own runs.
# Results: report/speed/<twin>.json, <twin>_<aware|plain>/ (evaluation folders; a rerun
# resumes), <twin>_comparison.txt; work/ is rebuilt (not committed).
# Usage: studies/speed_study.sh            SCR=dir/scr BRIDGE=dir/scr-bridge: those binaries
#        MODELS=DIR OUT=DIR studies/speed_study.sh: DIR's models (a VON and a Koopman + ABCD make
#        the runs), results in OUT, no comparison (studies/on_policy_round2_study.sh)
# Runtime: about 15 min on 2 cores (the bridge runs ~1 min, the fits, four evaluations).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
[ -n "${SCR:-}" ] || cargo build --release --locked -p scr-cli -p scr-bridge
scr="${SCR:-$CARGO_TARGET_DIR/release/scr}"
bridge="${BRIDGE:-$(dirname "$scr")/scr-bridge}"
models="${MODELS:-static/models}"
out="${OUT:-report/speed}"
work="$out/work"
mkdir -p "$work"
source studies/plan_runs.sh  # design_training_targets, record_runs
# 1. Training targets.
design_training_targets "$scr" "$work" 9001 4 static/models/koopman.scrmodel
for twin in twin slow_controller; do
  cfg=(); [ "$twin" = twin ] || cfg=(--twin-config "static/twin/$twin.toml")
  actuator="report/actuator/$twin.json"
  # 2. The planner's own runs through the controller, recorded by a bridge.
  record_runs "$scr" "$bridge" "$work/$twin" "$work" "${cfg[@]}" -- \
    --models "$models/von.scrmodel" "$models/koopman_abcd.scrmodel" --actuator "$actuator"
  # 3. Each model's speed on those runs.
  [ -f "$out/$twin.json" ] || "$scr" fit-speed --models "$models" --recording "$work/$twin/recordings" --out "$out/$twin.json"
  # 4. The evaluation with the speeds, through the controller and plain.
  "$scr" evaluate control --models "$models" --out "$out/${twin}_aware" "${cfg[@]}" --actuator "$actuator" --model-speeds "$out/$twin.json"
  "$scr" evaluate control --models "$models" --out "$out/${twin}_plain" "${cfg[@]}" --model-speeds "$out/$twin.json"
done
# The comparison is with the shipped models' evaluations (report/actuator/).
[ "$models" = static/models ] || exit 0
source studies/tables.sh  # compare
for twin in twin slow_controller; do
  {
    echo "== $twin: image MSE, plain / through the controller / through the controller with the fitted speeds / plain with them; each against plain"
    compare "report/actuator/${twin}_plain/control.csv" "report/actuator/${twin}_aware/control.csv" \
      "$out/${twin}_aware/control.csv" "$out/${twin}_plain/control.csv"
  } | tee "$out/${twin}_comparison.txt"
done
