// Benchmark: 50 SimB (and 20 PHYRE, when available) predictions per backend; medians in
// window.rpinBench = {simb_ms, phyre_ms, backend, backends: {cpu: {...}, webgpu: {...}}, ...}.
// ?n=N sets the SimB runs, ?gpu_n=N the WebGPU runs of both models, ?backend=cpu skips WebGPU,
// ?threads=0 runs the CPU on one thread where the threaded package would be used, ?warm=N sets
// the CPU's untimed warm-up predictions (20).
import { Engine, manifest, webgpuAvailable } from "./client.js";

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
const status = (t) => ($("status").textContent = t);

function row(backend, model, r) {
  const tr = document.createElement("tr");
  for (const v of [backend, model, r.n, `${r.median_ms.toFixed(1)} ms`, `${r.min_ms.toFixed(1)} ms`, `${r.max_ms.toFixed(1)} ms`]) {
    const td = document.createElement("td");
    td.textContent = String(v);
    tr.append(td);
  }
  $("results").tBodies[0].append(tr);
}

async function main() {
  const out = { done: false, simb_ms: null, phyre_ms: null, backend: null, backends: {}, errors: {} };
  window.rpinBench = out;
  const engine = new Engine({
    onProgress: (m) => status(`loading ${m.what}: ${(m.loaded / 1e6).toFixed(1)} MB`),
    onFatal: (m) => fail(m),
  });
  const built0 = await manifest();
  const weightsUrl = () => params.get("weights") || (built0 && built0.weights && built0.weights.simb) || "./weights/simb.safetensors";
  const info = await engine.call("init", { weightsUrl: weightsUrl(), presetName: "simb", threads: params.get("threads") !== "0" && built0 && built0.threads });
  Object.assign(out, { version: info.version, simd: info.simd, threads: info.threads, wasm_bytes: info.wasmBytes, weights_bytes: info.weightsBytes, model: info.config.name });
  const n = Number(params.get("n")) || 50;
  // As with ?n=, a value that is not a count falls back to the default (0 is a count here).
  const warmParam = Number(params.get("warm"));
  const cpuWarm = params.has("warm") && Number.isInteger(warmParam) && warmParam >= 0 ? warmParam : 20;
  const gpuN = Number(params.get("gpu_n")) || 0; // 0: as many as on the CPU
  const backends = ["cpu"];
  const first = {}; // backend -> its prediction for the first measured table (seed 1000)
  const firstPhyre = {}; // backend -> its boxes for the first measured PHYRE task
  let gpuEngine = null;
  if (params.get("backend") !== "cpu") {
    try {
      status("starting WebGPU…");
      const built = await manifest();
      const where = (built && built.webgpu) || (info.hasWebgpu ? "pkg" : null);
      if (!where) throw new Error("this build has no WebGPU package");
      const avail = await webgpuAvailable();
      if (!avail.ok) throw new Error(avail.why);
      gpuEngine = where === "pkg" ? engine : new Engine({ pkg: where, onFatal: (m) => (out.errors.webgpu = m) });
      if (gpuEngine !== engine) await gpuEngine.call("init", { weightsUrl: weightsUrl(), presetName: "simb" });
      const g = await gpuEngine.call("webgpu");
      out.webgpu_adapter = g.adapter;
      out.webgpu_bytes = built && built.wasm_bytes ? built.wasm_bytes.webgpu : null;
      backends.push("webgpu");
    } catch (e) {
      out.errors.webgpu = e.message;
    }
  }
  for (const b of backends) {
    const gpu = b === "webgpu";
    const runs = gpu ? gpuN || n : n;
    status(`SimB on ${b}: ${runs} predictions…`);
    // WebGPU warms up on a 2-step rollout (that compiles every shader). The CPU warms up on 20
    // predictions: V8 recompiles the module's hot functions with its optimising tier in the
    // background while the first 10-15 run (those took 1.5-3x as long here), and a drag runs
    // on the optimised code. ?warm=N sets it.
    const eng = gpu ? gpuEngine : engine;
    const warm = gpu ? 1 : cpuWarm;
    const r = await eng.call("bench", { backend: b, n: runs, warm, warmSteps: gpu ? 2 : 20, steps: 20, balls: 3 });
    out.backends[b] = { simb_ms: r.median_ms, simb: { n: r.n, min_ms: r.min_ms, max_ms: r.max_ms, steps: 20, balls: 3, times_ms: r.times } };
    first[b] = r.first;
    row(b, "SimB", r);
    const phyreUrl = params.get("phyre_weights") || (built0 && built0.weights && built0.weights.phyre);
    if (info.hasPhyre && phyreUrl) {
      try {
        status(`PHYRE on ${b}: loading the model…`);
        await eng.call("phyreLoad", { weightsUrl: phyreUrl, backend: b });
        const phyreRuns = gpu ? gpuN || 20 : 20;
        status(`PHYRE on ${b}: ${phyreRuns} predictions…`);
        const p = await eng.call("benchPhyre", { backend: b, n: phyreRuns, warm: gpu ? 1 : 2 });
        out.backends[b].phyre_ms = p.median_ms;
        out.backends[b].phyre = { n: p.n, min_ms: p.min_ms, max_ms: p.max_ms };
        firstPhyre[b] = p.first;
        row(b, "PHYRE", p);
      } catch (e) {
        out.errors[`phyre_${b}`] = e.message;
      }
    }
  }
  // The first measured SimB prediction on the CPU (centres in px), to compare builds and threads.
  out.cpu_first_simb = first.cpu ? Array.from(first.cpu) : null;
  if (first.cpu && first.webgpu) {
    out.webgpu_vs_cpu_max_px = Math.max(...first.cpu.map((v, i) => Math.abs(v - first.webgpu[i])));
  }
  if (firstPhyre.cpu && firstPhyre.webgpu) {
    const [c, g] = [firstPhyre.cpu, firstPhyre.webgpu];
    out.webgpu_vs_cpu_phyre_max = c.length === g.length ? Math.max(...c.map((v, i) => Math.abs(v - g[i]))) : Infinity;
  }
  const best = Object.entries(out.backends).sort((a, b) => a[1].simb_ms - b[1].simb_ms)[0];
  out.backend = best[0];
  out.simb_ms = best[1].simb_ms;
  out.phyre_ms = best[1].phyre_ms ?? null;
  out.done = true;
  $("json").textContent = JSON.stringify(out, null, 2);
  status(`done: fastest backend ${out.backend}, SimB ${out.simb_ms.toFixed(1)} ms${out.phyre_ms ? `, PHYRE ${out.phyre_ms.toFixed(1)} ms` : ""}`);
}

function fail(e) {
  const msg = e && e.message ? e.message : String(e);
  if (window.rpinBench) window.rpinBench.error = msg;
  $("error").textContent = msg;
  $("error").hidden = false;
  status("failed");
}

main().catch(fail);
