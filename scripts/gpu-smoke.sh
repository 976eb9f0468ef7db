#!/usr/bin/env bash
# Training on the wgpu backend against the CPU: `simb-small` for 3 steps on both must give the
# same losses (relative 1e-3), and a checkpoint written on one device must resume on the other.
# Runs on Mesa's lavapipe (a CPU Vulkan driver) where no GPU is present. Not part of
# scripts/test.sh: the wgpu build takes 20-40 minutes on 2 cores.
# Usage: scripts/gpu-smoke.sh   (RPIN_BIN=DIR to use prebuilt wgpu binaries)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/wgpu-env.sh
if [ -z "${RPIN_BIN:-}" ]; then
  cargo build --release --features wgpu --bin train
  RPIN_BIN=$CARGO_TARGET_DIR/release
fi
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
run() { # out device [extra flags]
  local out=$1 dev=$2 rc=0; shift 2
  "$RPIN_BIN/train" --config simb-small --batch 4 --train-videos 8 --val-videos 2 --eval-every 0 \
    --log-every 1 --no-progress --out "$tmp/$out" --device "$dev" "$@" >"$tmp/$out.txt" 2>&1 || rc=$?
  grep -h "training on" "$tmp/$out.txt" | sort -u
  if [ "$rc" -ne 0 ]; then cat "$tmp/$out.txt" >&2; return "$rc"; fi
}
echo "== 3 steps on cpu and on wgpu"
run cpu cpu --steps 3
run wgpu wgpu --steps 3
echo "== 6 steps: cpu to step 3, then resumed on wgpu; and wgpu to 3, resumed on cpu"
run cpu6 cpu --steps 6
run c2w cpu --steps 6 --stop-after 3
run c2w wgpu --steps 6 --resume
run w2c wgpu --steps 6 --stop-after 3
run w2c cpu --steps 6 --resume
python3 - "$tmp" <<'PY'
import json, sys
d = sys.argv[1]
def losses(run):
    out = {}
    for line in open(f"{d}/{run}/log.jsonl"):
        r = json.loads(line)
        if r.get("kind") == "train":
            out[r["step"]] = r["loss"]
    return out
bad = 0
def same(a, b, what):
    global bad
    la, lb = losses(a), losses(b)
    steps = sorted(set(la) & set(lb))
    worst = max(abs(la[s] - lb[s]) / abs(lb[s]) for s in steps)
    ok = worst <= 1e-3 and len(steps) == max(len(la), len(lb))
    bad += not ok
    print(f"{what}: steps {steps}, worst relative loss difference {worst:.2e} {'ok' if ok else 'FAIL'}")
same("wgpu", "cpu", "wgpu vs cpu")
same("c2w", "cpu6", "cpu checkpoint resumed on wgpu vs cpu")
same("w2c", "cpu6", "wgpu checkpoint resumed on cpu vs cpu")
sys.exit(1 if bad else 0)
PY
echo "gpu smoke test passed"
