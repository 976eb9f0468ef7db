#!/usr/bin/env bash
# SimB training on a GPU through the wgpu backend, with nothing but the GPU driver installed:
# prints `rpin bench train --device wgpu` at batch 32 and 200, then continues training from the
# shipped SimB weights for M minutes (the schedule sized from the measured speed) and writes the
# weights, the log and the training curve to DIR.
# Usage: gpu-train.sh --minutes M --out DIR [--batch B] [--bench-steps N]
# Runs from the repository (after scripts/build-gpu.sh) or from dist/rpin-gpu.tar.gz unpacked.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
if [ -x "$here/bin/train" ]; then dist=$here; else dist=$here/../dist/gpu; fi
minutes="" out="" batch=32 bench_steps=5
while [ $# -gt 0 ]; do
  case $1 in
    --minutes) minutes=${2:-}; shift 2 ;;
    --out) out=${2:-}; shift 2 ;;
    --batch) batch=${2:-}; shift 2 ;;
    --bench-steps) bench_steps=${2:-}; shift 2 ;;
    *) echo "gpu-train.sh: unknown argument $1 (usage: --minutes M --out DIR [--batch B])" >&2; exit 2 ;;
  esac
done
if ! [[ $minutes =~ ^[0-9]+([.][0-9]+)?$ ]] || [ -z "$out" ] || ! [[ $batch =~ ^[1-9][0-9]*$ ]] \
  || ! [[ $bench_steps =~ ^[1-9][0-9]*$ ]]; then
  echo "gpu-train.sh: usage: --minutes M --out DIR [--batch B]" >&2; exit 2
fi
if [ ! -x "$dist/bin/train" ]; then
  echo "gpu-train.sh: no binaries in $dist/bin: run scripts/build-gpu.sh first" >&2; exit 2
fi
if [ -e "$out/run" ]; then
  echo "gpu-train.sh: $out/run exists; choose another --out" >&2; exit 2
fi
# The loader only where the system has none; the NVIDIA driver's ICD where none was chosen.
if ! ldconfig -p 2>/dev/null | grep -q 'libvulkan\.so\.1 '; then
  export LD_LIBRARY_PATH="$dist/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
fi
if [ -z "${VK_ICD_FILENAMES:-}${VK_DRIVER_FILES:-}" ]; then
  for f in /usr/share/vulkan/icd.d/nvidia_icd.json /etc/vulkan/icd.d/nvidia_icd.json \
    /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json; do
    if [ -f "$f" ]; then export VK_DRIVER_FILES=$f; break; fi
  done
fi
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-$(mktemp -d)}
mkdir -p "$out"
{
  for b in 32 200; do
    "$dist/bin/rpin" bench train --device wgpu --config simb --batch $b --steps "$bench_steps"
  done
} | tee "$out/bench.txt"
sps=$(awk -v b="$batch" '$0 ~ "batch "b":" {print $NF}' "$out/bench.txt")
[ -n "$sps" ] || sps=$(awk '/samples_per_s/ {print $NF; exit}' "$out/bench.txt")
steps=$(awk -v s="$sps" -v m="$minutes" -v b="$batch" 'BEGIN { n = int(s * m * 60 / b); print (n < 10 ? 10 : n) }')
echo "training $steps steps of $batch (about $minutes min at $sps samples/s)"
set +e
"$dist/bin/train" --device wgpu --config simb --init "$dist/weights/simb.safetensors" \
  --steps "$steps" --batch "$batch" --lr 2e-4 --warmup 400 --discount-tau 1 --pred-size-train 40 \
  --minutes "$minutes" --eval-every 100 --checkpoint-secs 60 --no-progress --out "$out/run" 2>&1 | tee "$out/train.txt"
rc=${PIPESTATUS[0]}
set -e
if [ "$rc" -ne 0 ] && [ "$rc" -ne 130 ]; then
  echo "gpu-train.sh: training failed (exit $rc)" >&2; exit "$rc"
fi
"$dist/bin/rpin" model export --checkpoint "$out/run/checkpoint.safetensors" --out "$out/simb.safetensors"
cp "$out/run/log.jsonl" "$out/log.jsonl"
[ -f "$out/run/curves.png" ] && cp "$out/run/curves.png" "$out/curves.png"
ls -l "$out"
