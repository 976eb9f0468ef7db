#!/usr/bin/env bash
# Installs what a fresh Debian 12 machine (rustup, Node 20, apt) lacks. Safe to re-run.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
command -v chromium >/dev/null 2>&1 || need_apt+=(chromium)
command -v pkg-config >/dev/null 2>&1 || need_apt+=(pkg-config)
if [ "${#need_apt[@]}" -gt 0 ] && [ "${RPIN_SKIP_APT:-0}" != 1 ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}"
fi

rustup target list --installed | grep -q wasm32-unknown-unknown || rustup target add wasm32-unknown-unknown
rustup component list --installed | grep -q clippy || rustup component add clippy rustfmt
# The page's threaded CPU package rebuilds std with atomics, which needs nightly Rust and its
# sources. Optional: scripts/build-web.sh skips that package without them.
# An installed nightly only gets its own rust-src (installing over it would update it).
if rustup run nightly rustc --version >/dev/null 2>&1; then
  rustup component list --toolchain nightly --installed | grep -q rust-src ||
    rustup component add rust-src --toolchain nightly ||
    echo "note: no rust-src for nightly Rust; the page will run on one thread"
else
  rustup toolchain install nightly --profile minimal --component rust-src ||
    echo "note: no nightly Rust; the page will run on one thread"
fi

# wasm-bindgen-cli must match the wasm-bindgen version in Cargo.lock exactly.
wb_version=$(awk '/^name = "wasm-bindgen"$/ {getline; gsub(/version = |"/, ""); print; exit}' Cargo.lock)
if ! command -v wasm-bindgen >/dev/null 2>&1 || ! wasm-bindgen --version | grep -q " $wb_version"; then
  cargo install wasm-bindgen-cli --version "=$wb_version"
fi
command -v wasm-pack >/dev/null 2>&1 || cargo install wasm-pack --locked

# npm packages from the committed lockfiles: the browser test's, and binaryen for the demo's
# size-optimised WebGPU package.
for d in tests/e2e scripts/binaryen; do
  if [ -f "$d/package-lock.json" ] && [ ! -d "$d/node_modules" ]; then
    (cd "$d" && npm ci --no-audit --no-fund)
  fi
done
