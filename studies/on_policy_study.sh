#!/usr/bin/env bash
# Does a model control better through the pressure controller when it is fine-tuned on the
# motions such plans make? (Plans through the controller score worse on dynamic-fast
# targets for the VON and Koopman + ABCD, while the model predicts them well; the plans go
# where the training recording did not.) The classic remedy of model-based control (data
# aggregation, "DAgger"): record the planner's own runs on the robot, add them to the data.
#
#  1. Training targets, never the evaluation's: `scr design` with the evaluation's dynamic
#     specs but another seed (9001) and 16 trajectories each, made by the plain Koopman of
#     commit 54cfd5a (git show; needs the repository's history; the evaluation's sets were
#     made by its predecessor as trained, commit 3b42f71).
#  2. The VON and Koopman + ABCD plan each through the twin's identified controller
#     (report/actuator/twin.json) and run it on a scr-bridge twin rig, which records every
#     run (bridge recordings, the authors' npz layout with commanded pressures): 64 runs, ~4 min.
#  3. One command sequence (studies/replay_runs.py, numpy, bench venv): the training recording's
#     first 80 %, then every run's commands twice in shuffled order, each followed by 1.5 s at
#     rest, then an unused rest tail so that the fine-tune's first 80 % holds both; replayed on
#     the twin (`scr record --kind replay`): one continuous recording, no jumps between runs.
#  4. The long-horizon fine-tune of each shipped model on it (`scr stabilize --preset
#     long-horizon`; VON ~13 min, Koopman + ABCD ~4 min), checked with `--require-stable`.
#  5. The control evaluation plain and through the controller, default and slow-controller
#     twins, against the shipped models (report/actuator/) and against a control fine-tune of
#     the same length on the training recording alone (report/on_policy/control/models/),
#     so that the data, not the extra steps, is what is measured.
# Everything goes to report/on_policy/: <which>/models/<model>.scrmodel (which: on_policy,
# control), their logs, histories and eval CSVs, <which>/<planner>/ evaluation folders,
# summary.md (committed; a rerun skips what exists); work/ is rebuilt (not committed).
# Usage: studies/on_policy_study.sh
#        studies/on_policy_study.sh --data-only WORK   (steps 1-3 into WORK, with the shipped VON's
#        and Koopman + ABCD's plans: WORK/train.npz; train_models.sh's on-policy stage)
#        BIN=DIR studies/on_policy_study.sh ...   (the binaries in DIR, nothing built)
# Runtime: about 40 min on 2 cores for the VON and Koopman + ABCD (the bridge runs ~4 min, the fine-tunes ~17 min, the evaluations).
set -euo pipefail
cd "$(dirname "$0")/.."
out=report/on_policy
work="$out/work"   # targets, recordings and the replayed recording (not committed: rebuilt)
data_only=0
case "${1:-}" in
  "") ;;
  --data-only)
    [ -n "${2:-}" ] || { echo "usage: studies/on_policy_study.sh --data-only WORK" >&2; exit 2; }
    data_only=1
    work=$2 ;;
  *) echo "error: unknown argument \`$1\` (usage: studies/on_policy_study.sh [--data-only WORK])" >&2; exit 2 ;;
esac
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
# BIN=dir uses the scr and scr-bridge there instead of building them (train_models.sh passes
# its own, so the two scripts never build burn in two feature sets).
[ -n "${BIN:-}" ] || cargo build --release --locked -p scr-cli -p scr-bridge
bin="${BIN:-$CARGO_TARGET_DIR/release}"
scr="$bin/scr"
mkdir -p "$work"
[ "$data_only" = 1 ] || mkdir -p "$out"
py=.venv-bench/bin/python
[ -x "$py" ] || { python3 -m venv .venv-bench && .venv-bench/bin/pip install -q numpy; }
models=(von koopman_abcd)   # whose plans make the runs, and who get the control fine-tune
# The on-policy fine-tune for all six (the runs are the VON's and Koopman + ABCD's plans; for
# the other four they are plans through the controller made by other models): what shipping it
# would take, like for like.
all=(koopman mlp oscillator koopman_abcd mlp_abcd von)
tuned() { if [ "$1" = on_policy ]; then echo "${all[@]}"; else echo "${models[@]}"; fi; }
# 1. Training targets.
[ -f "$work/koopman_54cfd5a.scrmodel" ] || git show 54cfd5a:static/models/koopman.scrmodel > "$work/koopman_54cfd5a.scrmodel"
source studies/plan_runs.sh  # design_training_targets, record_runs
design_training_targets "$scr" "$work" 9001 16 "$work/koopman_54cfd5a.scrmodel"
# 2. The planner's own runs through the controller, recorded by a bridge.
record_runs "$scr" "$bin/scr-bridge" "$work" "$work" -- \
  --models static/models/von.scrmodel static/models/koopman_abcd.scrmodel --actuator report/actuator/twin.json
# 3. One continuous recording: the training data, then the runs' commands, replayed on the twin.
if [ ! -f "$work/train.npz" ]; then
  $py studies/replay_runs.py data/twin_smooth.npz "$work/commands.npz" "$work/recordings"
  "$scr" record --kind replay --from "$work/commands.npz" --seed 11 --out "$work/train.npz"
fi
[ "$data_only" = 1 ] && exit 0
# 4. The fine-tunes (on-policy and the control), two at a time.
for which in on_policy control; do
  mkdir -p "$out/$which/models"
  for m in $(tuned $which); do
    f="$out/$which/models/$m.scrmodel"
    [ -f "$f" ] && continue
    data="$work/train.npz"; [ "$which" = on_policy ] || data=data/twin_smooth.npz
    while [ "$(jobs -rp | wc -l)" -ge 2 ]; do wait -n; done
    "$scr" stabilize --model "static/models/$m.scrmodel" --data "$data" --preset long-horizon \
      --out "$f" --history "$out/$which/models/$m.history.csv" > "$out/$which/models/$m.log" 2>&1 &
  done
done
wait
for which in on_policy control; do
  for m in $(tuned $which); do
    f="$out/$which/models/$m.scrmodel"
    [ -f "$f" ] || { cat "$out/$which/models/$m.log"; echo "$m ($which): the fine-tune failed" >&2; exit 1; }
    [ -f "$out/$which/models/$m.eval.csv" ] || "$scr" eval-model --model "$f" --data data/twin_steps.npz \
      --require-stable --out "$out/$which/models/$m.eval.csv" > /dev/null
  done
done
# 5. The control evaluation (one folder per fine-tune, twin and planner; cells resume).
for which in on_policy control; do
  files=(); for m in $(tuned $which); do files+=("$out/$which/models/$m.scrmodel"); done
  "$scr" evaluate control --models "${files[@]}" --out "$out/$which/plain"
  "$scr" evaluate control --models "${files[@]}" --out "$out/$which/aware" --actuator report/actuator/twin.json
  "$scr" evaluate control --models "${files[@]}" --out "$out/$which/slow_plain" --twin-config static/twin/slow_controller.toml
  "$scr" evaluate control --models "${files[@]}" --out "$out/$which/slow_aware" --twin-config static/twin/slow_controller.toml \
    --actuator report/actuator/slow_controller.json
done
# The table: mean image MSE per type, shipped / control / on-policy, plain and through the controller.
# "Shipped" is report/actuator/: since the on-policy models were shipped it holds them; the
# committed summary.md was made before, with the models of commit 74a2928.
$py - "$out" <<'EOF' | tee "$out/summary.md"
import csv, collections, sys
out = sys.argv[1]
types = ['setpoint_normal', 'setpoint_extrapolated', 'dynamic_normal', 'dynamic_fast', 'upswing', 'long']
def means(path, model):
    d = collections.defaultdict(list)
    for r in csv.DictReader(open(path)):
        if r['status'] == 'ok' and r['model'] == model:
            d[r['kind']].append(float(r['image_mse']))
    m = {k: sum(v) / len(v) for k, v in d.items()}
    m['all'] = sum(x for v in d.values() for x in v) / sum(len(v) for v in d.values())
    return m
print('Mean image MSE over the 31 evaluation trajectories (x1e-3); "aware": planned through the identified controller.\n')
print('| twin | model | fine-tune | planner | ' + ' | '.join(types) + ' | all |')
print('|' + '---|' * (len(types) + 5))
for twin, tag in [('default', 'twin'), ('slow controller', 'slow_controller')]:
    for model in ['von', 'koopman_abcd']:
        for planner in ['plain', 'aware']:
            rows = [('shipped', f'report/actuator/{tag}_{planner}/control.csv')]
            sub = planner if tag == 'twin' else 'slow_' + planner
            rows += [(w, f'{out}/{w}/{sub}/control.csv') for w in ['control', 'on_policy']]
            for name, path in rows:
                m = means(path, model)
                print(f'| {twin} | {model} | {name} | {planner} | ' + ' | '.join(f'{1e3 * m[t]:.2f}' for t in types + ['all']) + ' |')
print('\nAll six, shipped -> on-policy (x1e-3; excluding upswing is the paper\'s second column):\n')
print('| twin | planner | model | all | excluding upswing | dynamic fast | long | upswing |')
print('|---|---|---|---|---|---|---|---|')
for twin, tag in [('default', 'twin'), ('slow controller', 'slow_controller')]:
    for planner in ['plain', 'aware']:
        sub = planner if tag == 'twin' else 'slow_' + planner
        for model in ['koopman', 'koopman_abcd', 'mlp', 'mlp_abcd', 'oscillator', 'von']:
            a = means(f'report/actuator/{tag}_{planner}/control.csv', model)
            b = means(f'{out}/on_policy/{sub}/control.csv', model)
            def ex(m):
                # The mean over every trajectory but the upswing's (n = 9, 6, 5, 3, 5).
                n = {'setpoint_normal': 9, 'setpoint_extrapolated': 6, 'dynamic_normal': 5, 'dynamic_fast': 3, 'long': 5}
                return sum(m[k] * v for k, v in n.items()) / sum(n.values())
            cells = [(a['all'], b['all']), (ex(a), ex(b))] + [(a[k], b[k]) for k in ['dynamic_fast', 'long', 'upswing']]
            print(f'| {twin} | {planner} | {model} | ' + ' | '.join(f'{1e3 * x:.2f} -> {1e3 * y:.2f}' for x, y in cells) + ' |')
EOF
