#!/usr/bin/env bash
# Trains the six shipped default models with the CPU preset on the twin recordings and
# copies them to static/models/. Resumable: rerun after an interruption and every run
# continues from its last checkpoint (runs/<model>/checkpoint.scrckpt, also in a fresh clone
# when a session committed it); shipped models without a run are skipped.
# Usage: ./train_models.sh [MODEL...]   (default: all six)
#        ./train_models.sh --ablations    (the seven ablation VONs von_ablation1..7, into
#        static/models/ablations/, out of the page's default list; `scr evaluate ablation`)
set -euo pipefail
cd "$(dirname "$0")"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
cargo build --release --locked -p scr-cli
scr="$CARGO_TARGET_DIR/release/scr"
mkdir -p data
[ -f data/twin_smooth.npz ] || "$scr" record --kind smooth --minutes 15 --seed 1 --out data/twin_smooth.npz
[ -f data/twin_steps.npz ] || "$scr" record --kind steps --minutes 15 --seed 2 --out data/twin_steps.npz
shipped=static/models
if [ "${1:-}" = "--ablations" ]; then
  shift
  models=(von_ablation1 von_ablation2 von_ablation3 von_ablation4 von_ablation5 von_ablation6 von_ablation7)
  shipped=static/models/ablations
else
  models=("$@")
  [ ${#models[@]} -gt 0 ] || models=(koopman mlp oscillator koopman_abcd mlp_abcd von)
fi
mkdir -p runs "$shipped"
for m in "${models[@]}"; do
  run="runs/$m"
  if [ -f "$shipped/$m.scrmodel" ] && [ ! -f "$run/checkpoint.scrckpt" ]; then
    echo "$m: shipped in $shipped (delete $shipped/$m.scrmodel to retrain)"
    continue
  fi
  if [ ! -f "$run/model.scrmodel" ]; then
    resume=()
    [ -f "$run/checkpoint.scrckpt" ] && resume=(--resume)
    "$scr" train --preset "$m@cpu" --data data/twin_smooth.npz --val data/twin_steps.npz --out "$run" "${resume[@]}"
  fi
  cp "$run/model.scrmodel" "$shipped/$m.scrmodel"
  cp "$run/eval.csv" "$shipped/$m.eval.csv"
  cp "$run/loss.png" "$shipped/$m.loss.png"
done
