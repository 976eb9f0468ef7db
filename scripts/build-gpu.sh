#!/usr/bin/env bash
# Builds what scripts/gpu-train.sh needs on a Linux machine with a GPU and its driver but no Rust
# toolchain and no network: stripped `rpin` and `train` with the wgpu backend, the Vulkan loader
# (libvulkan.so.1, for machines whose driver ships without it) and the SimB weights, in dist/gpu/
# and packed as dist/rpin-gpu.tar.gz.
# Usage: scripts/build-gpu.sh   (RPIN_BIN=DIR to package prebuilt wgpu binaries)
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target-wgpu}"
if [ -z "${RPIN_BIN:-}" ]; then
  cargo build --release --features wgpu --bin rpin --bin train
  RPIN_BIN=$CARGO_TARGET_DIR/release
fi
out=dist/gpu
rm -rf "$out.new"
mkdir -p "$out.new/bin" "$out.new/lib" "$out.new/weights"
for b in rpin train; do
  strip -o "$out.new/bin/$b" "$RPIN_BIN/$b"
done
loader=$(ldconfig -p | awk '/libvulkan\.so\.1 .*x86-64/ {print $NF; exit}')
if [ -z "$loader" ]; then
  # Not installed here: take it from Debian's package without installing it.
  tmp=$(mktemp -d)
  (cd "$tmp" && apt-get download libvulkan1 >/dev/null && dpkg -x libvulkan1_*.deb x)
  loader=$(find "$tmp/x" -name 'libvulkan.so.1*' -type f | head -1)
fi
cp -L "$loader" "$out.new/lib/libvulkan.so.1"
cp weights/simb.safetensors "$out.new/weights/"
cp scripts/gpu-train.sh "$out.new/"
rm -rf "$out" && mv "$out.new" "$out"
# The two binaries share most of their code; the archive is what travels (under 60 MiB).
tar -C dist -czf dist/rpin-gpu.tar.gz gpu
du -sh "$out" dist/rpin-gpu.tar.gz
echo "on the GPU machine: tar xzf rpin-gpu.tar.gz && gpu/gpu-train.sh --minutes M --out DIR"
