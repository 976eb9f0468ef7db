#!/usr/bin/env bash
# One command: install what is missing, then every check and test.
set -euo pipefail
cd "$(dirname "$0")/.."
start=$(date +%s)
step() { echo; echo "== $* ($(( $(date +%s) - start ))s)"; }

step setup
scripts/setup.sh

step "node tests: the static server's path checks, the page's URL-hash parser"
node --test tests/serve.test.mjs tests/hash.test.mjs

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy"
cargo clippy --release --all-targets -- -D warnings

step "cargo test"
cargo test --release

step "wasm-pack test --node"
RUSTFLAGS="-C target-feature=+simd128" wasm-pack test --node --release --mode no-install -- --no-default-features --features web --test web

if [ -f tests/e2e/run.mjs ]; then
  step "browser test"
  # The WebGPU package at opt-level 1: the same page, built in far less time than the demo's.
  RPIN_WEB_GPU_OPT=1 scripts/build-web.sh
  node tests/e2e/run.mjs
fi
step "all tests passed"
