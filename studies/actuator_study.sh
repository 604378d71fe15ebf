#!/usr/bin/env bash
# Actuator-aware planning measured on the twin. Identifies the twin's
# pressure controller from one step recording (and a slower variant's from its own), then
# runs the control evaluation of the six shipped models with and without `--actuator`, on the
# default twin and on the slow-controller variant, and prints per type and model the image
# MSE without / with and their ratio. Results (cells, CSVs, figures, report.md) go to
# report/actuator/<twin>_<plain|aware>/; a rerun resumes from them.
# Usage: studies/actuator_study.sh
# Runtime: about 15 min on 2 cores (four control evaluations of the six models).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
# SCR=path/to/scr uses that binary instead of building one.
[ -n "${SCR:-}" ] || cargo build --release --locked -p scr-cli
scr="${SCR:-$CARGO_TARGET_DIR/release/scr}"
out=report/actuator
mkdir -p data "$out"
[ -f data/twin_steps.npz ] || "$scr" record --kind steps --minutes 15 --seed 2 --out data/twin_steps.npz
[ -f data/twin_steps_slow.npz ] || "$scr" record --kind steps --minutes 5 --seed 5 \
  --twin-config static/twin/slow_controller.toml --out data/twin_steps_slow.npz
"$scr" identify-actuator --recording data/twin_steps.npz --out "$out/twin.json"
"$scr" identify-actuator --recording data/twin_steps_slow.npz --out "$out/slow_controller.json"
for twin in twin slow_controller; do
  cfg=(); [ "$twin" = twin ] || cfg=(--twin-config "static/twin/$twin.toml")
  "$scr" evaluate control --models static/models --out "$out/${twin}_plain" "${cfg[@]}"
  "$scr" evaluate control --models static/models --out "$out/${twin}_aware" "${cfg[@]}" --actuator "$out/$twin.json"
done
compare() {  # mean image MSE per (kind, model), plain vs aware
  awk -F, 'FNR == 1 { f++ } FNR > 1 && $4 == "ok" { k = $2 "," $1; s[f, k] += $5; n[f, k]++; keys[k] = 1 }
    END { printf "%-22s %-13s %11s %11s %7s\n", "type", "model", "plain", "aware", "ratio";
          for (k in keys) { split(k, a, ","); p = s[1, k] / n[1, k]; w = s[2, k] / n[2, k];
            printf "%-22s %-13s %11.3e %11.3e %7.2f\n", a[1], a[2], p, w, w / p } }' "$1" "$2" | sort
}
for twin in twin slow_controller; do
  echo "== $twin: image MSE without / with the identified actuator model"
  compare "$out/${twin}_plain/control.csv" "$out/${twin}_aware/control.csv" | tee "$out/${twin}_comparison.txt"
done
