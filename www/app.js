// The demo page: SimB billiards with live RPIN predictions. All compute runs in worker.js.
import { Engine, manifest, median, webgpuAvailable } from "./client.js";
import * as D from "./draw.js";
import { parseHash } from "./hash.js";
import { setupPhyre } from "./phyre.js";

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
const BENCH = params.has("bench"); // ?bench opens the benchmark page
if (BENCH) location.replace("bench.html" + location.search.replace(/[?&]bench(=[^&]*)?/, "?").replace(/\?$/, ""));

const MAX_SPEED = 8; // px/frame the page lets the cue reach (the paper's shots use 2..6)
const PULL_PER_SPEED = 4; // table pixels of pull-back per px/frame
const FPS = 20;

/** Everything the tests may read. */
const state = (window.rpinState = {
  ready: false,
  mode: "simb",
  backend: null,
  backendPref: "auto",
  cueBallPx: null,
  lastPrediction: null,
  lastTruth: null,
  error: null,
  notice: null,
  scene: null,
  phase: "loading",
  frame: 0,
  lastFrame: 0,
  playing: false,
  predictions: 0,
  draws: { truth: 0, prediction: 0 },
  timings: {},
  webgpu: null,
  plan: null, // the last planned shot: {goal, candidates, scored, chosen, success, measure, done, cancelled}
  planTarget: null, // Target State's ring: {ball, step, at: [x, y] table px, px: {x, y} canvas px}
});

const S = {
  info: null,
  scene: null,
  aim: [0, 0],
  steps: 20,
  preview: null, // latest live prediction while aiming
  shot: null, // the struck shot: truth + prediction
  frame: 0,
  playing: false,
  dragging: false,
  pull: null,
  modelColours: false,
  times: [],
};

// ---------------------------------------------------------------------------------------------
// Errors: every failure ends up in the banner.

function showError(msg) {
  const text = String(msg && msg.message ? msg.message : msg);
  state.error = text;
  $("error-text").textContent = text;
  $("error").classList.remove("notice");
  $("error").hidden = false;
  setProgress(null);
}
/** A non-fatal message in the same banner (the page stays usable). */
function showNotice(text) {
  state.notice = text;
  if (state.error) return;
  $("error-text").textContent = text;
  $("error").classList.add("notice");
  $("error").hidden = false;
}
$("error-reload").onclick = () => location.reload();
$("error-dismiss").onclick = () => {
  $("error").hidden = true;
};
window.addEventListener("error", (e) => showError(e.message || "script error"));
window.addEventListener("unhandledrejection", (e) => showError(e.reason || "unhandled rejection"));

function setProgress(p) {
  const box = $("loading");
  if (p === null) {
    box.classList.add("done");
    return;
  }
  box.classList.remove("done");
  $("progress-bar").style.width = `${Math.round(p.frac * 100)}%`;
  $("progress-text").textContent = p.text;
}

const loaded = { wasm: [0, 0], weights: [0, 0] };
function onProgress(m) {
  if (state.ready || !(m.what in loaded)) return; // later downloads report in their own panels
  loaded[m.what] = [m.loaded, m.total || m.loaded];
  const l = loaded.wasm[0] + loaded.weights[0];
  const t = Math.max(loaded.wasm[1], 1) + Math.max(loaded.weights[1], 1);
  const mb = (x) => (x / 1e6).toFixed(1);
  setProgress({
    frac: Math.min(1, l / t),
    text: `Loading wasm ${mb(loaded.wasm[0])}/${mb(loaded.wasm[1])} MB, weights ${mb(loaded.weights[0])}/${mb(loaded.weights[1])} MB`,
  });
}

const engine = new Engine({ onProgress, onFatal: showError });
let gpuEngine = null; // the worker that runs the WebGPU package, once started
const engineFor = (backend) => (backend === "webgpu" && gpuEngine ? gpuEngine : engine);

// ---------------------------------------------------------------------------------------------
// URL hash: mode, scene and shot.

function readHash() {
  return parseHash(location.hash, MAX_SPEED);
}

/** Names the link's unusable parts in the page (the rest of the link still applies). */
function reportBadHash(bad) {
  if (!bad.length) return;
  const h = new URLSearchParams(location.hash.slice(1));
  // Control characters (an encoded NUL) are shown as escapes, long values cut.
  const visible = (t, n) => {
    const e = t.replace(/[\u0000-\u001f\u007f]/g, (c) => `\\x${c.charCodeAt(0).toString(16).padStart(2, "0")}`);
    return e.length > n ? e.slice(0, n) + "…" : e;
  };
  const shown = bad.map((k) => `${visible(k, 20)}=${visible(h.get(k) || "", 24)}`);
  showNotice(`Ignored in the link: ${shown.join(", ")} (not a valid value).`);
}

let phyre = null; // the PHYRE tab, once the build has it
let phyreRun = false;
let simbShot = false;

function writeHash(withShot = simbShot) {
  simbShot = withShot;
  const h = new URLSearchParams();
  h.set("mode", state.mode);
  if (S.scene) {
    h.set("balls", S.scene.balls);
    h.set("seed", S.scene.seed);
  }
  h.set("steps", S.steps);
  if (withShot) h.set("v", `${S.aim[0].toFixed(3)},${S.aim[1].toFixed(3)}`);
  if (phyre) for (const [k, v] of Object.entries(phyre.hash(phyreRun))) h.set(k, v);
  const url = `${location.pathname}${location.search}#${h}`;
  if (url !== `${location.pathname}${location.search}${location.hash}`) history.replaceState(null, "", url);
}

// ---------------------------------------------------------------------------------------------
// Scene and shots.

function flatPositions(scene) {
  return scene.positions.flat();
}

function velocities() {
  const v = new Array(S.scene.balls * 2).fill(0);
  v[2 * S.scene.cue] = S.aim[0];
  v[2 * S.scene.cue + 1] = S.aim[1];
  return v;
}

async function newScene(balls, seed, v) {
  const scene = await engine.call("scene", { balls, seed });
  S.scene = scene;
  state.scene = { balls, seed, positions: scene.positions, cue: scene.cue };
  S.aim = v ? [...v] : [...scene.velocity];
  S.shot = null;
  S.preview = null;
  S.frame = 0;
  S.playing = false;
  state.phase = "aim";
  $("balls").value = String(balls);
  buildLegend();
  planScene();
  writeHash(false);
  requestPreview();
  redraw();
}

// Live predictions: at most one request in flight; the newest aim wins.
let inflight = false;
let wanted = null;
let previewSeq = 0;
function requestPreview() {
  if (!S.scene) return;
  wanted = { seq: ++previewSeq, aim: [...S.aim] };
  pump();
}
async function pump() {
  if (inflight || !wanted || engine.dead) return;
  const req = wanted;
  wanted = null;
  inflight = true;
  try {
    const scene = S.scene;
    const r = await engineFor(state.backend).call("shot", {
      positions: flatPositions(scene),
      velocities: velocities(),
      steps: S.steps,
      backend: state.backend,
    });
    if (scene === S.scene && state.phase === "aim") {
      S.preview = { ...r, aim: req.aim };
      noteTiming(r);
      redraw();
    }
  } catch (e) {
    showError(e);
  } finally {
    inflight = false;
    if (wanted) pump();
  }
}

let shotSeq = 0;
async function fire() {
  if (!S.scene || engine.dead) return;
  const speed = Math.hypot(S.aim[0], S.aim[1]);
  if (speed < 0.05) return;
  const seq = ++shotSeq;
  wanted = null;
  state.phase = "striking";
  writeHash(true);
  try {
    const scene = S.scene;
    const aim = [...S.aim];
    const r = await engineFor(state.backend).call("shot", {
      positions: flatPositions(scene),
      velocities: velocities(),
      steps: S.steps,
      backend: state.backend,
    });
    if (seq !== shotSeq || scene !== S.scene) return;
    S.shot = { ...r, aim };
    S.shot.errors = stepErrors(r);
    noteTiming(r);
    state.lastTruth = { aim, frames: r.k + r.steps, balls: r.balls, positions: Array.from(r.truth) };
    const meanErr = S.shot.errors.reduce((a, b) => a + b, 0) / S.shot.errors.length;
    $("stat-error").textContent = `${meanErr.toFixed(2)} px over ${r.steps} steps`;
    $("stat-shot").textContent = `ball ${scene.cue + 1}, ${Math.hypot(aim[0], aim[1]).toFixed(2)} px/frame at ${angleDeg(aim)}°`;
    state.phase = "shot";
    S.frame = 0;
    play(true);
  } catch (e) {
    showError(e);
  }
}

function angleDeg(v) {
  return ((Math.atan2(v[1], v[0]) * 180) / Math.PI).toFixed(0);
}

function stepErrors(r) {
  const { truth, prediction, balls, k, steps } = r;
  const out = [];
  for (let j = 0; j < steps; j++) {
    let s = 0;
    for (let b = 0; b < balls; b++) {
      const t = ((k + j) * balls + b) * 2;
      const p = (j * balls + b) * 2;
      s += Math.hypot(prediction[p] - truth[t], prediction[p + 1] - truth[t + 1]);
    }
    out.push(s / balls);
  }
  return out;
}

function noteTiming(r) {
  state.predictions++;
  state.lastPrediction = {
    aim: [...S.aim],
    backend: r.backend,
    ms: r.ms,
    steps: r.steps,
    balls: r.balls,
    positions: Array.from(r.prediction),
  };
  S.times.push(r.ms);
  if (S.times.length > 30) S.times.shift();
  $("stat-time").textContent = `${r.ms.toFixed(1)} ms (median ${median(S.times).toFixed(1)} ms, encode 4 + ${r.steps} steps)`;
  drawInputs(r.inputs);
}

function resetShot() {
  if (!S.scene) return;
  shotSeq++;
  S.shot = null;
  S.playing = false;
  S.frame = 0;
  state.phase = "aim";
  S.aim = [...S.scene.velocity];
  writeHash(false);
  requestPreview();
  redraw();
}

// ---------------------------------------------------------------------------------------------
// Planning a shot with the model (paper Table 4): the worker's SimbPlanner predicts the rollout
// of each of the 60 candidate strikes a batch at a time and ranks them for the goal; the best is
// then played in the simulator.

const PLAN_BATCH = 6;
const PLAN_WITHIN = 50; // Hitting: frames for the other balls to be set moving
const PLAN_PLAY_STEPS = 60; // rollout shown when the planned shot plays (covers frame 50)
const TARGET_REACHED_PX = 4; // plan::TARGET_REACHED_PX: one ball diameter
const PL = { goal: "hitting", ball: 1, step: 40, target: null, job: null, result: null, dragging: false };

function planGoal() {
  if (PL.goal === "hitting") return { kind: "hitting", within: PLAN_WITHIN };
  return { kind: "target", at: [[PL.ball, PL.target]], step: PL.step };
}

/** A new table (or goal): the ball choices and a target ring beside the chosen ball. */
function planScene() {
  const sc = S.scene;
  if (!sc) return;
  const sel = $("plan-ball");
  sel.textContent = "";
  for (let b = 0; b < sc.balls; b++) {
    if (b === sc.cue) continue;
    const o = document.createElement("option");
    o.value = String(b);
    o.textContent = `ball ${b + 1}`;
    sel.append(o);
  }
  if (PL.ball === sc.cue || PL.ball >= sc.balls) PL.ball = sc.cue === 0 ? 1 : 0;
  sel.value = String(PL.ball);
  placeTarget();
  planCleared();
}

function placeTarget() {
  const sc = S.scene;
  const p = sc.positions[PL.ball];
  // Towards the table's centre, where a strike can push it.
  const dx = sc.width / 2 - p[0];
  const dy = sc.height / 2 - p[1];
  const d = Math.hypot(dx, dy) || 1;
  const far = Math.min(12, d);
  PL.target = clampTarget([p[0] + (dx / d) * far, p[1] + (dy / d) * far]);
}

function clampTarget([x, y]) {
  const sc = S.scene;
  const r = sc.radius[PL.ball];
  return [Math.min(sc.width - r, Math.max(r, x)), Math.min(sc.height - r, Math.max(r, y))];
}

function planCleared() {
  PL.result = null;
  $("plan-legend").hidden = true;
  if (!PL.job) $("plan-status").textContent = "";
  $("plan-target").hidden = PL.goal !== "target";
  updateTargetState();
  redraw();
}

function updateTargetState() {
  const sc = S.scene;
  if (!sc || PL.goal !== "target" || !PL.target) {
    state.planTarget = null;
    return;
  }
  const rect = $("table").getBoundingClientRect();
  const [x, y] = PL.target;
  state.planTarget = { ball: PL.ball, step: PL.step, at: [x, y], px: { x: (x / sc.width) * rect.width, y: (y / sc.height) * rect.height } };
}

function planVerdict(best, goal, costs) {
  const strike = `strike ${best.candidate + 1} of ${costs.length} (${Math.hypot(...best.strike).toFixed(0)} px/frame at ${angleDeg(best.strike)}°)`;
  if (goal.kind === "hitting") {
    return best.success
      ? `The model's best ${strike} set every other ball moving within ${goal.within} frames in the simulator: success.`
      : `The model's best ${strike} left a ball still (it moved ${best.measure.toFixed(1)} px) within ${goal.within} frames in the simulator: failure.`;
  }
  const said = `the model predicted ${costs[best.candidate].toFixed(1)} px`;
  const how = `ball ${PL.ball + 1} came within ${best.measure.toFixed(1)} px of the target near frame ${goal.step} (${said})`;
  return best.success ? `With the model's best ${strike}, ${how}: success (within ${TARGET_REACHED_PX} px).` : `With the model's best ${strike}, ${how}: missed (more than ${TARGET_REACHED_PX} px).`;
}

async function planShot() {
  if (!S.scene || PL.job || engine.dead) return;
  backToAim();
  const scene = S.scene;
  const goal = planGoal();
  const job = (PL.job = { cancelled: false });
  const st = (state.plan = { goal, candidates: 0, scored: 0, chosen: null, success: null, measure: null, done: false, cancelled: false, ms: 0 });
  const bar = $("plan-progress");
  const status = $("plan-status");
  const controlsDone = D.jobControls($("plan"), $("plan-cancel"), bar);
  PL.result = null;
  const t0 = performance.now();
  try {
    const strikes = await engine.call("simbPlanStart", { positions: flatPositions(scene), cue: scene.cue });
    st.candidates = strikes.length / 2;
    bar.max = st.candidates;
    while (st.scored < st.candidates) {
      if (job.cancelled || scene !== S.scene) {
        st.cancelled = true;
        status.textContent = `Cancelled after ${st.scored} of ${st.candidates} strikes.`;
        return;
      }
      status.textContent = `Predicting the rollouts of the candidate strikes: ${st.scored} of ${st.candidates}…`;
      st.scored = await engine.call("simbPlanPredict", { batch: PLAN_BATCH });
      bar.value = st.scored;
    }
    const { costs, best } = await engine.call("simbPlanRank", { goal });
    st.ms = performance.now() - t0;
    if (scene !== S.scene || !best) return;
    PL.result = { scene, strikes, costs, chosen: best.candidate };
    st.costs = Array.from(costs);
    st.chosen = { candidate: best.candidate, strike: best.strike };
    st.success = best.success;
    st.measure = best.measure;
    $("plan-legend").hidden = false;
    if (S.steps < PLAN_PLAY_STEPS) {
      S.steps = PLAN_PLAY_STEPS;
      $("steps").value = String(PLAN_PLAY_STEPS);
    }
    S.aim = [...best.strike];
    await fire();
    status.textContent = `${planVerdict(best, goal, costs)} Scored in ${(st.ms / 1000).toFixed(1)} s.`;
    st.done = true;
  } catch (e) {
    showError(e);
  } finally {
    PL.job = null;
    controlsDone();
    $("plan").disabled = false;
  }
}

$("plan").onclick = () => planShot().catch(showError);
$("plan-cancel").onclick = () => {
  if (PL.job) PL.job.cancelled = true;
};
$("plan-goal").onchange = () => {
  PL.goal = $("plan-goal").value;
  planCleared();
};
$("plan-ball").onchange = () => {
  PL.ball = Number($("plan-ball").value);
  placeTarget();
  planCleared();
};
$("plan-step").onchange = () => {
  const v = Math.round(Number($("plan-step").value));
  PL.step = Number.isFinite(v) ? Math.min(50, Math.max(10, v)) : 40;
  $("plan-step").value = String(PL.step);
  planCleared();
};

/** The plan's overlay: the candidate strikes by score, and Target State's ring. */
function drawPlan(ctx, sc, s, col) {
  const p = PL.result;
  if (p && p.scene === sc) {
    // Faded once the balls move away from where the strikes start.
    ctx.globalAlpha = state.phase === "shot" && S.frame > 0 ? 0.35 : 1;
    D.strikeArrows(ctx, sc.positions[sc.cue], p.strikes, p.costs, p.chosen, s);
    ctx.globalAlpha = 1;
  }
  if (PL.goal === "target" && PL.target) {
    D.target(ctx, PL.target[0], PL.target[1], sc.radius[PL.ball], s, col(PL.ball), `ball ${PL.ball + 1} at frame ${PL.step}`);
  }
}

function onTarget(pt) {
  if (PL.goal !== "target" || !PL.target || PL.job) return false;
  return Math.hypot(pt[0] - PL.target[0], pt[1] - PL.target[1]) <= S.scene.radius[PL.ball] + 2.5;
}

// ---------------------------------------------------------------------------------------------
// Playback.

let lastTick = 0;
function play(fromStart) {
  if (!S.shot) return;
  const last = S.shot.k + S.shot.steps - 1;
  if (fromStart || S.frame >= last) S.frame = 0;
  S.playing = true;
  state.playing = true;
  state.frame = S.frame;
  state.lastFrame = last;
  lastTick = performance.now();
  $("play").textContent = "❚❚";
  $("play").setAttribute("aria-label", "Pause");
  requestAnimationFrame(tick);
}
function saveClip() {
  if (!S.shot) {
    showNotice("Strike a ball first: a clip holds a shot.");
    return;
  }
  state.clip = { saving: true };
  D.saveClip($("table"), () => play(true), () => S.playing, state.clip)
    .catch(showError)
    .finally(() => (state.clip.saving = false));
}
function pause() {
  S.playing = false;
  state.playing = false;
  $("play").textContent = "▶";
  $("play").setAttribute("aria-label", "Play");
}
function tick(now) {
  if (!S.playing || !S.shot) return;
  const last = S.shot.k + S.shot.steps - 1;
  if (now - lastTick >= 1000 / FPS) {
    lastTick = now;
    S.frame = Math.min(last, S.frame + 1);
    state.frame = S.frame;
    redraw();
    if (S.frame >= last) {
      pause();
      return;
    }
  }
  requestAnimationFrame(tick);
}

// ---------------------------------------------------------------------------------------------
// Drawing.

const redraw = D.onNextFrame(drawTable, showError);

function drawTable() {
  const canvas = $("table");
  const { ctx, w } = D.fit(canvas);
  const sc = S.scene;
  const s = w / (sc ? sc.width : 64);
  D.table(ctx, w);
  if (!sc) return;
  const n = sc.balls;
  const col = (k) => D.ballCss(sc, k, S.modelColours);
  const r = sc.radius;
  const scrub = $("scrub");
  drawPlan(ctx, sc, s, col);
  if (S.shot && state.phase === "shot") {
    const { truth, prediction, k } = S.shot;
    const f = S.frame;
    const start = truth.subarray((k - 1) * n * 2, k * n * 2);
    for (let b = 0; b < n; b++) D.truthPath(ctx, truth, n, b, f, s, col(b));
    if (f >= k) for (let b = 0; b < n; b++) D.predPath(ctx, start, prediction, n, b, f - k, s, col(b));
    state.draws.truth++;
    if (f >= k) state.draws.prediction++;
    for (let b = 0; b < n; b++) {
      const x = truth[(f * n + b) * 2];
      const y = truth[(f * n + b) * 2 + 1];
      D.ball(ctx, x, y, r[b], s, col(b), String(b + 1), { cue: b === sc.cue && f === 0 });
    }
    if (f >= k) {
      const j = f - k;
      for (let b = 0; b < n; b++) D.ghost(ctx, prediction[(j * n + b) * 2], prediction[(j * n + b) * 2 + 1], r[b], s, col(b), String(b + 1));
    }
    scrub.max = String(k + S.shot.steps - 1);
    scrub.value = String(f);
    $("frame-label").textContent = f < k ? `frame ${f} (input)` : `frame ${f}, step ${f - k + 1}`;
    D.errorChart($("errors"), S.shot.errors, f, k);
  } else {
    // Aiming: the table at rest, the aim, and the newest live prediction.
    const p = S.preview;
    if (p && p.prediction) {
      const { truth, prediction, k, steps } = p;
      const start = truth.subarray((k - 1) * n * 2, k * n * 2);
      for (let b = 0; b < n; b++) D.truthPath(ctx, truth, n, b, k - 1, s, "rgba(255,255,255,0.35)");
      for (let b = 0; b < n; b++) D.predPath(ctx, start, prediction, n, b, steps - 1, s, col(b));
      state.draws.prediction++;
    }
    for (let b = 0; b < n; b++) D.ball(ctx, sc.positions[b][0], sc.positions[b][1], r[b], s, col(b), String(b + 1), { cue: b === sc.cue });
    D.aim(ctx, sc.positions[sc.cue], S.aim, MAX_SPEED, S.pull, s, S.dragging);
    scrub.max = "0";
    scrub.value = "0";
    $("frame-label").textContent = "aiming";
    D.errorChart($("errors"), null, 0, 0);
  }
  updateCuePx();
  updateTargetState();
}

function updateCuePx() {
  const sc = S.scene;
  if (!sc) return;
  const rect = $("table").getBoundingClientRect();
  const c = sc.positions[sc.cue];
  state.cueBallPx = { x: (c[0] / sc.width) * rect.width, y: (c[1] / sc.height) * rect.height };
}

function drawInputs(inputs) {
  if (!inputs || !inputs.length) return;
  const canvas = $("inputs");
  const { ctx, w, h } = D.fit(canvas);
  ctx.clearRect(0, 0, w, h);
  const gap = 6;
  const size = Math.min((w - gap * (inputs.length - 1)) / inputs.length, h - 14);
  ctx.imageSmoothingEnabled = false;
  const tmp = new OffscreenCanvas(64, 64);
  const tctx = tmp.getContext("2d");
  inputs.forEach((img, t) => {
    tctx.putImageData(new ImageData(new Uint8ClampedArray(img), 64, 64), 0, 0);
    const x = t * (size + gap);
    ctx.drawImage(tmp, x, 0, size, size);
    ctx.strokeStyle = "#323743";
    ctx.strokeRect(x + 0.5, 0.5, size - 1, size - 1);
    ctx.fillStyle = "#9aa0ad";
    ctx.font = "11px system-ui, sans-serif";
    ctx.fillText(`t=${t}`, x + 2, size + 11);
  });
}

function buildLegend() {
  const box = $("legend");
  box.textContent = "";
  const sc = S.scene;
  if (!sc) return;
  const add = (label, colour, k, predicted) => {
    const span = document.createElement("span");
    span.className = "key";
    const c = document.createElement("canvas");
    span.append(c, document.createTextNode(label));
    box.append(span);
    requestAnimationFrame(() => D.swatch(c, colour, k, predicted));
  };
  add("true path", "#e8e9ed", 0, false);
  add("predicted (dashed)", "#e8e9ed", 0, true);
  for (let b = 0; b < sc.balls; b++) add(`ball ${b + 1}${b === sc.cue ? " (cue)" : ""}`, D.ballCss(sc, b, S.modelColours), b, true);
}

// ---------------------------------------------------------------------------------------------
// Input: pointer (mouse, touch, pen) and keyboard.

function tablePoint(ev) {
  const rect = $("table").getBoundingClientRect();
  return [((ev.clientX - rect.left) / rect.width) * S.scene.width, ((ev.clientY - rect.top) / rect.height) * S.scene.height];
}

function aimFromPull(pt) {
  const c = S.scene.positions[S.scene.cue];
  const dx = c[0] - pt[0];
  const dy = c[1] - pt[1];
  const d = Math.hypot(dx, dy);
  const speed = Math.min(MAX_SPEED, d / PULL_PER_SPEED);
  S.aim = d < 1e-6 ? [0, 0] : [(dx / d) * speed, (dy / d) * speed];
}

function backToAim() {
  if (state.phase !== "aim") {
    shotSeq++;
    pause();
    S.shot = null;
    state.phase = "aim";
  }
}

const canvas = $("table");
canvas.addEventListener("pointerdown", (ev) => {
  if (!state.ready || !S.scene) return;
  ev.preventDefault();
  canvas.focus({ preventScroll: true });
  canvas.setPointerCapture(ev.pointerId);
  if (onTarget(tablePoint(ev))) {
    PL.dragging = true;
    return;
  }
  backToAim();
  S.dragging = true;
  S.pull = tablePoint(ev);
  aimFromPull(S.pull);
  $("hint").classList.add("gone");
  requestPreview();
  redraw();
});
canvas.addEventListener("pointermove", (ev) => {
  if (PL.dragging) {
    PL.target = clampTarget(tablePoint(ev));
    PL.result = null;
    redraw();
    return;
  }
  if (!S.dragging) return;
  S.pull = tablePoint(ev);
  aimFromPull(S.pull);
  requestPreview();
  redraw();
});
canvas.addEventListener("pointerup", (ev) => {
  if (PL.dragging) {
    PL.dragging = false;
    if (canvas.hasPointerCapture(ev.pointerId)) canvas.releasePointerCapture(ev.pointerId);
    planCleared();
    return;
  }
  if (!S.dragging) return;
  S.dragging = false;
  S.pull = null;
  if (canvas.hasPointerCapture(ev.pointerId)) canvas.releasePointerCapture(ev.pointerId);
  fire();
  redraw();
});
canvas.addEventListener("pointercancel", () => {
  S.dragging = false;
  PL.dragging = false;
  S.pull = null;
  redraw();
});

document.addEventListener("keydown", (ev) => {
  if (!state.ready || !S.scene || state.mode !== "simb") return;
  const tag = ev.target && ev.target.tagName;
  if (["INPUT", "SELECT", "TEXTAREA", "BUTTON"].includes(tag) && ev.target !== canvas) return;
  const speed = Math.hypot(S.aim[0], S.aim[1]);
  let ang = Math.atan2(S.aim[1], S.aim[0]);
  let sp = speed;
  const step = ev.shiftKey ? Math.PI / 180 : (5 * Math.PI) / 180;
  switch (ev.key) {
    case "ArrowLeft":
      ang -= step;
      break;
    case "ArrowRight":
      ang += step;
      break;
    case "ArrowUp":
      sp = Math.min(MAX_SPEED, sp + (ev.shiftKey ? 0.05 : 0.25));
      break;
    case "ArrowDown":
      sp = Math.max(0, sp - (ev.shiftKey ? 0.05 : 0.25));
      break;
    case "Enter":
    case " ":
      ev.preventDefault();
      fire();
      return;
    case "r":
    case "R":
      ev.preventDefault();
      resetShot();
      return;
    default:
      return;
  }
  ev.preventDefault();
  if (speed < 1e-6 && sp < 1e-6) sp = 3;
  backToAim();
  S.aim = [Math.cos(ang) * sp, Math.sin(ang) * sp];
  $("hint").classList.add("gone");
  requestPreview();
  redraw();
});

// ---------------------------------------------------------------------------------------------
// Controls.

$("balls").onchange = () => newScene(Number($("balls").value), S.scene ? S.scene.seed : 0).catch(showError);
$("steps").onchange = () => {
  S.steps = Number($("steps").value);
  if (state.phase === "shot") fire();
  else {
    writeHash(false);
    requestPreview();
  }
};
$("new-table").onclick = () => newScene(Number($("balls").value), (Math.random() * 2 ** 32) >>> 0).catch(showError);
$("replay").onclick = () => (S.shot ? play(true) : fire());
$("reset").onclick = resetShot;
$("save-clip").onclick = saveClip;
$("play").onclick = () => {
  if (!S.shot) return fire();
  if (S.playing) pause();
  else play(false);
};
$("scrub").oninput = () => {
  if (!S.shot) return;
  pause();
  S.frame = Number($("scrub").value);
  redraw();
};
$("share").onclick = async () => {
  writeHash(Boolean(S.shot));
  try {
    await navigator.clipboard.writeText(location.href);
    $("share").textContent = "Link copied";
  } catch {
    $("share").textContent = "Link is in the address bar";
  }
  setTimeout(() => ($("share").textContent = "Copy link"), 1800);
};
$("model-colours").onchange = () => {
  S.modelColours = $("model-colours").checked;
  buildLegend();
  redraw();
};
$("backend").onchange = () => chooseBackend($("backend").value).catch(showError);
window.addEventListener("hashchange", () => applyHash().catch(showError));
new ResizeObserver(() => {
  redraw();
  if (S.preview || S.shot) drawInputs((S.shot || S.preview).inputs);
}).observe(canvas);

for (const tab of document.querySelectorAll(".tabs button")) {
  tab.onclick = () => setMode(tab.dataset.mode, readHash()).catch(showError);
}

async function setMode(mode, h = {}) {
  if (mode === "phyre" && !phyre) return;
  if (mode !== "phyre" && mode !== "simb") return;
  state.mode = mode;
  for (const tab of document.querySelectorAll(".tabs button")) tab.setAttribute("aria-selected", String(tab.dataset.mode === mode));
  $("mode-simb").hidden = mode !== "simb";
  $("mode-phyre").hidden = mode !== "phyre";
  writeHash();
  if (mode === "phyre") await phyre.activate(h);
  else redraw();
}

// ---------------------------------------------------------------------------------------------
// Backends: the CPU model loads first; WebGPU is tried in the background.

const backendInfo = { cpu: { ok: true }, webgpu: null };

function showBackend() {
  const b = state.backend;
  let text = b === "webgpu" ? "WebGPU" : "CPU (wasm";
  if (b === "cpu") {
    const threads = S.info && S.info.threads > 1 ? `, ${S.info.threads} threads` : "";
    text += `${S.info && S.info.simd ? " SIMD128" : ""}${threads})`;
  }
  const a = backendInfo.webgpu && backendInfo.webgpu.adapter;
  if (b === "webgpu" && a) text += ` on ${a.description || a.vendor || "an adapter"}${a.fallback ? " (software)" : ""}`;
  $("stat-backend").textContent = text;
  state.backendPref = $("backend").value;
}

let buildInfo = null; // pkg/build.json

/** Starts the WebGPU worker and model once; `{ok, adapter, why}`. */
async function tryWebgpu() {
  if (backendInfo.webgpu) return backendInfo.webgpu;
  let info;
  try {
    const where = buildInfo && buildInfo.webgpu;
    if (!where) throw new Error("this build has no WebGPU package");
    const avail = await webgpuAvailable();
    if (!avail.ok) throw new Error(avail.why);
    if (where === "pkg") gpuEngine = engine;
    else {
      let failed = null;
      gpuEngine = new Engine({
        pkg: where,
        onFatal: (m) => {
          failed = m;
          gpuFailed(m);
        },
      });
      await gpuEngine.call("init", { weightsUrl: weightsUrl(), presetName: "simb" });
      if (failed) throw new Error(failed);
    }
    const r = await gpuEngine.call("webgpu");
    info = { ok: true, adapter: r.adapter };
  } catch (e) {
    info = { ok: false, why: e.message };
    if (gpuEngine && gpuEngine !== engine) gpuEngine.terminate();
    gpuEngine = null;
  }
  backendInfo.webgpu = info;
  state.webgpu = info;
  return info;
}

/** The WebGPU worker died (a panic, a lost device): carry on with the CPU. */
function gpuFailed(message) {
  backendInfo.webgpu = { ok: false, why: message };
  state.webgpu = backendInfo.webgpu;
  if (gpuEngine && gpuEngine !== engine) gpuEngine.terminate(message);
  gpuEngine = null;
  if (state.backend === "webgpu") {
    state.backend = "cpu";
    showBackend();
    showNotice(`The WebGPU backend stopped (${message}); the CPU backend takes over.`);
    if (state.phase === "shot") fire();
    else requestPreview();
  }
}

async function chooseBackend(pref) {
  state.backendPref = pref;
  const note = $("backend-note");
  if (pref === "cpu") {
    state.backend = "cpu";
    note.textContent = "";
  } else {
    note.textContent = "Starting WebGPU…";
    const g = await tryWebgpu();
    if (!g.ok) {
      state.backend = "cpu";
      note.textContent = `WebGPU is not available here (${g.why}); using the CPU.`;
      if (pref === "webgpu") showNotice(`WebGPU was asked for but is unavailable: ${g.why}. The CPU backend is used instead.`);
    } else if (pref === "webgpu") {
      state.backend = "webgpu";
      note.textContent = "WebGPU in use. Its first prediction compiles the shaders and takes longer.";
    } else if (g.adapter.fallback) {
      state.backend = "cpu";
      note.textContent = "This browser's WebGPU adapter is a software one (no GPU); the CPU backend is faster. Pick WebGPU to try it anyway.";
    } else {
      // A real GPU: compile the shaders on a short rollout, time a full one, keep the faster.
      note.textContent = "Timing WebGPU…";
      try {
        await gpuEngine.call("bench", { backend: "webgpu", n: 0, warm: 1, steps: 2 });
        const gms = (await gpuEngine.call("bench", { backend: "webgpu", n: 2, warm: 0 })).median_ms;
        const cms = S.times.length ? median(S.times) : (await engine.call("bench", { backend: "cpu", n: 2, warm: 1 })).median_ms;
        g.ms = gms;
        state.backend = gms < cms ? "webgpu" : "cpu";
        note.textContent = `Auto picked the faster backend: WebGPU ${gms.toFixed(0)} ms, CPU ${cms.toFixed(0)} ms per prediction.`;
      } catch (e) {
        state.backend = "cpu";
        note.textContent = `WebGPU failed (${e.message}); using the CPU.`;
      }
    }
  }
  showBackend();
  if (state.phase === "shot") fire();
  else requestPreview();
}

/** Test hook: the current aim's prediction on one backend (flat centres). */
window.rpinTest = {
  async predict(backend) {
    const r = await engineFor(backend).call("shot", { positions: flatPositions(S.scene), velocities: velocities(), steps: S.steps, backend, inputs: false });
    return { backend: r.backend, ms: r.ms, positions: Array.from(r.prediction) };
  },
};

// ---------------------------------------------------------------------------------------------
// Start.

async function applyHash() {
  const h = readHash();
  reportBadHash(h.bad);
  if (h.steps) {
    S.steps = h.steps;
    $("steps").value = String(h.steps);
  }
  const balls = h.balls || (S.scene ? S.scene.balls : 3);
  const seed = h.seed ?? (S.scene ? S.scene.seed : (Math.random() * 2 ** 32) >>> 0);
  const same = S.scene && S.scene.balls === balls && S.scene.seed === seed;
  const sameShot = same && h.v && S.shot && S.shot.aim[0].toFixed(3) === h.v[0].toFixed(3) && S.shot.aim[1].toFixed(3) === h.v[1].toFixed(3);
  if (sameShot) return;
  if (!same) await newScene(balls, seed, h.v);
  if (h.v) {
    S.aim = [...h.v];
    await fire();
  }
  if (h.mode === "phyre" || state.mode === "phyre") await setMode(h.mode || state.mode, h);
  else if (h.mode && h.mode !== state.mode) await setMode(h.mode, h);
}

function weightsUrl() {
  return params.get("weights") || (buildInfo && buildInfo.weights && buildInfo.weights.simb) || "./weights/simb.safetensors";
}

async function main() {
  if (BENCH) return;
  const t0 = performance.now();
  setProgress({ frac: 0, text: "Starting the compute worker…" });
  buildInfo = await manifest();
  const info = await engine.call("init", { weightsUrl: weightsUrl(), presetName: "simb", threads: buildInfo && buildInfo.threads });
  buildInfo = buildInfo || { webgpu: info.hasWebgpu ? "pkg" : null };
  S.info = info;
  state.timings.initMs = performance.now() - t0;
  state.backend = "cpu";
  setProgress(null);
  $("stat-model").textContent = `${info.config.name}, k=${info.historyFrames}, ${(info.weightsBytes / 1e6).toFixed(1)} MB weights`;
  $("footer-info").textContent = `rpin ${info.version} · wasm ${(info.wasmBytes / 1e6).toFixed(2)} MB · SIMD128 ${info.simd ? "on" : "off"} · ${info.threads > 1 ? `${info.threads} threads` : "one thread"}`;
  const phyreTab = $("tab-phyre");
  phyreTab.disabled = !info.hasPhyre;
  phyreTab.title = info.hasPhyre ? "" : "The PHYRE sandbox is not part of this build yet";
  if (info.hasPhyre) {
    phyre = setupPhyre({
      engine,
      state,
      showError,
      showNotice,
      params,
      buildInfo: () => buildInfo,
      onHash: (withRun) => {
        phyreRun = withRun;
        writeHash();
      },
    });
  }
  const pref = ["cpu", "webgpu", "auto"].includes(params.get("backend")) ? params.get("backend") : "auto";
  $("backend").value = pref;
  showBackend();
  await applyHash();
  if (!S.scene) await newScene(3, (Math.random() * 2 ** 32) >>> 0);
  state.ready = true;
  state.timings.readyMs = performance.now() - t0;
  state.timings.sinceNavigationMs = performance.now();
  if (pref !== "cpu") await chooseBackend(pref);
  else $("backend-note").textContent = "CPU chosen in the URL.";
}

main().catch(showError);
