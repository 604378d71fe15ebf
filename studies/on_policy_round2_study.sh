#!/usr/bin/env bash
# The second round of data aggregation (actuator-aware planning). The first (studies/on_policy_study.sh) ran the
# plans through the controller of the models of commit 74a2928 at speed 1, fine-tuned every
# model on those runs and shipped them; the fitted speeds (studies/speed_study.sh) came after.
# The plans the page and `scr plan` now make are the shipped models' plans through the
# controller at their fitted speeds, and those go where the models have not been trained.
# This round records exactly those runs and fine-tunes on them, then measures the models as a
# lab would ship them: with speeds refitted on runs of their own plans.
#
#  1. Training targets, never the evaluation's: the dynamic specs with seed 9002 (round 1:
#     9001; the speed fit: 9001, 4 each), 16 trajectories each of dynamic normal and fast, by
#     the plain Koopman of commit 54cfd5a, as in round 1.
#  2. The shipped VON and Koopman + ABCD plan each through the twin's identified controller at
#     their fitted speeds (report/actuator/twin.json, report/speed/twin.json) and run it on a
#     scr-bridge twin rig, which records every run: 64 runs.
#  3. The training recording's first 80 % then the runs' commands (studies/replay_runs.py),
#     replayed on the twin as one recording.
#  4. The long-horizon fine-tune of the shipped VON and Koopman + ABCD on it, checked with
#     `--require-stable`: report/on_policy_round2/models/.
#  5. Their speeds refitted on runs of their own plans on both twins, and the evaluation with
#     them through the controller (studies/speed_study.sh with MODELS and OUT:
#     report/on_policy_round2/speed/), and the plain evaluation of the new models (no speeds,
#     the paper's planner; the issue's baseline) on both twins.
#  6. report/on_policy_round2/<twin>_summary.txt: the actuator-aware ratios (through the controller with the
#     speeds against plain, per type), the shipped models' beside the new ones'.
# A rerun skips what exists; work/ is rebuilt (not committed).
# Usage: studies/on_policy_round2_study.sh     BIN=DIR: the scr and scr-bridge in DIR, nothing built
# Runtime: about 51 min on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
out=report/on_policy_round2
work="$out/work"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
[ -n "${BIN:-}" ] || cargo build --release --locked -p scr-cli -p scr-bridge
bin="${BIN:-$CARGO_TARGET_DIR/release}"
scr="$bin/scr"
py=.venv-bench/bin/python
[ -x "$py" ] || { python3 -m venv .venv-bench && .venv-bench/bin/pip install -q numpy; }
mkdir -p data
[ -f data/twin_smooth.npz ] || "$scr" record --kind smooth --minutes 15 --seed 1 --out data/twin_smooth.npz
[ -f data/twin_steps.npz ] || "$scr" record --kind steps --minutes 15 --seed 2 --out data/twin_steps.npz
mkdir -p "$work" "$out/models"
models=(von koopman_abcd)
# 1. Training targets.
[ -f "$work/koopman_54cfd5a.scrmodel" ] || git show 54cfd5a:static/models/koopman.scrmodel > "$work/koopman_54cfd5a.scrmodel"
source studies/plan_runs.sh  # design_training_targets, record_runs
design_training_targets "$scr" "$work" 9002 16 "$work/koopman_54cfd5a.scrmodel"
# 2. The shipped models' plans through the controller at their speeds, recorded by a bridge.
record_runs "$scr" "$bin/scr-bridge" "$work" "$work" -- \
  --models static/models/von.scrmodel static/models/koopman_abcd.scrmodel --actuator report/actuator/twin.json \
  --model-speeds report/speed/twin.json
# 3. One continuous recording: the training data, then the runs' commands, replayed on the twin.
if [ ! -f "$work/train.npz" ]; then
  $py studies/replay_runs.py data/twin_smooth.npz "$work/commands.npz" "$work/recordings"
  "$scr" record --kind replay --from "$work/commands.npz" --seed 12 --out "$work/train.npz"
fi
# 4. The fine-tunes, both at once (one per core).
for m in "${models[@]}"; do
  f="$out/models/$m.scrmodel"
  [ -f "$f" ] && continue
  "$scr" stabilize --model "static/models/$m.scrmodel" --data "$work/train.npz" --preset long-horizon \
    --out "$f" --history "$out/models/$m.history.csv" > "$out/models/$m.log" 2>&1 &
done
wait
for m in "${models[@]}"; do
  f="$out/models/$m.scrmodel"
  [ -f "$f" ] || { cat "$out/models/$m.log"; echo "$m: the fine-tune failed" >&2; exit 1; }
  [ -f "$out/models/$m.eval.csv" ] || "$scr" eval-model --model "$f" --data data/twin_steps.npz \
    --require-stable --out "$out/models/$m.eval.csv" > /dev/null
done
# 5. Speeds refitted on the new models' own runs and planned with; the plain baseline.
MODELS="$out/models" OUT="$out/speed" SCR="$scr" BRIDGE="$bin/scr-bridge" studies/speed_study.sh
"$scr" evaluate control --models "$out/models" --out "$out/twin_plain"
"$scr" evaluate control --models "$out/models" --out "$out/slow_controller_plain" --twin-config static/twin/slow_controller.toml
# 6. The actuator-aware ratios, shipped and round 2.
source studies/tables.sh  # compare
for twin in twin slow_controller; do
  {
    echo "== $twin, shipped: image MSE per type, plain / through the controller with the speeds; the second against the first"
    compare "report/actuator/${twin}_plain/control.csv" "report/speed/${twin}_aware/control.csv" | grep -E ' (von|koopman_abcd) '
    echo "== $twin, round 2: image MSE per type, plain / through the controller with its speeds / shipped plain; each against the first"
    compare "$out/${twin}_plain/control.csv" "$out/speed/${twin}_aware/control.csv" \
      "report/actuator/${twin}_plain/control.csv" | grep -E ' (von|koopman_abcd) '
  } | tee "$out/${twin}_summary.txt"
done
