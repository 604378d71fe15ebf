#!/usr/bin/env bash
# GPU training checked against the CPU. Trains the same tiny models for a few steps on burn's
# CPU backend (flex) and on its wgpu backend, here on Debian's software Vulkan driver (mesa's
# lavapipe, so it runs on any machine) or on whatever GPU wgpu finds first, and compares the
# per-epoch training losses. PASS when every loss term of the first epoch agrees within
# REL_TOL (default 1e-3 relative) and the total of every epoch within TOTAL_TOL (default
# 1e-2). Why two: the backends sum in different orders, and AdamW carries the difference on;
# small terms (the VON's attention consistency, 3e-4) then part by a few percent within three
# epochs while the total stays within 3e-4.
# Usage: bench/wgpu_train_check.sh [PRESET...]   (default: koopman@tiny von@tiny)
# On an NVIDIA machine: the same script (cubecl prefers a discrete GPU to lavapipe);
# `CUBECL_WGPU_DEFAULT_DEVICE="DiscreteGpu(0)"` (or `Cpu` for lavapipe) picks the adapter.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/scr-target}"
if ! ls /usr/share/vulkan/icd.d/*.json >/dev/null 2>&1; then
  sudo=""; [ "$(id -u)" = 0 ] || sudo=sudo
  $sudo apt-get install -y mesa-vulkan-drivers libvulkan1
fi
cargo build --release --locked -p scr-cli --features wgpu
scr="$CARGO_TARGET_DIR/release/scr"
tmp="$(mktemp -d)"
presets=("$@"); [ ${#presets[@]} -gt 0 ] || presets=(koopman@tiny von@tiny)
"$scr" record --kind smooth --minutes 1 --seed 3 --out "$tmp/smooth.npz" >/dev/null
"$scr" record --kind steps --minutes 1 --seed 4 --out "$tmp/steps.npz" >/dev/null
status=0
for p in "${presets[@]}"; do
  for b in flex wgpu; do
    start=$(date +%s%N)
    "$scr" train --preset "$p" --data "$tmp/smooth.npz" --val "$tmp/steps.npz" --out "$tmp/$p-$b" --backend "$b" >"$tmp/$p-$b.log" 2>&1 \
      || { echo "$p on $b failed:"; tail -5 "$tmp/$p-$b.log"; exit 1; }
    echo "$p on $b: $(( ($(date +%s%N) - start) / 1000000 )) ms (the whole command: data, training, evaluation)"
  done
  python3 - "$tmp/$p-flex/history.csv" "$tmp/$p-wgpu/history.csv" "${REL_TOL:-1e-3}" "${TOTAL_TOL:-1e-2}" <<'PY' || status=1
import csv, sys
a, b = (list(csv.DictReader(open(f))) for f in sys.argv[1:3])
tol, total_tol = float(sys.argv[3]), float(sys.argv[4])
def rel(x, y):
    return abs(x - y) / max(abs(x), 1e-12)
# Every term of the first epoch.
first = max(((rel(float(v), float(b[0][k])), k) for k, v in a[0].items() if k.startswith("train_") and v), default=(0.0, ""))
# The total of every epoch.
total = max(((rel(float(ra["train_total"]), float(rb["train_total"])), ra["epoch"]) for ra, rb in zip(a, b)), default=(0.0, ""))
ok = len(a) == len(b) and first[0] <= tol and total[0] <= total_tol
print(f"  {len(a)} epochs; first epoch, worst term {first[1]} {first[0]:.2e} (tolerance {tol}); "
      f"total, worst epoch {total[1]} {total[0]:.2e} (tolerance {total_tol}): {'PASS' if ok else 'FAIL'}")
sys.exit(0 if ok else 1)
PY
done
exit $status
