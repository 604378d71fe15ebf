#!/usr/bin/env bash
# Trains the six shipped default models with the CPU preset on the twin recordings and
# copies them to static/models/. Resumable: rerun after an interruption and every run
# continues from its last checkpoint (runs/<model>/checkpoint.scrckpt, also in a fresh clone
# when a session committed it); shipped models without a run are skipped.
# Every model then passes `scr eval-model --require-stable` (10 minutes at rest, and back to
# rest after 5 s at each corner of the slider box) or gets the stability fine-tune of its
# dynamics (`scr stabilize`, seeded: the same input gives the same model) and must pass after
# it; a model that still cannot hold still is not shipped. Shipped models are
# checked too, and fine-tuned in place when they fail. (Not the ablations: see hold_still.)
# A freshly trained model that holds still then gets the long-horizon fine-tune of its
# dynamics (`scr stabilize --preset long-horizon`: 1 s rollouts; docs/training.md), must
# still pass the check, and is shipped as that (runs/<model>/long_horizon.scrmodel).
# Last, every model shipped from a run gets the on-policy fine-tune (docs/studies/on_policy.md): the shipped VON and Koopman + ABCD plan training targets (not the
# evaluation's) through the twin's controller, a bridge runs them, their commands are replayed
# after the training recording (studies/on_policy_study.sh --data-only runs/on_policy), and each
# model gets the long-horizon fine-tune on that (runs/<model>/on_policy.scrmodel), must hold
# still, and is shipped as that. The shipped six were made so.
# Usage: ./train_models.sh [MODEL...]   (default: all six)
#        ./train_models.sh --ablations    (the seven ablation VONs von_ablation1..7, into
#        static/models/ablations/, out of the page's default list; `scr evaluate ablation`)
set -euo pipefail
cd "$(dirname "$0")"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
cargo build --release --locked -p scr-cli -p scr-bridge   # the bridge: the on-policy stage
scr="$CARGO_TARGET_DIR/release/scr"
mkdir -p data
[ -f data/twin_smooth.npz ] || "$scr" record --kind smooth --minutes 15 --seed 1 --out data/twin_smooth.npz
[ -f data/twin_steps.npz ] || "$scr" record --kind steps --minutes 15 --seed 2 --out data/twin_steps.npz
shipped=static/models
ablations=0
if [ "${1:-}" = "--ablations" ]; then
  shift
  ablations=1
  models=(von_ablation1 von_ablation2 von_ablation3 von_ablation4 von_ablation5 von_ablation6 von_ablation7)
  shipped=static/models/ablations
else
  models=("$@")
  [ ${#models[@]} -gt 0 ] || models=(koopman mlp oscillator koopman_abcd mlp_abcd von)
fi
mkdir -p runs "$shipped"
# Makes model file $2 (named $1) hold still, in place; fails if it cannot. The ablation VONs
# are left as trained: the fine-tune would undo what some of them ablate (the rest loss, the
# multi-step loss), and they are not on the page.
hold_still() {
  local m=$1 file=$2 log="runs/$1/stability.txt"
  mkdir -p "runs/$m"
  [ "$ablations" = 1 ] && return 0
  if "$scr" eval-model --model "$file" --data data/twin_steps.npz --require-stable > "$log" 2>&1; then
    echo "$m: holds still"
    return 0
  fi
  echo "$m: does not hold still (runs/$m/stability.txt): stability fine-tune"
  "$scr" stabilize --model "$file" --data data/twin_smooth.npz --out "runs/$m/stable.scrmodel" --history "runs/$m/stabilize.csv"
  if ! "$scr" eval-model --model "runs/$m/stable.scrmodel" --data data/twin_steps.npz --require-stable \
      --out "runs/$m/stable.eval.csv" --stability-out "runs/$m" > "$log" 2>&1; then
    cat "$log"
    echo "$m: still does not hold still after the fine-tune: not shipped" >&2
    return 1
  fi
  # The model as trained stays beside it (the fine-tune's input, e.g. for the ablation's
  # like-for-like comparisons).
  cp "$file" "runs/$m/as_trained.scrmodel"
  mv "runs/$m/stable.scrmodel" "$file"
  [ "$(dirname "$file")" = "$shipped" ] && cp "runs/$m/stable.eval.csv" "$shipped/$m.eval.csv"
  echo "$m: fine-tuned, holds still"
}
# Fine-tunes run $1's model (which holds still) on 50-step rollouts into
# runs/$1/long_horizon.scrmodel (kept if there: seeded, a rerun gives the same bytes) and
# checks that it still holds still. Prediction over a plan's length is what the CPU budget's
# 10-step training leaves short (docs/training.md, "Long-horizon fine-tune").
long_horizon() {
  local m=$1 run="runs/$1"
  [ "$ablations" = 1 ] && return 0
  if [ ! -f "$run/long_horizon.scrmodel" ]; then
    "$scr" stabilize --model "$run/model.scrmodel" --data data/twin_smooth.npz --preset long-horizon \
      --out "$run/long_horizon.scrmodel" --history "$run/long_horizon.csv"
  fi
  if ! "$scr" eval-model --model "$run/long_horizon.scrmodel" --data data/twin_steps.npz --require-stable \
      --out "$run/long_horizon.eval.csv" --stability-out "$run/long_horizon" > "$run/stability.txt" 2>&1; then
    cat "$run/stability.txt"
    echo "$m: does not hold still after the long-horizon fine-tune: not shipped" >&2
    return 1
  fi
  echo "$m: long-horizon fine-tune done, holds still"
}
failed=()
for m in "${models[@]}"; do
  run="runs/$m"
  if [ -f "$shipped/$m.scrmodel" ] && [ ! -f "$run/checkpoint.scrckpt" ]; then
    echo "$m: shipped in $shipped (delete $shipped/$m.scrmodel to retrain)"
    hold_still "$m" "$shipped/$m.scrmodel" || failed+=("$m")
    continue
  fi
  if [ ! -f "$run/model.scrmodel" ]; then
    resume=()
    [ -f "$run/checkpoint.scrckpt" ] && resume=(--resume)
    "$scr" train --preset "$m@cpu" --data data/twin_smooth.npz --val data/twin_steps.npz --out "$run" "${resume[@]}"
  fi
  if ! hold_still "$m" "$run/model.scrmodel"; then
    failed+=("$m")
    continue
  fi
  if [ "$ablations" = 1 ]; then
    cp "$run/model.scrmodel" "$shipped/$m.scrmodel"
    if [ -f "$run/stable.eval.csv" ]; then cp "$run/stable.eval.csv" "$shipped/$m.eval.csv"; else cp "$run/eval.csv" "$shipped/$m.eval.csv"; fi
  else
    long_horizon "$m" || { failed+=("$m"); continue; }
    cp "$run/long_horizon.scrmodel" "$shipped/$m.scrmodel"
    cp "$run/long_horizon.eval.csv" "$shipped/$m.eval.csv"
  fi
  cp "$run/loss.png" "$shipped/$m.loss.png"
done
if [ ${#failed[@]} -gt 0 ]; then
  echo "not holding still, not shipped: ${failed[*]}" >&2
  exit 1
fi
# The on-policy stage, for the models shipped from a run that do not have it yet (after the loop:
# the runs are the plans of the VON and Koopman + ABCD as now shipped).
[ "$ablations" = 1 ] && exit 0
pending=()
for m in "${models[@]}"; do
  [ -f "runs/$m/long_horizon.scrmodel" ] && [ ! -f "runs/$m/on_policy.scrmodel" ] && pending+=("$m")
done
[ ${#pending[@]} -gt 0 ] || exit 0
BIN="$CARGO_TARGET_DIR/release" studies/on_policy_study.sh --data-only runs/on_policy
for m in "${pending[@]}"; do
  run="runs/$m"
  "$scr" stabilize --model "$run/long_horizon.scrmodel" --data runs/on_policy/train.npz --preset long-horizon \
    --out "$run/on_policy.tmp.scrmodel" --history "$run/on_policy.csv"
  if ! "$scr" eval-model --model "$run/on_policy.tmp.scrmodel" --data data/twin_steps.npz --require-stable \
      --out "$run/on_policy.eval.csv" --stability-out "$run/on_policy" > "$run/stability.txt" 2>&1; then
    cat "$run/stability.txt"
    echo "$m: does not hold still after the on-policy fine-tune: shipped without it" >&2
    continue
  fi
  mv "$run/on_policy.tmp.scrmodel" "$run/on_policy.scrmodel"
  cp "$run/on_policy.scrmodel" "$shipped/$m.scrmodel"
  cp "$run/on_policy.eval.csv" "$shipped/$m.eval.csv"
  echo "$m: on-policy fine-tune done, holds still, shipped"
done
