// The compute side of the page: owns the wasm module, the simulator and the models, so the
// page's thread only draws. Requests are {rid, op, args}; replies are {rid, ok, result | error}.
// Unsolicited messages: {type: "progress", what, loaded, total}, {type: "panic", message}.

import { median } from "./client.js";

let wasm = null; // the pkg module namespace
let weightsBytes = null; // kept to load a second backend later
let preset = "simb";
const models = {}; // backend -> Model
let panicked = null;

const post = (m, transfer) => self.postMessage(m, transfer || []);

/** fetch with progress; returns a Uint8Array. */
async function fetchBytes(url, what) {
  let res;
  try {
    res = await fetch(url, { cache: "no-cache" });
  } catch (e) {
    throw new Error(`cannot fetch ${what} (${url}): ${e.message}`);
  }
  if (!res.ok) throw new Error(`${what} not found (${url}: HTTP ${res.status})`);
  const total = Number(res.headers.get("content-length")) || 0;
  if (!res.body) {
    const b = new Uint8Array(await res.arrayBuffer());
    post({ type: "progress", what, loaded: b.length, total: b.length });
    return b;
  }
  const reader = res.body.getReader();
  const chunks = [];
  let loaded = 0;
  for (;;) {
    const { done, value } = await reader.read();
    if (done) break;
    chunks.push(value);
    loaded += value.length;
    post({ type: "progress", what, loaded, total });
  }
  const out = new Uint8Array(loaded);
  let o = 0;
  for (const c of chunks) {
    out.set(c, o);
    o += c.length;
  }
  post({ type: "progress", what, loaded, total: loaded });
  return out;
}

/** A streaming wasm Response that reports download progress (compiles while it downloads). */
async function fetchWasm(url) {
  let res;
  try {
    res = await fetch(url, { cache: "no-cache" });
  } catch (e) {
    throw new Error(`cannot fetch the wasm module (${url}): ${e.message}`);
  }
  if (!res.ok) throw new Error(`the wasm module was not found (${url}: HTTP ${res.status}); build it with scripts/build-web.sh`);
  const total = Number(res.headers.get("content-length")) || 0;
  let loaded = 0;
  const counted = res.body.pipeThrough(
    new TransformStream({
      transform(chunk, out) {
        loaded += chunk.length;
        post({ type: "progress", what: "wasm", loaded, total });
        out.enqueue(chunk);
      },
    }),
  );
  const streamed = new Response(counted, { headers: { "Content-Type": "application/wasm" } });
  streamed.size = () => loaded;
  return streamed;
}

// Which wasm package this worker runs: "pkg" (CPU) or, say, "pkg/webgpu".
const PKG = (new URL(self.location.href).searchParams.get("pkg") || "pkg").replace(/[^a-z0-9/_-]/gi, "");

/** The package directory to run: `threads` (the build's threaded CPU package, from the page's
 * manifest) where the page is cross-origin isolated (shared memory needs it) and there are two
 * cores or more, else PKG. */
function packageDir(threads) {
  const cores = self.navigator.hardwareConcurrency || 1;
  if (PKG !== "pkg" || !threads || !self.crossOriginIsolated || cores < 2) return PKG;
  return threads;
}

async function init({ weightsUrl, presetName, threads: threadsPkg }) {
  preset = presetName || "simb";
  const dir = packageDir(threadsPkg).replace(/[^a-z0-9/_-]/gi, "");
  const pkgUrl = new URL(`./${dir}/rpin.js`, self.location.href).href;
  const wasmHref = new URL(`./${dir}/rpin_bg.wasm`, self.location.href).href;
  const weightsHref = new URL(weightsUrl || "./weights/simb.safetensors", self.location.href).href;
  let mod;
  try {
    mod = await import(pkgUrl);
  } catch (e) {
    throw new Error(`the wasm package is missing or broken (${pkgUrl}): ${e.message}. Build it with scripts/build-web.sh`);
  }
  // Wasm and weights download together; the wasm compiles while the weights arrive.
  const wasmP = fetchWasm(wasmHref).then(async (res) => {
    try {
      await mod.default({ module_or_path: res });
    } catch (e) {
      throw new Error(`the wasm module failed to start (${wasmHref}): ${e.message}`);
    }
    return res.size();
  });
  const weightsP = fetchBytes(weightsHref, "weights");
  const [wasmSize, wBytes] = await Promise.all([wasmP, weightsP]);
  // Two threads already take the rollout's four slot networks and the backbone's two halves.
  const threads = dir === PKG ? 1 : Math.min(self.navigator.hardwareConcurrency, 4);
  if (threads > 1) {
    try {
      await mod.initThreadPool(threads);
    } catch (e) {
      // The one-thread package works wherever the page does.
      console.warn(`the threaded wasm package could not start its ${threads} threads (${e.message ?? e}); running on one thread`);
      return init({ weightsUrl, presetName, threads: null });
    }
  }
  wasm = mod;
  wasm.setPanicListener((message) => {
    panicked = message;
    post({ type: "panic", message });
  });
  const t0 = performance.now();
  weightsBytes = wBytes;
  let model;
  if (wasm.hasCpu()) {
    try {
      model = wasm.Model.loadCpu(wBytes, preset);
    } catch (e) {
      throw new Error(`the weights file ${weightsHref} cannot be used: ${e.message ?? e}`);
    }
    models.cpu = model;
  } else {
    // The WebGPU package has no CPU backend: its model lives on the GPU from the start.
    await webgpu();
    model = models.webgpu;
  }
  return {
    version: wasm.version(),
    simd: wasm.simdEnabled(),
    hasWebgpu: wasm.hasWebgpu(),
    wasmBytes: wasmSize,
    threads,
    weightsBytes: wBytes.length,
    loadMs: performance.now() - t0,
    config: model.config,
    historyFrames: model.historyFrames,
    hasPhyre: typeof wasm.phyreTasks === "function",
    hasPhyreModel: false,
  };
}

async function webgpu() {
  if (models.webgpu) return { adapter: models.webgpuInfo };
  if (!wasm.hasWebgpu()) throw new Error("this build was made without the WebGPU backend");
  if (!self.navigator.gpu) throw new Error("this browser offers no WebGPU (navigator.gpu is missing)");
  const adapter = await self.navigator.gpu.requestAdapter({ powerPreference: "high-performance" });
  if (!adapter) throw new Error("WebGPU is present but offers no adapter");
  const info = adapter.info || {};
  const adapterInfo = {
    vendor: info.vendor || "",
    architecture: info.architecture || "",
    description: info.description || "",
    fallback: Boolean(adapter.isFallbackAdapter || info.isFallbackAdapter),
  };
  const model = await wasm.Model.loadWebgpu(weightsBytes, preset);
  models.webgpu = model;
  models.webgpuInfo = adapterInfo;
  return { adapter: adapterInfo };
}

function model(backend) {
  const m = models[backend];
  if (!m) throw new Error(`the ${backend} backend is not loaded`);
  return m;
}

/** SimB shot: the true video from the aimed start, the model's rollout from its first k frames. */
async function shot({ positions, velocities, steps, backend, predict = true, inputs = true }) {
  const m = model(backend);
  const k = m.historyFrames;
  const balls = positions.length / 2;
  const frames = k + steps;
  const truth = wasm.simbSimulate(Float32Array.from(positions), Float32Array.from(velocities), frames);
  const history = truth.subarray(0, k * balls * 2);
  const out = { truth, balls, steps, k, backend };
  if (predict) {
    const t0 = performance.now();
    out.prediction = await m.predictSimb(history, balls, steps);
    out.ms = performance.now() - t0;
  }
  const transfer = [truth.buffer];
  if (out.prediction) transfer.push(out.prediction.buffer);
  if (inputs) {
    out.inputs = [];
    for (let t = 0; t < k; t++) {
      const img = wasm.simbFrameRgba(truth.subarray(t * balls * 2, (t + 1) * balls * 2));
      out.inputs.push(img);
      transfer.push(img.buffer);
    }
  }
  return [out, transfer];
}

/** n timed SimB predictions (k frames encoded + `steps` rollout), after `warm` untimed ones. */
async function bench({ backend, n = 50, warm = 3, steps = 20, balls = 3, warmSteps = steps }) {
  const m = model(backend);
  const k = m.historyFrames;
  const times = [];
  let first = null;
  for (let i = 0; i < warm + n; i++) {
    // Measured runs use the same tables (seeds 1000...) whatever the warm-up, so backends'
    // first measured predictions can be compared.
    const seed = i < warm ? 900 + i : 1000 + i - warm;
    const scene = wasm.simbScene(balls, seed);
    const vel = new Float32Array(balls * 2);
    vel[2 * scene.cue] = scene.velocity[0];
    vel[2 * scene.cue + 1] = scene.velocity[1];
    const video = wasm.simbSimulate(Float32Array.from(scene.positions.flat()), vel, k);
    const t0 = performance.now();
    const st = i < warm ? warmSteps : steps;
    const p = await m.predictSimb(video, balls, st);
    const dt = performance.now() - t0;
    if (p.length !== st * balls * 2) throw new Error("bench: wrong prediction size");
    if (i === warm) first = p;
    if (i >= warm) times.push(dt);
  }
  return { backend, n, steps, balls, median_ms: median(times), min_ms: Math.min(...times), max_ms: Math.max(...times), times, first: first && Array.from(first) };
}

// PHYRE -----------------------------------------------------------------------------------------

const phyreModels = {}; // backend -> Model
let phyreInfo = null;

async function phyreLoad({ weightsUrl, backend = "cpu" }) {
  if (phyreModels[backend]) return phyreInfo;
  const href = new URL(weightsUrl, self.location.href).href;
  const bytes = await fetchBytes(href, "phyre weights");
  let m;
  try {
    m = backend === "webgpu" ? await wasm.Model.loadWebgpu(bytes, "") : wasm.Model.loadCpu(bytes, "");
  } catch (e) {
    throw new Error(`the PHYRE weights ${href} cannot be used: ${e.message ?? e}`);
  }
  const config = m.config;
  if (config.input_size !== 1 || config.input_width !== 128) throw new Error(`${href} holds a '${config.name}' model, not a PHYRE one`);
  phyreModels[backend] = m;
  phyreInfo = { config, weightsBytes: bytes.length };
  return phyreInfo;
}

async function phyreShot({ id, x, y, r, stride = 6, steps = 10, predict = true, backend = "cpu" }) {
  const sim = wasm.phyreSimulate(id, x, y, r, stride);
  const out = { sim };
  const m = phyreModels[backend] || phyreModels.cpu;
  if (predict && m && sim.status !== "invalid") {
    const t0 = performance.now();
    const p = await m.predictPhyre(id, x, y, r, steps);
    out.prediction = { boxes: p.boxes, masks: p.masks, mask_size: p.mask_size, score: p.score, objects: p.objects, ms: performance.now() - t0 };
    return [out, [p.boxes.buffer, p.masks.buffer]];
  }
  return out;
}

async function benchPhyre({ backend = "cpu", n = 20, warm = 2 }) {
  const m = phyreModels[backend];
  if (!m) throw new Error(`no PHYRE model on ${backend}`);
  const ids = wasm.phyreTasks().templates.map((t) => t.tasks[0]);
  const times = [];
  let first = null;
  for (let i = 0; i < warm + n; i++) {
    // As in `bench`: measured runs take the same tasks whatever the warm-up.
    const id = ids[(i < warm ? ids.length - 1 - i : i - warm) % ids.length];
    let a = null;
    for (let k = 0; k < 50 && !a; k++) {
      const c = [((k * 37) % 50) / 50 + 0.01, 0.9 - ((k * 13) % 40) / 100, 0.3];
      if (wasm.phyreBall(id, ...c).valid) a = c;
    }
    if (!a) continue;
    const t0 = performance.now();
    const p = await m.predictPhyre(id, a[0], a[1], a[2], 10);
    if (i >= warm) times.push(performance.now() - t0);
    if (i >= warm && !first) first = Array.from(p.boxes);
  }
  return { backend, n: times.length, median_ms: median(times), min_ms: Math.min(...times), max_ms: Math.max(...times), first };
}

// Solve with the model: the library's planning loop (PhyreSolver), one step per request, so the
// page can show progress and cancel between them.
let solver = null;

function phyreSolveStart({ id, n, backend = "cpu" }) {
  const m = phyreModels[backend] || phyreModels.cpu;
  if (!m) throw new Error("no PHYRE model is loaded");
  if (solver) solver.free();
  solver = null; // stays null if the new task has no candidate
  solver = new wasm.PhyreSolver(m, id, n);
  const c = solver.candidates();
  return [c, [c.buffer]];
}

function solving() {
  if (!solver) throw new Error("no task is being solved");
  return solver;
}

function phyreSolveScore({ batch }) {
  const scores = solving().scoreNext(batch);
  return [scores, [scores.buffer]];
}

// Planning a billiard shot: the CPU model scores the candidate strikes a batch at a time.
let planner = null;
function simbPlanStart({ positions, cue }) {
  if (!models.cpu) throw new Error("no SimB model is loaded");
  if (planner) planner.free();
  planner = null;
  planner = new wasm.SimbPlanner(models.cpu, Float32Array.from(positions), cue);
  const s = planner.strikes();
  return [s, [s.buffer]];
}
function planning() {
  if (!planner) throw new Error("no shot is being planned");
  return planner;
}

const OPS = {
  simbPlanStart,
  simbPlanPredict: ({ batch }) => planning().predictNext(batch),
  simbPlanRank: ({ goal }) => {
    const costs = planning().costs(goal);
    return [{ costs, best: planning().best(goal) ?? null }, [costs.buffer]];
  },
  phyreSolveStart,
  phyreSolveScore,
  phyreSolveAttempt: ({ attempts }) => solving().attemptNext(attempts) ?? null,
  phyreTasks: () => wasm.phyreTasks(),
  phyreThumbnail: ({ id }) => {
    const rgba = wasm.phyreThumbnail(id);
    return [rgba, [rgba.buffer]];
  },
  phyreScene: ({ id }) => wasm.phyreScene(id),
  phyreBall: ({ id, x, y, r }) => wasm.phyreBall(id, x, y, r),
  phyreShot,
  phyreLoad,
  benchPhyre,
  init,
  webgpu,
  scene: ({ balls, seed }) => wasm.simbScene(balls, seed >>> 0),
  shot,
  bench,
  hash: ({ balls, seed }) => wasm.simbTrajectoryHash(balls, seed >>> 0),
};

self.onmessage = async (ev) => {
  const { rid, op, args = {} } = ev.data || {};
  if (panicked) {
    post({ rid, ok: false, error: `the wasm module stopped after a panic: ${panicked}` });
    return;
  }
  const fn = OPS[op];
  if (!fn) {
    post({ rid, ok: false, error: `unknown request '${op}'` });
    return;
  }
  if (op !== "init" && !wasm) {
    post({ rid, ok: false, error: "the wasm module is not loaded" });
    return;
  }
  try {
    const r = await fn(args);
    if (Array.isArray(r) && r.length === 2 && Array.isArray(r[1])) post({ rid, ok: true, result: r[0] }, r[1]);
    else post({ rid, ok: true, result: r });
  } catch (e) {
    const msg = panicked ? `the wasm module panicked: ${panicked}` : e && e.message ? e.message : String(e);
    post({ rid, ok: false, error: msg });
  }
};

self.onunhandledrejection = (ev) => {
  post({ type: "panic", message: `unhandled: ${ev.reason && ev.reason.message ? ev.reason.message : ev.reason}` });
};
