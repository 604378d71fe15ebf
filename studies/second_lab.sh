#!/usr/bin/env bash
# The paper's evaluation on a second lab: the rig made from the authors' real-robot Koopman +
# ABCD (static/models/real/ral_koopman_abcd.scrmodel: RGB 32x32, 60 Hz; a learned model of a
# robot, not the robot; docs/model-rig.md). Stages, each resumable (rerun after any
# interruption):
#   data     15 min smooth (seed 1) and 15 min steps (seed 2) recorded on the model rig (~1 min)
#   targets  the six target sets of static/targets/*.toml designed on the plant model and the
#            steps recording's static set (~1 min)
#   train    the six models with the @cpu presets on the smooth recording, validated on the
#            steps one (`scr train --resume`; about 2.5 h on 2 cores for all six), as trained:
#            no stability, long-horizon or on-policy fine-tune
#   evaluate `scr evaluate control` of the six on the model rig (cells cached: a rerun resumes)
# Outputs: runs/second_lab/ (data, targets, runs, checkpoints; local), report/second_lab/
# (control.csv and report.md kept in git; figures and cells local).
# Usage: [STAGES="data targets train evaluate"] studies/second_lab.sh [MODEL...]
# Runtime: about 1.5 h on 2 cores, most of it training the six (80 min; resumable).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
[ -n "${SCR:-}" ] || cargo build --release --locked -p scr-cli
scr="${SCR:-$CARGO_TARGET_DIR/release/scr}"
plant=static/models/real/ral_koopman_abcd.scrmodel
work=runs/second_lab
out=report/second_lab
stages=" ${STAGES:-data targets train evaluate} "
models=("$@"); [ ${#models[@]} -gt 0 ] || models=(koopman mlp oscillator koopman_abcd mlp_abcd von)
mkdir -p "$work/data" "$work/targets" "$work/models"

if [[ $stages == *" data "* ]]; then
  [ -f "$work/data/smooth.npz" ] || "$scr" record --kind smooth --minutes 15 --seed 1 --rig "model:$plant" --out "$work/data/smooth.npz"
  [ -f "$work/data/steps.npz" ] || "$scr" record --kind steps --minutes 15 --seed 2 --rig "model:$plant" --out "$work/data/steps.npz"
fi

if [[ $stages == *" targets "* ]]; then
  for spec in static/targets/*.toml; do
    name=$(basename "$spec" .toml)
    [ -f "$work/targets/$name.json" ] || "$scr" design --spec "$spec" --model "$plant" --recording "$work/data/steps.npz" --out "$work/targets/$name.json"
  done
fi

if [[ $stages == *" train "* ]]; then
  for m in "${models[@]}"; do
    run="$work/$m"
    [ -f "$run/model.scrmodel" ] && { echo "$m: trained"; continue; }
    resume=(); [ -f "$run/checkpoint.scrckpt" ] && resume=(--resume)
    "$scr" train --preset "$m" --data "$work/data/smooth.npz" --val "$work/data/steps.npz" --out "$run" "${resume[@]}"
  done
fi

if [[ $stages == *" evaluate "* ]]; then
  for m in "${models[@]}"; do
    [ -f "$work/$m/model.scrmodel" ] && cp "$work/$m/model.scrmodel" "$work/models/$m.scrmodel"
  done
  "$scr" evaluate control --models "$work/models" --targets "$work/targets" --recording "$work/data/steps.npz" \
    --rig "model:$plant" --out "$out"
fi
