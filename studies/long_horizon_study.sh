#!/usr/bin/env bash
# Does a model that predicts better over long horizons control better? The six shipped models
# get the long-horizon fine-tune of their dynamics (`scr stabilize --preset long-horizon`: 1500
# steps of 50-step latent rollouts of the training recording; VON and oscillator about 13 min,
# the others 3-4 min, each on one core, two at a time; seeded, so a rerun gives the same model)
# into report/long_horizon/models/<model>.scrmodel (committed; kept if there). Each is checked
# (`scr eval-model`: multi-step image MSE on the step recording, the ten-minute hold); all six
# run the open-loop control table on the default twin (report/long_horizon/all/, against
# report/control.csv), and the VON and Koopman+ABCD the closed-loop study's four evaluations
# (open loop, closed loop, through the twin's identified controller, both) on the five twins,
# into report/long_horizon/<twin>{,_aware}/ (a rerun resumes). summary.md sets each against the
# shipped models' numbers. Today the shipped models *are* these fine-tuned ones: the
# committed summary.md compares with the models before (commit 54cfd5a); a rerun now compares
# the fine-tuned models with themselves (to study another fine-tune, point it at their inputs).
# Usage: studies/long_horizon_study.sh [VARIANT...]   (default: default payload softer slow_controller stiffer_weaker)
# Runtime: about 40 min on 2 cores (the fine-tunes, then the evaluations).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
[ -n "${SCR:-}" ] || cargo build --release --locked -p scr-cli
scr="${SCR:-$CARGO_TARGET_DIR/release/scr}"
out=report/long_horizon
runs=report/long_horizon/models
mkdir -p "$out" "$runs"
variants=("$@"); [ ${#variants[@]} -gt 0 ] || variants=(default payload softer slow_controller stiffer_weaker)
models=(von koopman_abcd)
all=(koopman mlp oscillator koopman_abcd mlp_abcd von)
# Every shipped model is fine-tuned (the six-model table below); two at a time, each on one core.
for m in "${all[@]}"; do
  [ -f "$runs/$m.scrmodel" ] && continue
  while [ "$(jobs -rp | wc -l)" -ge 2 ]; do wait -n; done
  "$scr" stabilize --model "static/models/$m.scrmodel" --data data/twin_smooth.npz --preset long-horizon \
    --out "$runs/$m.scrmodel" --history "$runs/$m.history.csv" > "$runs/$m.log" 2>&1 &
done
wait
for m in "${all[@]}"; do
  [ -f "$runs/$m.scrmodel" ] || { cat "$runs/$m.log"; echo "$m: the fine-tune failed" >&2; exit 1; }
  for which in shipped fine_tuned; do
    f="static/models/$m.scrmodel"; [ "$which" = shipped ] || f="$runs/$m.scrmodel"
    [ -f "$out/$m.$which.eval.csv" ] || "$scr" eval-model --model "$f" --data data/twin_steps.npz --out "$out/$m.$which.eval.csv" > /dev/null
  done
done
# The six on the default twin, open loop (the evaluation report's table: report/control.csv).
"$scr" evaluate control --models "$runs" --out "$out/all"
files=("$runs/von.scrmodel" "$runs/koopman_abcd.scrmodel")
for v in "${variants[@]}"; do
  cfg=(); [ "$v" = default ] || cfg=(--twin-config "static/twin/$v.toml")
  act=report/closed_loop/$v.actuator.json
  [ -f "$act" ] || "$scr" identify-actuator --twin "${cfg[@]}" --out "$act"
  echo "== $v"
  "$scr" evaluate control --models "${files[@]}" --out "$out/$v" "${cfg[@]}"
  "$scr" evaluate control --models "${files[@]}" --out "$out/$v" "${cfg[@]}" --closed-loop
  "$scr" evaluate control --models "${files[@]}" --out "$out/${v}_aware" "${cfg[@]}" --actuator "$act"
  "$scr" evaluate control --models "${files[@]}" --out "$out/${v}_aware" "${cfg[@]}" --actuator "$act" --closed-loop
done
source studies/tables.sh
col() { awk -F, -v c="$2" 'NR == 1 { for (i = 1; i <= NF; i++) if ($i == c) k = i } NR == 2 { printf "%.2e", $k }' "$1"; }
sets=(setpoint_normal setpoint_extrapolated dynamic_normal dynamic_fast upswing long)
{
  echo "Multi-step image MSE on the step recording (\`scr eval-model\`), shipped -> fine-tuned:"
  echo
  echo "| model | 0.5 s | 1 s | reconstruction |"
  echo "|---|---|---|---|"
  for m in "${all[@]}"; do
    s="$out/$m.shipped.eval.csv"; f="$out/$m.fine_tuned.eval.csv"
    echo "| $m | $(col "$s" mse_0.5s) -> $(col "$f" mse_0.5s) | $(col "$s" mse_1s) -> $(col "$f" mse_1s) | $(col "$s" reconstruction) -> $(col "$f" reconstruction) |"
  done
  echo
  echo "Open loop on the default twin, all six, shipped (report/control.csv) -> fine-tuned (all/control.csv):"
  echo
  type_header "all" "${sets[@]}" | sed 's/| twin | model |/| model |/; s/^|---|---|/|---|/'
  for m in "${all[@]}"; do
    row="| $m | $(mean_of report/control.csv "$m") -> $(mean_of "$out/all/control.csv" "$m") |"
    for s in "${sets[@]}"; do
      row="$row $(mean_of report/control.csv "$m" "$s") -> $(mean_of "$out/all/control.csv" "$m" "$s") |"
    done
    echo "$row"
  done
  echo
  echo "Control, mean image MSE over the 31 trajectories, shipped -> fine-tuned (shipped: report/closed_loop/):"
  echo
  echo "| twin | model | open loop | closed loop | through the controller | both |"
  echo "|---|---|---|---|---|---|"
  for v in "${variants[@]}"; do
    for m in "${models[@]}"; do
      row="| $v | $m |"
      for d in "$v/control.csv" "$v/control_closed.csv" "${v}_aware/control.csv" "${v}_aware/control_closed.csv"; do
        row="$row $(mean_of "report/closed_loop/$d" "$m") -> $(mean_of "$out/$d" "$m") |"
      done
      echo "$row"
    done
  done
  echo
  echo "Open loop per type, shipped -> fine-tuned:"
  echo
  type_header "${sets[@]}"
  for v in "${variants[@]}"; do
    for m in "${models[@]}"; do
      row="| $v | $m |"
      for s in "${sets[@]}"; do
        row="$row $(mean_of "report/closed_loop/$v/control.csv" "$m" "$s") -> $(mean_of "$out/$v/control.csv" "$m" "$s") |"
      done
      echo "$row"
    done
  done
} > "$out/summary.md"
cat "$out/summary.md"
