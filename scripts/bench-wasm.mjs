// `rpin bench model`'s figures for the wasm build under Node (batch 1, CPU backend, SIMD128):
// node scripts/bench-wasm.mjs [reps]   (after scripts/build-web.sh)
import { readFileSync } from "node:fs";
import { fileURLToPath } from "node:url";
import { dirname, join } from "node:path";

const root = join(dirname(fileURLToPath(import.meta.url)), "..");
const mod = await import(join(root, "pkg", "rpin.js"));
await mod.default({ module_or_path: readFileSync(join(root, "pkg", "rpin_bg.wasm")) });
const reps = Number(process.argv[2] || 5);
for (const [preset, steps] of [["simb", 20], ["phyre", 10]]) {
  const t = mod.benchModel(preset, steps, reps);
  console.log(
    `wasm ${preset}: backbone_ms ${t.backbone_ms.toFixed(2)} rollout_step_ms ${t.step_ms.toFixed(2)} rollout_ms ${t.rollout_ms.toFixed(2)} (T=${steps}, batch 1, node ${process.version})`,
  );
}
