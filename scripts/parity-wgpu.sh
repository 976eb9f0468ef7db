#!/usr/bin/env bash
# The wgpu backend against the official fixtures, on Mesa's lavapipe (a CPU Vulkan driver) when
# no GPU is present. Not part of scripts/test.sh: the wgpu build (cubecl, wgpu) takes 20-40
# minutes on 2 cores. Usage: scripts/parity-wgpu.sh [FIXTURE_DIR ...]
# (default: tests/fixtures/simb_seed0 and the three folders of ../shared/parity when present).
set -euo pipefail
cd "$(dirname "$0")/.."
lvp=/usr/share/vulkan/icd.d/lvp_icd.x86_64.json

if [ ! -f "$lvp" ] && [ "${RPIN_SKIP_APT:-0}" != 1 ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq mesa-vulkan-drivers
fi

# Its own target folder, so the CPU build's artefacts stay valid. The host side only launches
# kernels, so opt-level 1 is enough and compiles much faster.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target-wgpu}"
CARGO_PROFILE_RELEASE_OPT_LEVEL=1 cargo build --release --features wgpu --bin rpin

# Only lavapipe, unless the caller chose drivers: otherwise wgpu may pick a GPU, or fall back to
# OpenGL on llvmpipe when Vulkan is missing.
if [ -z "${VK_ICD_FILENAMES:-}" ] && [ -f "$lvp" ]; then
  export VK_ICD_FILENAMES=$lvp
fi
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
  XDG_RUNTIME_DIR=$(mktemp -d)
  export XDG_RUNTIME_DIR
fi

dirs=("$@")
if [ "${#dirs[@]}" -eq 0 ]; then
  dirs=(tests/fixtures/simb_seed0)
  for d in ../shared/parity/simb_seed0 ../shared/parity/phyre_seed0 ../shared/parity/phyre_plan_seed0; do
    [ -f "$d/io.safetensors" ] && dirs+=("$d")
  done
fi
for d in "${dirs[@]}"; do
  echo "== $d (wgpu, VK_ICD_FILENAMES=${VK_ICD_FILENAMES:-unset})"
  "$CARGO_TARGET_DIR/release/rpin" parity "$d" --backend wgpu --tolerance 1e-3
done
