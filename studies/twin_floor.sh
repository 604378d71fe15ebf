#!/usr/bin/env bash
# How low the control score can go on each twin at all (cli/examples/twin_floor.rs): every
# trajectory of the six target sets, planned and closed-loop tracked through the twin's
# identified pressure controller (report/closed_loop/<twin>.actuator.json, identified if
# missing), then the best command sequence a search on the twin itself finds from the better
# of the two runs (cross-entropy method, ITERATIONS generations of 32 runs). An upper bound of the floor: where it is below half the open-loop
# score a controller could halve it; where it is above, halving is at least that hard.
# Writes report/twin_floor/floor.csv (appended: delete it to start over; finished
# (model, twin) pairs are skipped) and summary.md (per twin and model, with the closed-loop
# study's numbers from report/closed_loop/ where they exist).
# Usage: ITERATIONS=20 studies/twin_floor.sh [VARIANT...]   (default: default payload softer slow_controller stiffer_weaker)
# Runtime: about 70 min on 2 cores for both models on the five twins.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
cargo build --release --locked -p scr-cli --example twin_floor --bin scr
probe="$CARGO_TARGET_DIR/release/examples/twin_floor"
out=report/twin_floor
mkdir -p "$out"
variants=("$@"); [ ${#variants[@]} -gt 0 ] || variants=(default payload softer slow_controller stiffer_weaker)
models=(${MODELS:-von koopman_abcd})
sets=(setpoint_normal setpoint_extrapolated dynamic_normal dynamic_fast upswing long)
for v in "${variants[@]}"; do
  cfg=""; [ "$v" = default ] || cfg="static/twin/$v.toml"
  for m in "${models[@]}"; do
    csv="$out/$v.csv"
    for s in "${sets[@]}"; do
      if [ -f "$csv" ] && grep -q "^$m,$s," "$csv"; then continue; fi
      echo "== $v $m $s"
      act=report/closed_loop/$v.actuator.json
      [ -f "$act" ] || "$CARGO_TARGET_DIR/release/scr" identify-actuator --twin ${cfg:+--twin-config "$cfg"} --out "$act"
      ACTUATOR="$act" FLOOR_CSV="$csv" "$probe" "static/models/$m.scrmodel" "static/targets/$s.json" "$cfg" "${ITERATIONS:-20}"
    done
  done
done
# The summary: per twin and model of the closed-loop study (report/closed_loop/), its open
# loop, closed loop and closed loop through the controller, against the best command sequence
# found for each trajectory (by any model's search: the floor belongs to the twin and the
# targets), means over all trajectories as that study's table, then per type.
source studies/tables.sh
best_of() {  # mean over trajectories (optionally of type $2) of the best found on twin $1
  awk -F, -v t="${2:-}" 't == "" || $2 == t { if (!($3 in b) || $5 < b[$3]) b[$3] = $5 } END { for (k in b) { s += b[k]; n++ } if (n) printf "%.3e", s / n }' "$out/$1.csv"
}
{
  echo "| twin | model | open loop | closed loop | aware closed loop | best found on the twin | closed / open | aware closed / open | best / open |"
  echo "|---|---|---|---|---|---|---|---|---|"
  for v in "${variants[@]}"; do
    [ -f "$out/$v.csv" ] || continue
    b=$(best_of "$v")
    for m in von koopman_abcd; do
      o=$(mean_of "report/closed_loop/$v/control.csv" "$m"); [ "$o" != - ] || continue
      c=$(mean_of "report/closed_loop/$v/control_closed.csv" "$m")
      ac=$(mean_of "report/closed_loop/${v}_aware/control_closed.csv" "$m")
      echo "| $v | $m | $o | $c | $ac | $b | $(ratio "$c" "$o") | $(ratio "$ac" "$o") | $(ratio "$b" "$o") |"
    done
  done
  echo
  echo "Per type, best found / open loop (means over the type's trajectories):"
  echo
  type_header "${sets[@]}"
  for v in "${variants[@]}"; do
    [ -f "$out/$v.csv" ] || continue
    for m in von koopman_abcd; do
      [ "$(mean_of "report/closed_loop/$v/control.csv" "$m")" != - ] || continue
      row="| $v | $m |"
      for s in "${sets[@]}"; do
        row="$row $(ratio "$(best_of "$v" "$s")" "$(mean_of "report/closed_loop/$v/control.csv" "$m" "$s")") |"
      done
      echo "$row"
    done
  done
} > "$out/summary.md"
cat "$out/summary.md"
