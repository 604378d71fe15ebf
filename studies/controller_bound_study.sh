#!/usr/bin/env bash
# How much of the plain plan's error can any plan of commanded pressures remove?
# Planning through the controller model at best makes the controller transparent: the robot
# then receives the measured pressures the plan was optimised for. The bound of that is a
# twin whose pressure loop follows its command at once (static/twin/ideal_controller.toml),
# planned through its own identified model (dead time only) with the same path cost and the
# same fitted speeds (report/speed/twin.json; a model's speed is its timing against the
# robot's response to measured pressures, not against the controller).
#
#  1. `scr identify-actuator --twin` on the ideal twin (report/controller_bound/ideal.json).
#  2. The control evaluation of the six shipped models on it, through that model, with the
#     speeds (report/controller_bound/ideal_aware/).
#  3. Against the default twin's plain plans (the paper's, no speeds: report/actuator/
#     twin_plain, studies/actuator_study.sh) and its plans through its controller with the
#     speeds (report/speed/twin_aware, studies/speed_study.sh); the same for the slow-controller
#     twin (the rod is the same, only the pressure loop differs).
# Results: report/controller_bound/comparison.txt. A rerun resumes (the evaluation does).
# Usage: studies/controller_bound_study.sh     SCR=dir/scr: that binary
# Runtime: about 5 min on 2 cores (needs the actuator and speed studies).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
[ -n "${SCR:-}" ] || cargo build --release --locked -p scr-cli
scr="${SCR:-$CARGO_TARGET_DIR/release/scr}"
out=report/controller_bound
ideal=static/twin/ideal_controller.toml
mkdir -p "$out"
for f in report/speed/twin.json report/actuator/{twin,slow_controller}_plain/control.csv report/speed/{twin,slow_controller}_aware/control.csv; do
  [ -f "$f" ] || { echo "missing $f: run studies/actuator_study.sh and studies/speed_study.sh first" >&2; exit 1; }
done
# 1. The ideal controller's own model, identified as a lab would.
[ -f "$out/ideal.json" ] || "$scr" identify-actuator --twin --twin-config "$ideal" --out "$out/ideal.json"
# 2. The evaluation through it.
"$scr" evaluate control --models static/models --twin-config "$ideal" --actuator "$out/ideal.json" \
  --model-speeds report/speed/twin.json --out "$out/ideal_aware"
# 3. The comparison (`compare`, studies/tables.sh).
source studies/tables.sh
{
  echo "== image MSE: plain (default twin) / through its controller with the speeds / through an ideal controller with the speeds; each against plain"
  compare report/actuator/twin_plain/control.csv report/speed/twin_aware/control.csv "$out/ideal_aware/control.csv"
  echo "== the same against the slow-controller twin: its plain plans / through its controller with its speeds / through an ideal controller"
  compare report/actuator/slow_controller_plain/control.csv report/speed/slow_controller_aware/control.csv "$out/ideal_aware/control.csv"
} | tee "$out/comparison.txt"
