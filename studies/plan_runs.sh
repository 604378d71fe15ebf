# Shared by the studies that record the planner's own runs on a bridge (sourced):
# studies/on_policy_study.sh, studies/on_policy_round2_study.sh, studies/speed_study.sh.

# design_training_targets SCR WORK SEED COUNT MODEL: the evaluation's dynamic specs (dynamic
# fast and normal) with another seed and count, never the evaluation's own targets, designed
# by MODEL into WORK/<type>.json (kept where there: seeded, a rerun gives the same).
design_training_targets() {
  local scr=$1 work=$2 seed=$3 count=$4 model=$5 t
  for t in dynamic_fast dynamic_normal; do
    [ -f "$work/$t.json" ] && continue
    sed -e "s/^seed = .*/seed = $seed/" -e "s/^count = .*/count = $count/" "static/targets/$t.toml" > "$work/$t.toml"
    "$scr" design --spec "$work/$t.toml" --model "$model" --out "$work/$t.json"
  done
}

# record_runs SCR BRIDGE DIR TARGETS [BRIDGE_FLAG...] -- EVALUATE_FLAG...: the plans of
# `scr evaluate control EVALUATE_FLAG...` on TARGETS/dynamic_{fast,normal}.json, run on a
# scr-bridge twin rig (with BRIDGE_FLAG..., e.g. --twin-config) that records every run into
# DIR/recordings; the evaluation's cells in DIR/runs, its log in DIR/bridge.log. Done once
# (DIR/runs.done; delete it to run again).
record_runs() {
  local scr=$1 bridge=$2 dir=$3 targets=$4 port pid
  shift 4
  local flags=()
  while [ $# -gt 0 ] && [ "$1" != -- ]; do flags+=("$1"); shift; done
  shift
  [ -f "$dir/runs.done" ] && return 0
  rm -rf "$dir/recordings" "$dir/runs"
  mkdir -p "$dir"
  port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
  "$bridge" --rig twin "${flags[@]}" --listen "127.0.0.1:$port" --token study-0123456789ab --static-dir static \
    --recordings-dir "$dir/recordings" 2> "$dir/bridge.log" &
  pid=$!
  trap "kill $pid 2>/dev/null || true" EXIT
  sleep 1
  "$scr" evaluate control "$@" --targets "$targets/dynamic_fast.json" "$targets/dynamic_normal.json" \
    --out "$dir/runs" --bridge "http://127.0.0.1:$port/?token=study-0123456789ab"
  kill $pid 2>/dev/null || true; wait $pid 2>/dev/null || true
  trap - EXIT
  touch "$dir/runs.done"
}
