#!/usr/bin/env bash
# Builds the page's wasm packages (SIMD128 on; no tool downloads anything):
#   pkg/         the CPU backend (burn flex), which the page always loads;
#   pkg/webgpu/  the same plus the WebGPU backend (burn-wgpu), fetched by the page only when the
#                browser offers a WebGPU adapter. Opt-in (RPIN_WEB_GPU=1): the WebGPU build is not verified yet.
# and pkg/build.json, which tells the page what was built. Honours CARGO_TARGET_DIR.
set -euo pipefail
cd "$(dirname "$0")/.."
export RUSTFLAGS="${RUSTFLAGS:-} -C target-feature=+simd128"

build() { # out-dir features [profile overrides...]
  local out=$1 features=$2
  shift 2
  env "$@" wasm-pack build --release --target web --no-typescript --mode no-install \
    --out-dir "$out" -- --no-default-features --features "$features"
  rm -f "$out/package.json" "$out/README.md" "$out/.gitignore"
}

# The CPU package gets whole-program optimisation (smaller and faster); the native profile in
# Cargo.toml is left as it is.
build pkg web \
  CARGO_PROFILE_RELEASE_LTO="${RPIN_WEB_LTO:-fat}" CARGO_PROFILE_RELEASE_CODEGEN_UNITS="${RPIN_WEB_CGU:-1}"

webgpu=null
if [ "${RPIN_WEB_GPU:-0}" != 0 ]; then
  build pkg/webgpu web,webgpu
  webgpu='"pkg/webgpu"'
fi

size() { stat -c %s "$1" 2>/dev/null || echo 0; }
cat > pkg/build.json <<EOF
{
  "version": "$(awk -F'"' '/^version/ {print $2; exit}' Cargo.toml)",
  "webgpu": $webgpu,
  "wasm_bytes": {"cpu": $(size pkg/rpin_bg.wasm), "webgpu": $(size pkg/webgpu/rpin_bg.wasm)}
}
EOF
echo "built pkg/: $(size pkg/rpin_bg.wasm) bytes of wasm; pkg/webgpu/: $(size pkg/webgpu/rpin_bg.wasm)"
