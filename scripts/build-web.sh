#!/usr/bin/env bash
# Builds the page's wasm packages (SIMD128 on; no tool downloads anything):
#   pkg/         the CPU backend (burn flex), which the page always loads;
#   pkg/webgpu/  the same plus the WebGPU backend (burn-wgpu), fetched by the page only when the
#                browser offers a WebGPU adapter (27 MB). Built at opt-level 1 in its own
#                target folder: its kernels run on the GPU, and from nothing it compiled in 16
#                minutes on one core against about 40 on two busy ones at opt-level 3.
#                RPIN_WEB_GPU=0 skips it; RPIN_WEB_GPU_OPT sets its opt-level.
# and pkg/build.json, which tells the page what was built and which weights exist.
# Honours CARGO_TARGET_DIR and CARGO_BUILD_JOBS.
set -euo pipefail
cd "$(dirname "$0")/.."
export RUSTFLAGS="${RUSTFLAGS:-} -C target-feature=+simd128"

build() { # out-dir features [VAR=value ...]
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
if [ "${RPIN_WEB_GPU:-1}" = 1 ]; then
  build pkg/webgpu web,webgpu CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target}-webgpu" \
    CARGO_PROFILE_RELEASE_OPT_LEVEL="${RPIN_WEB_GPU_OPT:-1}"
  webgpu='"pkg/webgpu"'
else
  rm -rf pkg/webgpu
fi

# Drop the wasm name sections (function names for stack traces: 0.3 MB on the CPU package, 6 MB
# on the WebGPU one). RPIN_WEB_NAMES=1 keeps them.
if [ "${RPIN_WEB_NAMES:-0}" != 1 ]; then
  for f in pkg/rpin_bg.wasm pkg/webgpu/rpin_bg.wasm; do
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
simb_weights=$([ -f weights/simb.safetensors ] && echo '"weights/simb.safetensors"' || echo null)
rm -f pkg/simb.f16.safetensors
if [ "${RPIN_WEB_F16:-1}" = 1 ] && [ -f weights/simb.safetensors ]; then
  node --input-type=module - weights/simb.safetensors pkg/simb.f16.safetensors <<'JS'
import { readFileSync, writeFileSync } from "node:fs";
const [src, dst] = process.argv.slice(2);
const buf = readFileSync(src);
const n = Number(buf.readBigUInt64LE(0));
const header = JSON.parse(buf.subarray(8, 8 + n).toString());
const f = new Float32Array(1), u = new Uint32Array(f.buffer);
function half(x) { // round to nearest, ties to even
  f[0] = x;
  const b = u[0], s = (b >>> 16) & 0x8000, e8 = (b >>> 23) & 0xff;
  let m = b & 0x7fffff;
  if (e8 === 0xff) return s | 0x7c00 | (m ? 0x200 : 0);
  const e = e8 - 127 + 15;
  if (e >= 31) return s | 0x7c00;
  let sh = 13, h;
  if (e <= 0) { if (e < -10) return s; m |= 0x800000; sh = 14 - e; h = m >>> sh; }
  else h = (e << 10) | (m >>> 13);
  const rem = m & ((1 << sh) - 1), mid = 1 << (sh - 1);
  if (rem > mid || (rem === mid && h & 1)) h++;
  return s | h;
}
const out = {}, parts = [];
let off = 0;
for (const [name, t] of Object.entries(header)) {
  if (name === "__metadata__") { out[name] = t; continue; }
  const raw = buf.subarray(8 + n + t.data_offsets[0], 8 + n + t.data_offsets[1]);
  let data = Buffer.from(raw), dtype = t.dtype;
  if (dtype === "F32") {
    const h = new Uint16Array(raw.length / 4);
    for (let i = 0; i < h.length; i++) h[i] = half(raw.readFloatLE(4 * i));
    data = Buffer.from(h.buffer);
    dtype = "F16";
  }
  out[name] = { dtype, shape: t.shape, data_offsets: [off, off + data.length] };
  off += data.length;
  parts.push(data);
}
// The converted tensors get their own checksum, computed as src/model/weights.rs does: FNV-1a
// (64 bit) over each tensor in name order (name, dtype, shape, bytes, each length-prefixed),
// then every other metadata entry in key order.
function checksum(tensors, meta) {
  let h = 0xcbf29ce484222325n;
  const eat = (bytes) => {
    for (const b of bytes) h = BigInt.asUintN(64, (h ^ BigInt(b)) * 0x100000001b3n);
  };
  const u64 = (v) => {
    const b = Buffer.alloc(8);
    b.writeBigUInt64LE(BigInt(v));
    return b;
  };
  const field = (bytes) => {
    eat(u64(bytes.length));
    eat(bytes);
  };
  const order = (a, b) => (a < b ? -1 : a > b ? 1 : 0);
  for (const [name, t] of [...tensors].sort((a, b) => order(a[0], b[0]))) {
    field(Buffer.from(name));
    field(Buffer.from(t.dtype));
    field(Buffer.concat(t.shape.map(u64)));
    field(t.data);
  }
  for (const k of Object.keys(meta).filter((k) => k !== "rpin_checksum").sort(order)) {
    field(Buffer.from(k));
    field(Buffer.from(meta[k]));
  }
  return "fnv1a64:" + h.toString(16).padStart(16, "0");
}
if (out.__metadata__ && out.__metadata__.rpin_checksum) {
  const tensors = Object.entries(out)
    .filter(([name]) => name !== "__metadata__")
    .map(([name, t], i) => [name, { ...t, data: parts[i] }]);
  out.__metadata__.rpin_checksum = checksum(tensors, out.__metadata__);
}
let hj = Buffer.from(JSON.stringify(out));
hj = Buffer.concat([hj, Buffer.alloc((8 - (hj.length % 8)) % 8, 0x20)]);
const len = Buffer.alloc(8);
len.writeBigUInt64LE(BigInt(hj.length));
writeFileSync(dst, Buffer.concat([len, hj, ...parts]));
JS
  simb_weights='"pkg/simb.f16.safetensors"'
fi

size() { stat -c %s "$1" 2>/dev/null || echo 0; }
first() { for f in "$@"; do [ -f "$f" ] && { echo "\"$f\""; return; }; done; echo null; }
cat > pkg/build.json <<JSON
{
  "version": "$(awk -F'"' '/^version/ {print $2; exit}' Cargo.toml)",
  "webgpu": $webgpu,
  "wasm_bytes": {"cpu": $(size pkg/rpin_bg.wasm), "webgpu": $(size pkg/webgpu/rpin_bg.wasm)},
  "weights": {
    "simb": $simb_weights,
    "phyre": $(first weights/phyre.safetensors weights/phyre-small.safetensors weights/phyre-plan.safetensors)
  }
}
JSON
echo "pkg/: $(size pkg/rpin_bg.wasm) bytes of wasm; pkg/webgpu/: $(size pkg/webgpu/rpin_bg.wasm)"
