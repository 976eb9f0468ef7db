#!/usr/bin/env bash
# Builds the page's wasm packages (SIMD128 on; no tool downloads anything):
#   pkg/         the CPU backend (burn flex), which the page always loads;
#   pkg/webgpu/  the WebGPU backend (burn-wgpu) without the CPU one, fetched by the page only
#                when the browser offers a WebGPU adapter. Optimised for size by default
#                (opt-level z, whole-program LTO, then binaryen's wasm-opt -Oz from
#                scripts/binaryen): that is what every visitor with a GPU downloads.
#                RPIN_WEB_GPU_OPT=1 is the faster build the tests use (its kernels run on the GPU
#                either way; no wasm-opt); each opt-level keeps its own target folder.
#                RPIN_WEB_GPU=0 skips the package.
#   pkg/threads/ the CPU package on two to four threads (Web Workers sharing memory: rayon
#                through wasm-bindgen-rayon), which the page runs instead of pkg/ where it is
#                cross-origin isolated (www/serve.mjs sends the headers). It needs the nightly
#                toolchain with rust-src (std rebuilt with atomics); where that is missing the
#                package is skipped with a note and the page stays on one thread.
#                RPIN_WEB_THREADS=0 skips it, RPIN_WEB_THREADS=1 fails without it.
# and pkg/build.json, which tells the page what was built and which weights exist.
# Honours CARGO_TARGET_DIR and CARGO_BUILD_JOBS.
set -euo pipefail
cd "$(dirname "$0")/.."
# The native binary below is built with the caller's RUSTFLAGS, not the wasm ones.
native=(env -u RUSTFLAGS)
[ -z "${RUSTFLAGS+set}" ] || native=(env RUSTFLAGS="$RUSTFLAGS")
export RUSTFLAGS="${RUSTFLAGS:-} -C target-feature=+simd128"

cargo_extra=() # more cargo arguments for the next build
build() { # out-dir features [VAR=value ...]
  local out=$1 features=$2
  shift 2
  # `|| return`: inside an `if`, set -e would not stop at a failed build.
  env "$@" wasm-pack build --release --target web --no-typescript --mode no-install \
    --out-dir "$out" -- --no-default-features --features "$features" ${cargo_extra[@]+"${cargo_extra[@]}"} || return
  rm -f "$out/package.json" "$out/README.md" "$out/.gitignore"
}

# The CPU package gets whole-program optimisation (smaller and faster); the native profile in
# Cargo.toml is left as it is.
build pkg web \
  CARGO_PROFILE_RELEASE_LTO="${RPIN_WEB_LTO:-fat}" CARGO_PROFILE_RELEASE_CODEGEN_UNITS="${RPIN_WEB_CGU:-1}"

webgpu=null
if [ "${RPIN_WEB_GPU:-1}" = 1 ]; then
  opt="${RPIN_WEB_GPU_OPT:-z}"
  case "$opt" in
    s | z) small=(CARGO_PROFILE_RELEASE_LTO=fat CARGO_PROFILE_RELEASE_CODEGEN_UNITS=1) ;;
    *) small=() ;;
  esac
  dir="${CARGO_TARGET_DIR:-target}-webgpu$([ "$opt" = 1 ] || echo "-$opt")"
  build pkg/webgpu webgpu CARGO_TARGET_DIR="$dir" CARGO_PROFILE_RELEASE_OPT_LEVEL="$opt" "${small[@]}"
  if [ "$opt" = s ] || [ "$opt" = z ]; then
    # binaryen from npm (Debian 12's wasm-opt 108 breaks wasm-bindgen's externref table), run
    # until it stops shrinking (2.5 % smaller than one pass); it also drops the name section.
    # Single-threaded: 5-6 minutes here.
    wasm_opt=scripts/binaryen/node_modules/binaryen/bin/wasm-opt
    [ -x "$wasm_opt" ] || (cd scripts/binaryen && npm ci --no-audit --no-fund)
    f=pkg/webgpu/rpin_bg.wasm
    echo "wasm-opt -O$opt on $f ($(stat -c %s "$f") bytes)"
    node "$wasm_opt" "-O$opt" --converge --enable-bulk-memory --enable-simd --enable-reference-types \
      --enable-nontrapping-float-to-int --enable-sign-ext --enable-multivalue \
      --enable-mutable-globals --strip-debug --strip-producers "$f" -o "$f.opt"
    mv "$f.opt" "$f"
    # The optimised module must still start (that is what broke with binaryen 108).
    node --input-type=module - "$f" <<'JS'
import { readFileSync } from "node:fs";
import { pathToFileURL } from "node:url";
const file = process.argv[2];
const mod = await import(pathToFileURL(file.replace(/_bg\.wasm$/, ".js")).href);
await mod.default({ module_or_path: readFileSync(file) });
const scene = mod.simbScene(3, 1);
const video = mod.simbSimulate(Float32Array.from(scene.positions.flat()), new Float32Array(6), 3);
if (!mod.hasWebgpu() || mod.hasCpu() || video.length !== 18) {
  throw new Error(`${file}: the optimised module does not work`);
}
JS
  fi
  webgpu='"pkg/webgpu"'
else
  rm -rf pkg/webgpu
fi

threads=null
want_threads="${RPIN_WEB_THREADS:-auto}"
rm -rf pkg/threads
if [ "$want_threads" != 0 ]; then
  if rustup run nightly rustc --version >/dev/null 2>&1 &&
    [ -d "$(rustup run nightly rustc --print sysroot)/lib/rustlib/src/rust/library" ]; then
    # Shared, imported memory with its thread-local storage exported: what wasm-bindgen's
    # thread support expects of the module.
    link=""
    for a in --shared-memory --max-memory=2147483648 --import-memory --export=__wasm_init_tls \
      --export=__tls_size --export=__tls_align --export=__tls_base; do
      link="$link -C link-arg=$a"
    done
    cargo_extra=(-Z build-std=panic_abort,std)
    # Nightly moves: where it fails to build the package, the page still works on one thread.
    if build pkg/threads web-threads RUSTUP_TOOLCHAIN=nightly \
      RUSTFLAGS="$RUSTFLAGS -C target-feature=+atomics,+bulk-memory,+mutable-globals$link" \
      CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target}-threads" \
      CARGO_PROFILE_RELEASE_LTO="${RPIN_WEB_LTO:-fat}" CARGO_PROFILE_RELEASE_CODEGEN_UNITS="${RPIN_WEB_CGU:-1}"; then
      # The thread workers import the package by its directory, which only bundlers resolve.
      sed -i "s|import('../../..')|import('../../../rpin.js')|" pkg/threads/snippets/wasm-bindgen-rayon-*/src/workerHelpers.js
      grep -q "import('../../../rpin.js')" pkg/threads/snippets/wasm-bindgen-rayon-*/src/workerHelpers.js
      threads='"pkg/threads"'
    elif [ "$want_threads" = 1 ]; then
      exit 1
    else
      rm -rf pkg/threads
      echo "note: the threaded CPU package did not build on this nightly (above); the page runs on one thread"
    fi
    cargo_extra=()
  elif [ "$want_threads" = 1 ]; then
    echo "RPIN_WEB_THREADS=1 needs the nightly toolchain with rust-src (rustup component add rust-src --toolchain nightly)" >&2
    exit 2
  else
    echo "note: no nightly toolchain with rust-src, so no threaded CPU package (the page runs on one thread)"
  fi
fi

# Drop the wasm name sections (function names for stack traces: 0.3 MB on the CPU package, 6 MB
# on the WebGPU one). RPIN_WEB_NAMES=1 keeps them.
if [ "${RPIN_WEB_NAMES:-0}" != 1 ]; then
  for f in pkg/rpin_bg.wasm pkg/webgpu/rpin_bg.wasm pkg/threads/rpin_bg.wasm; do
    [ -f "$f" ] || continue
    node --input-type=module - "$f" <<'JS'
import { readFileSync, writeFileSync } from "node:fs";
const file = process.argv[2];
const b = readFileSync(file);
const leb = (i) => { let r = 0, s = 0, x; do { x = b[i++]; r += (x & 0x7f) * 2 ** s; s += 7; } while (x & 0x80); return [r, i]; };
const keep = [b.subarray(0, 8)];
for (let i = 8; i < b.length; ) {
  const start = i;
  const id = b[i++];
  const [n, body] = leb(i);
  i = body + n;
  if (id === 0) {
    const [l, j] = leb(body);
    if (b.subarray(j, j + l).toString() === "name") continue;
  }
  keep.push(b.subarray(start, i));
}
writeFileSync(file, Buffer.concat(keep));
JS
  done
fi

# The page loads a float16 copy of the SimB weights: half the download, which keeps wasm + SimB
# weights under 8 MB; the predicted centres move by about 0.01 px. RPIN_WEB_F16=0 ships float32.
# The copy is written by the native binary (`rpin model export --f16`); cargo builds it if it
# is missing or older than the sources, and does nothing otherwise.
simb_weights=$([ -f weights/simb.safetensors ] && echo '"weights/simb.safetensors"' || echo null)
rm -f pkg/simb.f16.safetensors
if [ "${RPIN_WEB_F16:-1}" = 1 ] && [ -f weights/simb.safetensors ]; then
  "${native[@]}" cargo build --release --bin rpin
  "${CARGO_TARGET_DIR:-target}/release/rpin" model export --checkpoint weights/simb.safetensors --out pkg/simb.f16.safetensors --f16
  simb_weights='"pkg/simb.f16.safetensors"'
fi

size() { stat -c %s "$1" 2>/dev/null || echo 0; }
first() { for f in "$@"; do [ -f "$f" ] && { echo "\"$f\""; return; }; done; echo null; }
cat > pkg/build.json <<JSON
{
  "version": "$(awk -F'"' '/^version/ {print $2; exit}' Cargo.toml)",
  "webgpu": $webgpu,
  "threads": $threads,
  "wasm_bytes": {"cpu": $(size pkg/rpin_bg.wasm), "webgpu": $(size pkg/webgpu/rpin_bg.wasm), "threads": $(size pkg/threads/rpin_bg.wasm)},
  "weights": {
    "simb": $simb_weights,
    "phyre": $(first weights/phyre.safetensors weights/phyre-small.safetensors weights/phyre-plan.safetensors)
  }
}
JSON
echo "pkg/: $(size pkg/rpin_bg.wasm) bytes of wasm; pkg/webgpu/: $(size pkg/webgpu/rpin_bg.wasm); pkg/threads/: $(size pkg/threads/rpin_bg.wasm)"
