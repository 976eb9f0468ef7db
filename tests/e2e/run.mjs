// Browser test of the page: headless system Chromium driven by playwright-core.
//
//   node tests/e2e/run.mjs            (after scripts/build-web.sh; tests/e2e needs `npm ci`)
//
// Runs twice: with --enable-unsafe-webgpu (the WebGPU backend, on a software adapter here)
// and with --disable-gpu (the CPU fallback must take over by itself). Screenshots go to
// tests/e2e/out/. Exits non-zero on the first failed check.
import { spawn, execFileSync } from "node:child_process";
import { copyFileSync, existsSync, mkdirSync, mkdtempSync, readdirSync, readFileSync, writeFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";

const here = dirname(fileURLToPath(import.meta.url));
const repo = join(here, "..", "..");
const out = join(here, "out");
mkdirSync(out, { recursive: true });
const started = Date.now();
const log = (...a) => console.log(`[${((Date.now() - started) / 1000).toFixed(1)}s]`, ...a);
const results = { runs: {} };

function fail(msg) {
  throw new Error(msg);
}
function check(cond, msg) {
  if (!cond) fail(msg);
  log("ok", msg);
}

// ---------------------------------------------------------------------------------------------
// Server: www/serve.mjs on a free port. Without trained SimB weights, the parity fixture's weights
// (same architecture, untrained) stand in.

async function startServer() {
  const env = { ...process.env };
  const dir = mkdtempSync(join(tmpdir(), "rpin-weights-"));
  const trained = join(repo, "weights", "simb.safetensors");
  if (existsSync(trained)) copyFileSync(trained, join(dir, "simb.safetensors"));
  else {
    copyFileSync(join(repo, "tests", "fixtures", "simb_seed0", "weights.safetensors"), join(dir, "simb.safetensors"));
    log("weights/simb.safetensors is absent: serving the untrained fixture weights instead");
  }
  // The PHYRE checks use the shipped weights. Only where weights/phyre.safetensors is missing
  // does an untrained model stand in (served as weights/phyre-test.safetensors), and under
  // CI=true a missing file fails, as a missing fixture fails the Rust tests there.
  let phyre = { url: "weights/phyre.safetensors", trained: existsSync(join(repo, "weights", "phyre.safetensors")) };
  if (!phyre.trained) {
    if (process.env.CI === "true") fail("weights/phyre.safetensors is missing: under CI=true the browser test needs the shipped PHYRE weights");
    const pkg = await import(join(repo, "pkg", "rpin.js"));
    await pkg.default({ module_or_path: readFileSync(join(repo, "pkg", "rpin_bg.wasm")) });
    writeFileSync(join(dir, "phyre-test.safetensors"), pkg.untrainedWeights("phyre-small", 1));
    phyre = { url: "weights/phyre-test.safetensors", trained: false };
    log("weights/phyre.safetensors is absent: an untrained phyre-small model stands in for the PHYRE checks");
  }
  for (const f of readdirSync(join(repo, "weights")).filter((f) => f.endsWith(".safetensors") && !existsSync(join(dir, f)))) copyFileSync(join(repo, "weights", f), join(dir, f));
  env.RPIN_WEIGHTS_DIR = dir;
  const child = spawn(process.execPath, [join(repo, "www", "serve.mjs"), "0"], { env, stdio: ["ignore", "pipe", "inherit"] });
  const url = await new Promise((ok, no) => {
    let buf = "";
    const timer = setTimeout(() => no(new Error("server did not start")), 10000);
    child.stdout.on("data", (d) => {
      buf += d;
      const m = /listening (http:\/\/\S+)/.exec(buf);
      if (m) {
        clearTimeout(timer);
        ok(m[1]);
      }
    });
    child.on("exit", (c) => no(new Error(`server exited with ${c}`)));
  });
  return { child, url, phyre };
}

// ---------------------------------------------------------------------------------------------

const chromiumPath = (() => {
  try {
    return execFileSync("which", ["chromium"], { encoding: "utf8" }).trim();
  } catch {
    fail("chromium is not installed (apt-get install -y chromium)");
  }
})();
const BASE_FLAGS = ["--headless", "--no-sandbox", "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"];

async function canvasHash(page, id) {
  return page.evaluate((id) => {
    const c = document.getElementById(id);
    const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
    let h = 2166136261;
    for (let i = 0; i < d.length; i += 4) h = Math.imul(h ^ (d[i] | (d[i + 1] << 8) | (d[i + 2] << 16)), 16777619);
    return h >>> 0;
  }, id);
}

async function waitReady(page, timeout = 30000) {
  await page.waitForFunction(() => window.rpinState && (window.rpinState.ready || window.rpinState.error), null, { timeout });
  const s = await page.evaluate(() => window.rpinState);
  if (s.error) fail(`page error: ${s.error}`);
  return s;
}

function watchConsole(page, name) {
  const errors = [];
  page.on("console", (m) => {
    if (m.type() === "error") errors.push(`${name}: console.error: ${m.text()}`);
  });
  page.on("pageerror", (e) => errors.push(`${name}: page error: ${e.message}`));
  return errors;
}

// The task the shipped PHYRE model must solve from the page (see phyreChecks).
const SOLVE_TASK = "00002:139";
const SOLVE_WITHIN = 5;

async function phyreChecks(context, name, r) {
  let page = await context.newPage();
  const errors = watchConsole(page, `${name}/phyre`);
  const task = "00002:026";
  await page.goto(`${server.url}?phyre_weights=${server.phyre.url}#mode=phyre&task=${task}`);
  await waitReady(page);
  await page.waitForFunction(() => window.rpinState.phyre && window.rpinState.phyre.ready, null, { timeout: 30000 });
  check(await page.evaluate(() => window.rpinState.mode === "phyre" && window.rpinState.phyre.taskId), `PHYRE tab opens task ${task} from the URL`);
  const box = await page.locator("#phyre-canvas").boundingBox();
  const hashBefore = await canvasHash(page, "phyre-canvas");
  // Press high up in the scene (usually free), drag a little, release: the run starts.
  let placed = false;
  for (const [fx, fy] of [[0.5, 0.12], [0.3, 0.1], [0.7, 0.1], [0.2, 0.25], [0.8, 0.25], [0.5, 0.3]]) {
    await page.mouse.move(box.x + fx * box.width, box.y + fy * box.height);
    await page.mouse.down();
    await page.mouse.move(box.x + fx * box.width + 6, box.y + fy * box.height + 3, { steps: 3 });
    await page.waitForFunction(() => window.rpinState.phyre.valid !== null, null, { timeout: 10000 });
    await page.waitForTimeout(150);
    const valid = await page.evaluate(() => window.rpinState.phyre.valid);
    await page.mouse.up();
    if (valid) {
      placed = true;
      break;
    }
  }
  check(placed, "PHYRE: the red ball is placed by dragging");
  await page.waitForFunction(() => window.rpinState.phyre.lastSim, null, { timeout: 60000 });
  await page.waitForTimeout(2500);
  const ps = await page.evaluate(() => window.rpinState.phyre);
  check(["solved", "not solved"].includes(ps.lastSim.status) && ps.lastSim.boxes.length > 1, `PHYRE: simulated (${ps.lastSim.status}, ${ps.lastSim.steps} steps)`);
  const pred = ps.lastPrediction;
  check(pred && pred.boxes.length > 0 && pred.boxes.every(Number.isFinite) && pred.score >= 0 && pred.score <= 1, `PHYRE: predicted boxes and a success probability (${server.phyre.trained ? "shipped" : "untrained"} model, ${pred && pred.ms.toFixed(0)} ms, score ${pred && pred.score.toFixed(2)})`);
  r.phyreMs = ps.lastPrediction.ms;
  const verdict = await page.textContent("#phyre-verdict");
  // The verdict in words: what the simulator found, what the model predicted (within 5 points
  // of 50 % it is undecided), and whether they agree.
  const said = Math.abs(pred.score - 0.5) < 0.05 ? "undecided" : `predicted ${pred.score > 0.5 ? "success" : "failure"}`;
  const simSaid = ps.lastSim.status === "solved" ? `solved after ${(ps.lastSim.steps / 60).toFixed(1)} s` : "not solved within 1000 steps";
  check(verdict.trim().startsWith(`Simulator: ${simSaid}. Model: ${said} (${Math.round(pred.score * 100)} %)`), `PHYRE: verdict in words ("${verdict.trim()}")`);
  check((await canvasHash(page, "phyre-canvas")) !== hashBefore, "PHYRE: canvas changed");
  await page.screenshot({ path: join(out, `phyre-${name}.png`) });
  // The predicted masks: the toggle (a click), then the timeline at 3 s (keyboard) draws them.
  check(pred.maskSize === 21, `PHYRE: the model predicts ${pred.maskSize}x${pred.maskSize} masks`);
  await page.click("#phyre-masks");
  await page.focus("#phyre-scrub");
  await page.keyboard.press("Home");
  for (let i = 0; i < 30; i++) await page.keyboard.press("ArrowRight");
  await page.waitForFunction(() => window.rpinState.phyre.masks.on && window.rpinState.phyre.masks.drawn > 0, null, { timeout: 10000 }).catch(() => {});
  const masks = await page.evaluate(() => window.rpinState.phyre.masks);
  check(masks.on && masks.drawn > 0, `PHYRE: mask overlay on, ${masks.drawn} masks drawn`);
  await page.screenshot({ path: join(out, `phyre-masks-${name}.png`) });
  await page.click("#phyre-masks");
  check(!(await page.evaluate(() => window.rpinState.phyre.masks.on)), "PHYRE: mask overlay off again");
  // The link reproduces the run.
  const link = page.url();
  check(/task=/.test(link) && /a=/.test(link), `PHYRE: URL holds task and action (${link.split("#")[1]})`);
  const p2 = await context.newPage();
  await p2.goto(link);
  await waitReady(p2);
  await p2.waitForFunction(() => window.rpinState.phyre && window.rpinState.phyre.lastSim, null, { timeout: 60000 });
  const ps2 = await p2.evaluate(() => window.rpinState.phyre);
  check(JSON.stringify(ps2.lastSim) === JSON.stringify(ps.lastSim) && JSON.stringify(ps2.action) === JSON.stringify(ps.action), "PHYRE: link reproduces the run");
  // A ball that cannot go there says so.
  await p2.goto(`${server.url}#mode=phyre&task=${task}&a=0.0000,0.0000,1.0000`);
  await p2.reload();
  await waitReady(p2);
  await p2.waitForFunction(() => window.rpinState.phyre && window.rpinState.phyre.valid === false, null, { timeout: 30000 });
  const v2 = await p2.textContent("#phyre-verdict");
  check(/cannot go there/.test(v2), `PHYRE: invalid placement explained ("${v2.trim()}")`);
  await p2.close();
  // Solve with the model: score candidates, heatmap, attempts in rank order. The shipped weights
  // must solve SOLVE_TASK, a fold-0 test task (never trained on), within SOLVE_WITHIN attempts:
  // `rpin plan --config phyre --weights weights/phyre.safetensors --tasks 20 --candidates 300`
  // ranks the page's 300 candidates so that the first attempt solves it, where a random order
  // of them (seed 4000) first solves it at attempt 26 and the untrained stand-in's ranking at
  // 21 (in this page). The bound leaves room for a near tie that wasm's arithmetic orders
  // differently. The untrained stand-in only has to finish.
  // A page of its own: the first one rewrites its link as it runs.
  await page.close();
  page = await context.newPage();
  const solveErrors = watchConsole(page, `${name}/phyre-solve`);
  await page.goto(`${server.url}?phyre_weights=${server.phyre.url}#mode=phyre&task=${SOLVE_TASK}`);
  await waitReady(page);
  await page.waitForFunction((id) => window.rpinState.phyre && window.rpinState.phyre.ready && window.rpinState.phyre.taskId === id, SOLVE_TASK, { timeout: 30000 }).catch(async (e) => {
    fail(`PHYRE: task ${SOLVE_TASK} did not open (${e.message}); page at ${page.url()}, task ${await page.evaluate(() => window.rpinState.phyre && window.rpinState.phyre.taskId)}`);
  });
  check(await page.isEnabled("#phyre-solve"), "PHYRE: 'Solve with the model' is offered with a classifier");
  const beforeSolve = await canvasHash(page, "phyre-canvas");
  await page.click("#phyre-solve");
  await page.waitForFunction(() => window.rpinState.phyre.solve && window.rpinState.phyre.solve.scored >= 40, null, { timeout: 60000 });
  const heatHash = await canvasHash(page, "phyre-canvas");
  await page.screenshot({ path: join(out, `phyre-solving-${name}.png`) });
  await page.waitForFunction(() => window.rpinState.phyre.solve.done || window.rpinState.phyre.solve.cancelled, null, { timeout: 180000 });
  const sv = await page.evaluate(() => window.rpinState.phyre.solve);
  const solveText = await page.textContent("#phyre-solve-status");
  check(sv.done && sv.candidates > 0 && sv.scored === sv.candidates && sv.attempts >= 1 && sv.attempts <= 100, `PHYRE solve ${SOLVE_TASK}: ${sv.scored} candidates scored in ${(sv.scoreMs / 1000).toFixed(1)} s, ${sv.solved ? `solved at attempt ${sv.attempts}` : `not solved in ${sv.attempts}`} ("${solveText.trim()}")`);
  if (server.phyre.trained) {
    check(sv.candidates === 300 && sv.solved && sv.attempts <= SOLVE_WITHIN, `PHYRE solve: the shipped model solves ${SOLVE_TASK} within ${SOLVE_WITHIN} attempts (attempt ${sv.attempts})`);
    // The page then plays the solving action; the simulator agrees.
    await page.waitForFunction(() => window.rpinState.phyre.lastSim, null, { timeout: 60000 });
    const shown = await page.evaluate(() => window.rpinState.phyre.lastSim.status);
    check(shown === "solved", `PHYRE solve: the action found plays as solved in the simulator (${shown})`);
  }
  check(heatHash !== beforeSolve, "PHYRE solve: the success heatmap is drawn");
  // Cancel: a second run stops when asked.
  await page.click("#phyre-solve");
  await page.waitForFunction(() => window.rpinState.phyre.solve && !window.rpinState.phyre.solve.done && window.rpinState.phyre.solve.scored >= 20, null, { timeout: 60000 });
  await page.click("#phyre-solve-cancel");
  await page.waitForFunction(() => window.rpinState.phyre.solve.cancelled, null, { timeout: 30000 });
  check(/Cancelled/.test(await page.textContent("#phyre-solve-status")) && (await page.isEnabled("#phyre-solve")), "PHYRE solve: cancel stops it and says so");
  await page.close();
  // The gallery: the 25 templates' thumbnails (the first within 1 s), then, by keyboard, a
  // template's tasks and one of them, which opens in the sandbox and in the link.
  page = await context.newPage();
  const galleryErrors = watchConsole(page, `${name}/phyre-gallery`);
  await page.goto(`${server.url}#mode=phyre&task=00000:000`);
  await waitReady(page);
  await page.waitForFunction(() => window.rpinState.phyre && window.rpinState.phyre.ready, null, { timeout: 30000 });
  await page.click("#phyre-gallery-open");
  await page.waitForFunction(() => window.rpinState.phyre.gallery.drawn >= 12, null, { timeout: 20000 });
  const g = await page.evaluate(() => window.rpinState.phyre.gallery);
  const tiles = await page.locator("#phyre-gallery-grid button").count();
  check(g.open && tiles === 25 && g.firstMs !== null && g.firstMs <= 1000, `gallery: ${tiles} templates, first thumbnail after ${g.firstMs && g.firstMs.toFixed(0)} ms, ${g.drawn} drawn`);
  await page.screenshot({ path: join(out, `phyre-gallery-${name}.png`) });
  await page.keyboard.press("ArrowRight");
  await page.keyboard.press("Enter");
  await page.waitForFunction(() => window.rpinState.phyre.gallery.template === "00001", null, { timeout: 10000 }).catch(() => {});
  const taskTiles = await page.locator("#phyre-gallery-grid button").count();
  check((await page.evaluate(() => window.rpinState.phyre.gallery.template)) === "00001" && taskTiles === 100, `gallery: ArrowRight + Enter opens template 00001 (${taskTiles} tasks)`);
  await page.keyboard.press("ArrowDown");
  await page.keyboard.press("Enter");
  // The link follows once the task has loaded, which can lag the choice on a busy machine.
  await page
    .waitForFunction(() => {
      const id = window.rpinState.phyre.taskId || "";
      return !window.rpinState.phyre.gallery.open && /^00001:/.test(id) && location.href.includes(`task=${encodeURIComponent(id)}`);
    }, null, { timeout: 20000 })
    .catch(() => {});
  const chosen = await page.evaluate(() => window.rpinState.phyre.taskId);
  check(/^00001:/.test(chosen) && chosen !== "00001:000" && page.url().includes(`task=${encodeURIComponent(chosen)}`), `gallery: ArrowDown + Enter opens task ${chosen} in the sandbox and the link`);
  check(errors.length === 0 && solveErrors.length === 0 && galleryErrors.length === 0, `PHYRE: no console errors ${[...errors, ...solveErrors, ...galleryErrors].join(" | ")}`);
  await page.close();
}

// Bad links: garbage, huge numbers, NaN, unknown tasks. Each opens a usable page that names what
// it ignored; none is a fatal error.
async function hashChecks(context, name, phyreOn) {
  const cases = [
    ["#mode=simb&balls=99999999999999999999&seed=NaN&steps=1e400&v=NaN,1", /balls=.*seed=NaN.*steps=.*v=NaN/],
    ["#%%%garbage&&==&mode=%00", /garbage|mode=/],
    ["#mode=simb&seed=-1&v=1e308,1e308", /seed=-1.*v=1e308/],
  ];
  if (phyreOn) {
    cases.push(["#mode=phyre&task=99999:999", /no PHYRE task 99999:999/]);
    cases.push(["#mode=phyre&task=00000:000&a=NaN,0.5,0.5", /a=NaN/]);
    cases.push(["#mode=phyre&task=../../etc&a=2,2,2", /task=.*a=2,2,2/]);
  }
  for (const [hash, pattern] of cases) {
    const p = await context.newPage();
    const errors = watchConsole(p, `${name}/hash`);
    await p.goto(`${server.url}?phyre_weights=${server.phyre.url}${hash}`);
    const s = await waitReady(p);
    if (/mode=phyre/.test(hash)) await p.waitForFunction(() => window.rpinState.phyre && window.rpinState.phyre.ready, null, { timeout: 30000 });
    await p.waitForFunction(() => window.rpinState.notice, null, { timeout: 10000 }).catch(() => {});
    const notice = await p.evaluate(() => window.rpinState.notice || "");
    const banner = (await p.isVisible("#error")) ? await p.textContent("#error-text") : "";
    check(!s.error && pattern.test(notice) && banner === notice, `bad link ${hash.slice(0, 50)}: in-page message "${notice.slice(0, 80)}"`);
    // Still usable: a new table draws and nothing failed.
    if (!/mode=phyre/.test(hash)) {
      await p.click("#new-table");
      await p.waitForFunction(() => window.rpinState.scene && window.rpinState.phase === "aim", null, { timeout: 30000 });
    }
    check(!(await p.evaluate(() => window.rpinState.error)) && errors.length === 0, `bad link ${hash.slice(0, 50)}: page usable, no errors ${errors.join(" | ")}`);
    await p.close();
  }
}

async function run(name, flags, { expectBackend, benchN }) {
  log(`=== run '${name}' (${flags.join(" ")})`);
  const browser = await chromium.launch({ executablePath: chromiumPath, headless: true, args: [...BASE_FLAGS, ...flags] });
  const r = {};
  results.runs[name] = r;
  try {
    const context = await browser.newContext({ viewport: { width: 1100, height: 900 }, deviceScaleFactor: 1 });
    const page = await context.newPage();
    const consoleErrors = watchConsole(page, name);
    const phyreOn = await (async () => {
      try {
        const r = await fetch(`${server.url}pkg/rpin.js`);
        return /phyreTasks/.test(await r.text());
      } catch {
        return false;
      }
    })();
    const query = "";
    const t0 = Date.now();
    await page.goto(`${server.url}${query}#mode=simb&balls=3&seed=1234&steps=20`);
    let s = await waitReady(page);
    r.readyMs = Date.now() - t0;
    r.readyInPageMs = s.timings.readyMs;
    log(`ready after ${r.readyMs} ms (page: ${s.timings.readyMs.toFixed(0)} ms from script start)`);
    check(s.mode === "simb" && s.phase === "aim", "page starts aiming in SimB mode");
    check(s.scene.balls === 3 && s.scene.seed === 1234, "scene comes from the URL");

    // The backend choice settles after WebGPU was tried.
    await page.waitForFunction(() => document.getElementById("backend-note").textContent !== "" && !/Starting/.test(document.getElementById("backend-note").textContent), null, { timeout: 60000 });
    s = await page.evaluate(() => window.rpinState);
    r.backend = s.backend;
    r.webgpu = s.webgpu;
    log(`backend in use: ${s.backend}; webgpu: ${JSON.stringify(s.webgpu)}`);
    if (expectBackend === "cpu") check(s.backend === "cpu" && s.webgpu && !s.webgpu.ok, "the CPU backend takes over without a GPU");
    if (expectBackend === "webgpu") {
      if (s.webgpu && s.webgpu.ok) check(s.webgpu.adapter.fallback ? s.backend === "cpu" : s.backend === "webgpu", `auto picks ${s.backend} (adapter ${JSON.stringify(s.webgpu.adapter)})`);
      else log(`WebGPU is not available in this browser: ${s.webgpu ? s.webgpu.why : "not tried"}`);
      // A browser without an adapter may refuse WebGPU, but a shipped package must start.
      check(!s.webgpu || s.webgpu.ok || !/failed to start|missing or broken/.test(s.webgpu.why), `the WebGPU package starts (${s.webgpu && (s.webgpu.ok ? "ok" : s.webgpu.why)})`);
    }
    const before = await page.evaluate(() => window.rpinState.predictions);
    await page.waitForFunction((n) => window.rpinState.predictions >= 1, before, { timeout: 30000 });
    await page.screenshot({ path: join(out, `simb-aim-${name}.png`) });
    log("first prediction drawn");

    // A real mouse drag back from the cue ball.
    const box = await page.locator("#table").boundingBox();
    const cue = s.cueBallPx;
    const x0 = box.x + cue.x;
    const y0 = box.y + cue.y;
    const hashBefore = await canvasHash(page, "table");
    const predsBefore = await page.evaluate(() => window.rpinState.predictions);
    await page.mouse.move(x0, y0);
    await page.mouse.down();
    const pull = [-70, -35];
    for (let i = 1; i <= 12; i++) {
      await page.mouse.move(x0 + (pull[0] * i) / 12, y0 + (pull[1] * i) / 12);
      await page.waitForTimeout(40);
    }
    await page.waitForFunction((n) => window.rpinState.predictions > n, predsBefore, { timeout: 30000 });
    const during = await page.evaluate(() => ({ phase: window.rpinState.phase, p: window.rpinState.lastPrediction }));
    check(during.phase === "aim" && during.p.positions.length === 20 * 3 * 2, "live prediction while dragging");
    await page.screenshot({ path: join(out, `simb-drag-${name}.png`) });
    await page.mouse.up();
    await page.waitForFunction(() => window.rpinState.phase === "shot" && window.rpinState.lastTruth, null, { timeout: 30000 });
    await page.waitForFunction(() => !window.rpinState.playing && window.rpinState.frame === window.rpinState.lastFrame && window.rpinState.lastFrame > 0, null, { timeout: 20000 });
    await page.waitForTimeout(100);
    s = await page.evaluate(() => window.rpinState);
    const aim = s.lastTruth.aim;
    check(aim[0] > 0 && aim[1] > 0, `the shot goes away from the pull (aim ${aim.map((x) => x.toFixed(2))})`);
    check(s.lastTruth.positions.length === 24 * 3 * 2, "true path: 24 frames of 3 balls");
    check(s.lastPrediction.positions.length === 20 * 3 * 2 && s.lastPrediction.positions.every(Number.isFinite), "predicted path: 20 steps of 3 balls");
    check(s.draws.truth > 0 && s.draws.prediction > 0, "true and predicted paths drawn");
    const hashAfter = await canvasHash(page, "table");
    check(hashAfter !== hashBefore, "table canvas changed");
    const errText = await page.textContent("#stat-error");
    check(/px over 20 steps/.test(errText), `per-step error shown (${errText})`);
    r.predictionMs = s.lastPrediction.ms;
    r.shotBackend = s.lastPrediction.backend;
    await page.screenshot({ path: join(out, `simb-shot-${name}.png`) });

    // Save a clip: the shot replays while it records, then downloads as WebM named after the
    // scene; the file starts with WebM's (EBML) magic and plays in a <video>.
    const [download] = await Promise.all([page.waitForEvent("download", { timeout: 30000 }), page.click("#save-clip")]);
    const clipPath = join(out, `simb-clip-${name}.webm`);
    await download.saveAs(clipPath);
    const clip = readFileSync(clipPath);
    const clipState = await page.evaluate(() => window.rpinState.clip);
    check(download.suggestedFilename().endsWith(".webm") && /seed=1234/.test(download.suggestedFilename()), `clip named after the scene (${download.suggestedFilename()})`);
    check(clip.length > 1000 && clip.subarray(0, 4).equals(Buffer.from([0x1a, 0x45, 0xdf, 0xa3])) && clipState.type === "video/webm" && clipState.bytes === clip.length, `clip is a WebM file of ${clip.length} bytes`);
    const plays = await page.evaluate(
      (url) =>
        new Promise((ok) => {
          const v = document.createElement("video");
          v.muted = true;
          v.onloadeddata = () => ok({ w: v.videoWidth, h: v.videoHeight });
          v.onerror = () => ok({ error: v.error && v.error.message });
          v.src = url;
        }),
      clipState.url,
    );
    check(plays.w > 0 && plays.h > 0, `the clip plays (${plays.w}x${plays.h}${plays.error ? `, ${plays.error}` : ""})`);

    // The shared link reproduces scene and shot.
    const link = page.url();
    check(/v=/.test(link) && /seed=1234/.test(link), `URL holds scene and shot (${link.split("#")[1]})`);
    const page2 = await context.newPage();
    const consoleErrors2 = watchConsole(page2, `${name}/link`);
    await page2.goto(link);
    await waitReady(page2);
    await page2.waitForFunction(() => window.rpinState.phase === "shot" && window.rpinState.lastTruth, null, { timeout: 30000 });
    const s2 = await page2.evaluate(() => window.rpinState);
    check(JSON.stringify(s2.scene.positions) === JSON.stringify(s.scene.positions), "link: same table");
    check(JSON.stringify(s2.lastTruth.positions) === JSON.stringify(s.lastTruth.positions), "link: same true trajectory");
    const maxDiff = Math.max(...s2.lastPrediction.positions.map((v, i) => Math.abs(v - s.lastPrediction.positions[i])));
    check(maxDiff < 1e-3 || s2.lastPrediction.backend !== s.lastPrediction.backend, `link: same prediction (max diff ${maxDiff.toExponential(1)})`);
    await page2.close();

    // Keyboard: nudge the aim, strike with Enter, reset with R.
    await page.focus("#table");
    const predsK = await page.evaluate(() => window.rpinState.predictions);
    await page.keyboard.press("ArrowRight");
    await page.keyboard.press("ArrowUp");
    await page.keyboard.press("Enter");
    await page.waitForFunction((n) => window.rpinState.phase === "shot" && window.rpinState.predictions > n, predsK, { timeout: 30000 });
    const aimK = await page.evaluate(() => window.rpinState.lastTruth.aim);
    check(Math.abs(Math.hypot(...aimK) - Math.hypot(...aim) - 0.25) < 1e-6, "keyboard: arrows nudge, Enter strikes");
    await page.keyboard.press("r");
    await page.waitForFunction(() => window.rpinState.phase === "aim", null, { timeout: 5000 });
    log("ok keyboard: R resets");

    // Planning a shot with the model: Hitting by a click, Target State with the ring dragged and
    // the goal chosen and the plan started from the keyboard, then Cancel.
    const planOf = async (kind) => {
      await page.waitForFunction(() => window.rpinState.plan && (window.rpinState.plan.done || window.rpinState.plan.cancelled || window.rpinState.error), null, { timeout: 240000 });
      const p = await page.evaluate(() => window.rpinState.plan);
      const text = (await page.textContent("#plan-status")).trim();
      const argmin = p.costs ? p.costs.indexOf(Math.min(...p.costs)) : -1;
      const played = await page.evaluate(() => window.rpinState.lastTruth && window.rpinState.lastTruth.aim);
      check(p.done && p.goal.kind === kind && p.candidates === 60 && p.scored === 60 && p.chosen && p.chosen.candidate === argmin, `plan ${kind}: ${p.scored} strikes scored in ${(p.ms / 1000).toFixed(1)} s, the best-scored one (${p.chosen && p.chosen.candidate}) chosen`);
      check(played && Math.abs(played[0] - p.chosen.strike[0]) < 1e-6 && Math.abs(played[1] - p.chosen.strike[1]) < 1e-6, `plan ${kind}: the chosen strike is played in the simulator`);
      const consistent = kind === "hitting" ? p.success === p.measure > 0.5 : p.success === p.measure <= 4;
      check(consistent && (p.success ? /success/ : /failure|missed/).test(text), `plan ${kind}: ${p.success ? "succeeded" : "failed"} (measure ${p.measure.toFixed(2)} px): "${text}"`);
      return p;
    };
    await page.click("#plan");
    await planOf("hitting");
    await page.waitForTimeout(2500);
    await page.screenshot({ path: join(out, `simb-plan-hitting-${name}.png`) });
    await page.focus("#plan-goal");
    await page.keyboard.press("ArrowDown");
    await page.waitForFunction(() => window.rpinState.planTarget, null, { timeout: 5000 });
    const ring = await page.evaluate(() => window.rpinState.planTarget);
    const tb = await page.locator("#table").boundingBox();
    await page.mouse.move(tb.x + ring.px.x, tb.y + ring.px.y);
    await page.mouse.down();
    for (let i = 1; i <= 8; i++) await page.mouse.move(tb.x + ring.px.x - (40 * i) / 8, tb.y + ring.px.y + (25 * i) / 8);
    await page.mouse.up();
    const moved = await page.evaluate(() => window.rpinState.planTarget);
    const want = [ring.at[0] - (40 * 64) / tb.width, ring.at[1] + (25 * 64) / tb.height];
    check(moved.at.every((v, i) => Math.abs(v - want[i]) < 0.5) && moved.ball === ring.ball, `plan target: the ring is dragged to (${moved.at.map((v) => v.toFixed(1))}) for ball ${moved.ball + 1} at frame ${moved.step}`);
    await page.focus("#plan");
    await page.keyboard.press("Enter");
    const pt = await planOf("target");
    check(JSON.stringify(pt.goal.at) === JSON.stringify([[moved.ball, moved.at]]) && pt.goal.step === moved.step, "plan target: the dragged ring is the goal");
    await page.waitForTimeout(3000);
    await page.screenshot({ path: join(out, `simb-plan-target-${name}.png`) });
    await page.click("#plan");
    await page.waitForFunction(() => window.rpinState.plan && !window.rpinState.plan.done && window.rpinState.plan.scored > 0, null, { timeout: 60000 });
    await page.click("#plan-cancel");
    await page.waitForFunction(() => window.rpinState.plan.cancelled, null, { timeout: 60000 });
    check(/Cancelled/.test(await page.textContent("#plan-status")) && (await page.isEnabled("#plan")), "plan: Cancel stops it and says so");
    await page.focus("#table");
    await page.keyboard.press("r");
    await page.waitForFunction(() => window.rpinState.phase === "aim", null, { timeout: 5000 });

    // More balls, and a phone-width layout.
    await page.selectOption("#balls", "6");
    await page.waitForFunction(() => window.rpinState.scene.balls === 6 && window.rpinState.lastPrediction && window.rpinState.lastPrediction.balls === 6, null, { timeout: 30000 });
    await page.keyboard.press("Enter");
    await page.waitForFunction(() => window.rpinState.phase === "shot" && window.rpinState.lastTruth.balls === 6, null, { timeout: 30000 });
    await page.waitForTimeout(1400);
    await page.screenshot({ path: join(out, `simb-6balls-${name}.png`) });
    log("ok six balls");
    await page.setViewportSize({ width: 390, height: 844 });
    await page.waitForTimeout(300);
    await page.screenshot({ path: join(out, `simb-phone-${name}.png`), fullPage: true });
    const overflow = await page.evaluate(() => document.documentElement.scrollWidth - window.innerWidth);
    check(overflow <= 1, `phone width: no horizontal scroll (${overflow}px)`);

    // Touch works through pointer events; check the canvas does not scroll on touch.
    const touchAction = await page.evaluate(() => getComputedStyle(document.getElementById("table")).touchAction);
    check(touchAction === "none", "canvas takes touch gestures");

    check(consoleErrors.length === 0 && consoleErrors2.length === 0, `no console errors${consoleErrors.length ? ": " + consoleErrors.join(" | ") : ""}${consoleErrors2.join(" | ")}`);

    // Broken weights: a clear message in the page.
    for (const [what, url, pattern] of [
      ["corrupt", "test/corrupt.safetensors", /cannot be used|safetensors/i],
      ["truncated", "test/truncated.safetensors", /cannot be used|safetensors|corrupt/i],
      ["missing", "test/no-such-file.safetensors", /not found|404/i],
    ]) {
      const p = await context.newPage();
      await p.goto(`${server.url}?weights=${url}`);
      await p.waitForFunction(() => window.rpinState && window.rpinState.error, null, { timeout: 30000 });
      const msg = await p.evaluate(() => window.rpinState.error);
      const visible = await p.isVisible("#error");
      check(visible && pattern.test(msg) && !(await p.evaluate(() => window.rpinState.ready)), `${what} weights: in-page error "${msg.slice(0, 90)}"`);
      if (what === "corrupt") await p.screenshot({ path: join(out, `error-${name}.png`) });
      await p.close();
    }

    // The WebGPU backend, forced: its prediction must match the CPU's.
    if (expectBackend === "webgpu" && r.webgpu && r.webgpu.ok) {
      const pg = await context.newPage();
      const gpuErrors = watchConsole(pg, `${name}/forced`);
      const tg = Date.now();
      await pg.goto(`${server.url}?backend=webgpu#mode=simb&balls=3&seed=77&steps=20`);
      await waitReady(pg);
      await pg.waitForFunction(() => window.rpinState.lastPrediction && window.rpinState.lastPrediction.backend === "webgpu", null, { timeout: 150000 });
      const g = await pg.evaluate(() => window.rpinState.lastPrediction);
      const c = await pg.evaluate(() => window.rpinTest.predict("cpu"));
      const d = Math.max(...g.positions.map((v, i) => Math.abs(v - c.positions[i])));
      r.webgpuFirstMs = g.ms;
      r.webgpuVsCpuPx = d;
      const label = await pg.textContent("#stat-backend");
      check(/WebGPU/.test(label) && d < 1e-2, `WebGPU backend in use ("${label}"), first prediction ${(g.ms / 1000).toFixed(1)} s (shaders compile), max diff to CPU ${d.toExponential(1)} px`);
      await pg.screenshot({ path: join(out, `simb-webgpu-${name}.png`) });
      check(gpuErrors.length === 0, `WebGPU page: no console errors ${gpuErrors.join(" | ")}`);
      await pg.close();
      log(`forced WebGPU check took ${((Date.now() - tg) / 1000).toFixed(0)} s`);
    }

    await hashChecks(context, name, phyreOn);
    if (phyreOn) await phyreChecks(context, name, r);
    else log(`${name}: this build has no PHYRE tab; PHYRE checks skipped`);

    // Benchmark page.
    const pb = await context.newPage();
    const benchErrors = watchConsole(pb, `${name}/bench`);
    // Where WebGPU works, the bench runs on it too, once per model (a software adapter takes
    // seconds per prediction).
    const gpuBench = expectBackend === "webgpu" && r.webgpu && r.webgpu.ok;
    await pb.goto(`${server.url}bench.html?n=${benchN}${gpuBench ? "&gpu_n=1" : "&backend=cpu"}${phyreOn && benchN >= 50 ? `&phyre_weights=${server.phyre.url}` : ""}`);
    await pb.waitForFunction(() => window.rpinBench && (window.rpinBench.done || window.rpinBench.error), null, { timeout: gpuBench ? 400000 : 120000 });
    const bench = await pb.evaluate(() => window.rpinBench);
    check(!bench.error && bench.simb_ms > 0, `bench: SimB median ${bench.simb_ms.toFixed(1)} ms on ${bench.backend}${bench.phyre_ms ? `, PHYRE (${server.phyre.url}) ${bench.phyre_ms.toFixed(1)} ms` : ""}`);
    r.bench = bench;
    for (const [b, v] of Object.entries(bench.backends)) log(`bench ${b}: SimB median ${v.simb_ms.toFixed(1)} ms${v.phyre_ms ? `, PHYRE ${v.phyre_ms.toFixed(1)} ms` : ""}`);
    if (gpuBench) {
      const g = bench.backends.webgpu;
      check(g && g.simb_ms > 0 && (!phyreOn || (g.phyre_ms > 0 && bench.webgpu_vs_cpu_phyre_max < 1e-2)) && bench.webgpu_vs_cpu_max_px < 1e-2,
        `bench on WebGPU: SimB ${g ? g.simb_ms.toFixed(0) : "-"} ms, PHYRE ${g && g.phyre_ms ? g.phyre_ms.toFixed(0) : "-"} ms, max diff to CPU ${bench.webgpu_vs_cpu_max_px} px (SimB), ${bench.webgpu_vs_cpu_phyre_max} px (PHYRE boxes) ${JSON.stringify(bench.errors)}`);
    }
    await pb.screenshot({ path: join(out, `bench-${name}.png`), fullPage: true });
    check(benchErrors.length === 0, "bench: no console errors");
    await pb.close();
    if (name === "cpu") await threadChecks(context, bench);
  } finally {
    await browser.close();
  }
}

/** The threaded CPU package, where the build has one: the bench ran on it (the server sends the
 * isolation headers), on as many threads as the worker asks for, and predicts what one thread
 * predicts. */
async function threadChecks(context, bench) {
  const built = JSON.parse(readFileSync(join(repo, "pkg", "build.json"), "utf8"));
  if (!built.threads) {
    // An optional package: it needs nightly Rust with rust-src (scripts/build-web.sh said why).
    log("threads: this build has no threaded CPU package; thread checks skipped");
    return;
  }
  const p = await context.newPage();
  const errors = watchConsole(p, "bench one thread");
  await p.goto(`${server.url}bench.html?n=3&backend=cpu&threads=0`);
  const cores = await p.evaluate(() => navigator.hardwareConcurrency || 1);
  const want = cores < 2 ? 1 : Math.min(cores, 4);
  check(bench.threads === want, `threads: the bench ran on ${bench.threads} threads (${cores} cores, wanted ${want})`);
  await p.waitForFunction(() => window.rpinBench && (window.rpinBench.done || window.rpinBench.error), null, { timeout: 120000 });
  const one = await p.evaluate(() => window.rpinBench);
  const [a, b] = [bench.cpu_first_simb || [], one.cpu_first_simb || []];
  const diff = a.length && a.length === b.length ? Math.max(...a.map((v, i) => Math.abs(v - b[i]))) : Infinity;
  check(!one.error && one.threads === 1 && diff < 1e-3,
    `threads: ${bench.threads} threads ${bench.simb_ms.toFixed(1)} ms, one thread ${one.simb_ms ? one.simb_ms.toFixed(1) : "-"} ms (n=3); predictions differ by ${diff} px`);
  check(errors.length === 0, "bench on one thread: no console errors");
  await p.close();
}

const server = await startServer().catch((e) => {
  console.error(`FAILED: ${e.message}`);
  process.exit(1);
});
let code = 0;
try {
  await run("webgpu", ["--enable-unsafe-webgpu"], { expectBackend: "webgpu", benchN: 10 });
  await run("cpu", ["--disable-gpu"], { expectBackend: "cpu", benchN: 50 });
  log(`all browser checks passed in ${((Date.now() - started) / 1000).toFixed(0)} s`);
} catch (e) {
  console.error(`FAILED: ${e.message}`);
  code = 1;
} finally {
  writeFileSync(join(out, "results.json"), JSON.stringify(results, null, 2));
  server.child.kill();
}
process.exit(code);
