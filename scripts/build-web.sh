#!/usr/bin/env bash
# Builds the page's wasm package into pkg/ (SIMD128 on; no tool downloads anything).
set -euo pipefail
cd "$(dirname "$0")/.."
export RUSTFLAGS="${RUSTFLAGS:-} -C target-feature=+simd128"
wasm-pack build --release --target web --no-typescript --mode no-install \
  --out-dir pkg -- --no-default-features --features web
