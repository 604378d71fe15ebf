#!/usr/bin/env bash
# The like-for-like study of README "Results": every shipped model gets the same stability
# fine-tune (`scr stabilize`, 1000 steps, seeded; a model already fine-tuned gets it once
# more only if its file says it has had none), then the open-loop control table on the twin.
# Writes report/all_fine_tuned/ (report.md, control.csv, figures); about 15 min on 2 cores.
# Usage: studies/fine_tune_all.sh [OUT]   (default report/all_fine_tuned)
# Runtime: about 15 min on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
cargo build --release --locked -p scr-cli
scr="$CARGO_TARGET_DIR/release/scr"
out="${1:-report/all_fine_tuned}"
mkdir -p data
[ -f data/twin_smooth.npz ] || "$scr" record --kind smooth --minutes 15 --seed 1 --out data/twin_smooth.npz
models=$(mktemp -d)
trap 'rm -rf "$models"' EXIT
for f in static/models/*.scrmodel; do
  m=$(basename "$f" .scrmodel)
  # Models already fine-tuned say so in their config (`trained.stabilized`; the file layout
  # is in core/src/model/file.rs: magic, version, config length, config JSON, record).
  if python3 - "$f" <<'PY'
import json, sys
raw = open(sys.argv[1], "rb").read()
n = int.from_bytes(raw[12:16], "little")
cfg = json.loads(raw[16:16 + n])
sys.exit(0 if (cfg.get("trained") or {}).get("stabilized", 0) > 0 else 1)
PY
  then
    cp "$f" "$models/$m.scrmodel"
  else
    "$scr" stabilize --model "$f" --data data/twin_smooth.npz --out "$models/$m.scrmodel"
  fi
done
rm -rf "$out/cells"
"$scr" evaluate control --models "$models" --out "$out"
rm -rf "$out/cells"
echo "report: $out/report.md"
