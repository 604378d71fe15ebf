#!/usr/bin/env bash
# Closed-loop re-planning from the camera, measured on the twin. For the VON
# and Koopman+ABCD on the default twin and three variants (a tip payload, 20 % softer, a
# controller twice as slow): the control evaluation open loop, closed loop
# (`--closed-loop`, the tracker's defaults or TRACKER=file.toml; it learns the rig's pressure
# controller from a 10 s excitation and then from its runs), the closed loop from the camera
# alone (`--camera-only`), actuator-aware open loop (the variant's controller identified from
# the twin, `--actuator`) and closed loop through that controller (`--closed-loop --actuator`:
# planned and re-planned through it). Cells, CSVs and report.md (with the closed-against-open
# table) go to report/closed_loop/<variant>/, .../<variant>_camera/ and .../<variant>_aware/; a
# rerun resumes. STAGES picks what runs (default "open closed camera aware"); the summary
# reads the CSVs, run now or before. Prints the mean image MSE per model of each.
# Usage: [STAGES=...] studies/closed_loop_study.sh [VARIANT...]   (default: default payload softer slow_controller stiffer_weaker;
# the report's summary names all eight: add light_payload_softer payload_stiffer_damped worn)
# Runtime: about 25 min on 2 cores for the eight twins (3 min a twin).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
[ -n "${SCR:-}" ] || cargo build --release --locked -p scr-cli
scr="${SCR:-$CARGO_TARGET_DIR/release/scr}"
out=report/closed_loop
mkdir -p "$out"
variants=("$@"); [ ${#variants[@]} -gt 0 ] || variants=(default payload softer slow_controller stiffer_weaker)
models=(static/models/von.scrmodel static/models/koopman_abcd.scrmodel)
tracker=(); [ -z "${TRACKER:-}" ] || tracker=(--tracker "$TRACKER")
stages=" ${STAGES:-open closed camera aware} "
for v in "${variants[@]}"; do
  cfg=(); [ "$v" = default ] || cfg=(--twin-config "static/twin/$v.toml")
  echo "== $v"
  [[ $stages != *" open "* ]] || "$scr" evaluate control --models "${models[@]}" --out "$out/$v" "${cfg[@]}"
  [[ $stages != *" closed "* ]] || "$scr" evaluate control --models "${models[@]}" --out "$out/$v" "${cfg[@]}" --closed-loop "${tracker[@]}"
  [[ $stages != *" camera "* ]] || "$scr" evaluate control --models "${models[@]}" --out "$out/${v}_camera" "${cfg[@]}" --closed-loop --camera-only "${tracker[@]}"
  if [[ $stages == *" aware "* ]]; then
    "$scr" identify-actuator --twin "${cfg[@]}" --out "$out/$v.actuator.json"
    "$scr" evaluate control --models "${models[@]}" --out "$out/${v}_aware" "${cfg[@]}" --actuator "$out/$v.actuator.json"
    "$scr" evaluate control --models "${models[@]}" --out "$out/${v}_aware" "${cfg[@]}" --actuator "$out/$v.actuator.json" --closed-loop "${tracker[@]}"
  fi
done
mean() {  # mean image MSE per model of a control CSV
  awk -F, 'FNR > 1 && $4 == "ok" { s[$1] += $5; n[$1]++ } END { for (m in s) printf "%s %.3e\n", m, s[m] / n[m] }' "$1" | sort
}
{
  echo "| twin | model | open loop | closed loop | closed / open | camera-only closed loop | camera / open | actuator-aware open loop | aware / open | aware closed loop | aware closed / open |"
  echo "|---|---|---|---|---|---|---|---|---|---|---|"
  for v in "${variants[@]}"; do
    join <(mean "$out/$v/control.csv") <(mean "$out/$v/control_closed.csv") | join - <(mean "$out/${v}_camera/control_closed.csv") |
      join - <(mean "$out/${v}_aware/control.csv") | join - <(mean "$out/${v}_aware/control_closed.csv") |
      awk -v v="$v" '{ printf "| %s | %s | %s | %s | %.3f | %s | %.2f | %s | %.2f | %s | %.3f |\n", v, $1, $2, $3, $3 / $2, $4, $4 / $2, $5, $5 / $2, $6, $6 / $2 }'
  done
} | tee "$out/summary.md"
