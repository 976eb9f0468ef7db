#!/usr/bin/env bash
# The wgpu backend against the official fixtures, on Mesa's lavapipe (a CPU Vulkan driver) when
# no GPU is present. Not part of scripts/test.sh: the wgpu build (cubecl, wgpu) takes 20-40
# minutes on 2 cores. RPIN_BIN=DIR uses prebuilt wgpu binaries. Usage: scripts/parity-wgpu.sh [FIXTURE_DIR ...]
# (default: tests/fixtures/simb_seed0 and the three folders of ../shared/parity when present).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/wgpu-env.sh
if [ -z "${RPIN_BIN:-}" ]; then
  cargo build --release --features wgpu --bin rpin
  RPIN_BIN=$CARGO_TARGET_DIR/release
fi

dirs=("$@")
if [ "${#dirs[@]}" -eq 0 ]; then
  dirs=(tests/fixtures/simb_seed0)
  for d in ../shared/parity/simb_seed0 ../shared/parity/phyre_seed0 ../shared/parity/phyre_plan_seed0; do
    [ -f "$d/io.safetensors" ] && dirs+=("$d")
  done
fi
# Every check runs; the exit status says whether any failed.
failed=()
check() { # what, args...
  local what=$1; shift
  echo "== $what (wgpu, VK_ICD_FILENAMES=${VK_ICD_FILENAMES:-unset})"
  "$RPIN_BIN/rpin" parity "$@" --device wgpu || failed+=("$what")
}
for d in "${dirs[@]}"; do
  check "$d" "$d" --tolerance 1e-3
  [ -f "$d/grads.safetensors" ] && check "$d --grads" "$d" --grads
  [ -f "$d/steps.safetensors" ] && check "$d --steps" "$d" --steps
done
if [ "${#failed[@]}" -gt 0 ]; then
  echo "out of tolerance: ${failed[*]}"
  exit 1
fi
echo "all within tolerance"
