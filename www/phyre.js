// The PHYRE tab: task browser, place the red ball, simulate, compare RPIN's predicted boxes with
// the simulator's, and the success verdict. Compute runs in the worker (see worker.js).
import { fit, heatColor, jobControls, onNextFrame, saveClip } from "./draw.js";

const $ = (id) => document.getElementById(id);
const SIZE = 256;
const STRIDE = 6; // simulation frames every 6 steps (10 per second)
const PER_SECOND = 60 / STRIDE;
const STEPS = 10; // RPIN's PHYRE rollout: 10 frames at 1 fps
const SOLVE_CANDIDATES = 300; // the first valid ones of PHYRE's default action set
const SOLVE_BATCH = 20;
const SOLVE_ATTEMPTS = 100; // AUCCESS counts up to 100 attempts

/**
 * ctx: {engine, state, showError, showNotice, onHash(withRun), buildInfo(), params}
 * Returns {activate(hash), hash()}.
 */
export function setupPhyre(ctx) {
  const { engine, state, showError } = ctx;
  const P = {
    templates: null,
    task: null,
    action: [0.5, 0.8, 0.5],
    ball: null, // {valid, ball, reason}
    shot: null, // {sim, prediction}
    frame: 0,
    playing: false,
    dragging: false,
    model: null, // {name, ...} once a PHYRE model is loaded
    modelTried: false,
    seq: 0,
    heat: null, // {id, c: candidates (6 floats each), scores, n: scored so far}
    masks: false, // overlay the predicted masks
  };
  const ps = (state.phyre = { ready: false, taskId: null, action: null, ballPx: null, valid: null, lastSim: null, lastPrediction: null, draws: 0, masks: { on: false, drawn: 0 } });
  const canvas = $("phyre-canvas");

  // -------------------------------------------------------------------------------------------
  // Tasks.

  async function loadTemplates() {
    if (P.templates) return;
    P.templates = (await engine.call("phyreTasks")).templates;
    const sel = $("phyre-template");
    sel.textContent = "";
    for (const t of P.templates) {
      const o = document.createElement("option");
      o.value = t.id;
      o.textContent = `${t.id}: ${t.description}`;
      sel.append(o);
    }
  }

  function fillTasks(templateId) {
    const t = P.templates.find((x) => x.id === templateId) || P.templates[0];
    $("phyre-template").value = t.id;
    $("phyre-goal").textContent = t.description;
    const sel = $("phyre-task");
    sel.textContent = "";
    for (const id of t.tasks) {
      const o = document.createElement("option");
      o.value = id;
      o.textContent = id.split(":")[1];
      sel.append(o);
    }
    return t;
  }

  async function openTask(id, action, run) {
    const tpl = id.split(":")[0];
    const t = fillTasks(tpl);
    if (!t.tasks.includes(id)) {
      ctx.showNotice(`There is no PHYRE task ${id} in this build; showing ${t.tasks[0]} instead.`);
      id = t.tasks[0];
    }
    $("phyre-task").value = id;
    if (solving) solving.cancelled = true;
    P.heat = null;
    $("phyre-solve-status").textContent = "";
    P.task = await engine.call("phyreScene", { id });
    $("phyre-solve").disabled = !canSolve();
    P.seq++;
    P.shot = null;
    P.frame = 0;
    pause();
    ps.taskId = id;
    ps.lastSim = null;
    ps.lastPrediction = null;
    if (action) P.action = [...action];
    $("phyre-radius").value = String(P.action[2]);
    await place();
    ctx.onHash(false);
    if (run) await runShot();
    draw();
  }

  function allTaskIds() {
    return P.templates.flatMap((t) => t.tasks);
  }

  function step(delta) {
    const ids = allTaskIds();
    const i = ids.indexOf(P.task.task_id);
    openTask(ids[(i + delta + ids.length) % ids.length]).catch(showError);
  }

  // -------------------------------------------------------------------------------------------
  // Gallery: every template's first task, then one template's tasks, each drawn by the wasm
  // renderer when it scrolls into view and kept for the next time.

  const thumbs = new Map(); // task id -> ImageData
  const G = (ps.gallery = { open: false, template: null, drawn: 0, firstMs: null, openedAt: 0 });
  const dialog = $("phyre-gallery");
  const grid = $("phyre-gallery-grid");
  let lazy = null;

  async function thumbnail(cv) {
    const id = cv.dataset.id;
    let img = thumbs.get(id);
    if (!img) {
      img = new ImageData(await engine.call("phyreThumbnail", { id }), SIZE, SIZE);
      thumbs.set(id, img);
    }
    cv.width = SIZE;
    cv.height = SIZE;
    cv.getContext("2d").putImageData(img, 0, 0);
    G.drawn++;
    if (G.firstMs === null) G.firstMs = performance.now() - G.openedAt;
  }

  function tile(id, lines, onPick) {
    const b = document.createElement("button");
    b.type = "button";
    b.setAttribute("role", "gridcell");
    const cv = document.createElement("canvas");
    cv.dataset.id = id;
    cv.setAttribute("aria-hidden", "true");
    b.append(cv);
    for (const l of lines) b.append(Object.assign(document.createElement("span"), { textContent: l }));
    b.onclick = onPick;
    return b;
  }

  function fillGrid(title, tiles, back) {
    $("phyre-gallery-title").textContent = title;
    $("phyre-gallery-back").hidden = !back;
    grid.textContent = "";
    if (lazy) lazy.disconnect();
    lazy = new IntersectionObserver(
      (entries) => {
        for (const e of entries) {
          if (!e.isIntersecting) continue;
          lazy.unobserve(e.target);
          thumbnail(e.target).catch(showError);
        }
      },
      { root: grid },
    );
    for (const t of tiles) {
      grid.append(t);
      lazy.observe(t.firstChild);
    }
    tiles[0].focus();
  }

  function showTemplates() {
    G.template = null;
    fillGrid(
      `PHYRE ball tier: ${P.templates.length} templates`,
      P.templates.map((t) => tile(t.tasks[0], [t.id, t.description], () => showTasks(t))),
      false,
    );
  }

  function showTasks(t) {
    G.template = t.id;
    const pick = (id) => () => {
      dialog.close();
      openTask(id).catch(showError);
    };
    fillGrid(`${t.id}: ${t.description}`, t.tasks.map((id) => tile(id, [id, t.description], pick(id))), true);
  }

  $("phyre-gallery-open").onclick = () => {
    G.open = true;
    G.openedAt = performance.now();
    G.firstMs = null;
    dialog.showModal();
    showTemplates();
  };
  dialog.addEventListener("close", () => (G.open = false));
  $("phyre-gallery-close").onclick = () => dialog.close();
  $("phyre-gallery-back").onclick = showTemplates;
  // Arrow keys move between tiles; a row holds the tiles level with the first.
  grid.addEventListener("keydown", (ev) => {
    const tiles = [...grid.children];
    const i = tiles.indexOf(document.activeElement);
    const cols = tiles.filter((t) => t.offsetTop === tiles[0].offsetTop).length;
    const d = { ArrowRight: 1, ArrowLeft: -1, ArrowDown: cols, ArrowUp: -cols }[ev.key];
    if (i < 0 || d === undefined) return;
    ev.preventDefault();
    tiles[Math.min(tiles.length - 1, Math.max(0, i + d))].focus();
  });

  // -------------------------------------------------------------------------------------------
  // The red ball.

  async function place() {
    const [x, y, r] = P.action;
    const res = await engine.call("phyreBall", { id: P.task.task_id, x, y, r });
    P.ball = res;
    ps.action = [...P.action];
    ps.valid = res.valid;
    const px = 30 * r + 2;
    $("phyre-radius-label").textContent = `${Math.round(px)} px`;
    $("phyre-ball").textContent = res.valid ? `(${res.ball.x}, ${res.ball.y}), radius ${res.ball.radius} px` : `cannot go here: ${res.reason}`;
    updateBallPx();
    draw();
    return res;
  }

  function updateBallPx() {
    const rect = canvas.getBoundingClientRect();
    const [x, y] = P.action;
    ps.ballPx = { x: ((x * 255) / SIZE) * rect.width, y: ((SIZE - y * 255) / SIZE) * rect.height };
  }

  function toAction(ev) {
    const rect = canvas.getBoundingClientRect();
    const sx = ((ev.clientX - rect.left) / rect.width) * SIZE;
    const sy = SIZE - ((ev.clientY - rect.top) / rect.height) * SIZE;
    const clamp = (v) => Math.min(1, Math.max(0, v));
    return [clamp(sx / 255), clamp(sy / 255), P.action[2]];
  }

  let placing = null;
  let placeAgain = false;
  function requestPlace() {
    if (placing) {
      placeAgain = true;
      return placing;
    }
    placing = place()
      .catch(showError)
      .finally(() => {
        placing = null;
        if (placeAgain) {
          placeAgain = false;
          requestPlace();
        }
      });
    return placing;
  }

  // -------------------------------------------------------------------------------------------
  // Simulation and prediction.

  async function runShot() {
    if (!P.task) return;
    // The action as the link writes it, so that a shared link reruns exactly this.
    P.action = P.action.map((v) => Number(v.toFixed(4)));
    const res = await place();
    if (!res.valid) {
      $("phyre-verdict").textContent = `The red ball cannot go there (${res.reason}).`;
      return;
    }
    const seq = ++P.seq;
    const [x, y, r] = P.action;
    $("phyre-verdict").textContent = "Simulating…";
    $("phyre-hint").classList.add("gone");
    ctx.onHash(true);
    const shot = await engine.call("phyreShot", { id: P.task.task_id, x, y, r, stride: STRIDE, steps: STEPS, predict: Boolean(P.model) });
    if (seq !== P.seq) return;
    P.shot = shot;
    ps.lastSim = { status: shot.sim.status, steps: shot.sim.steps, frames: shot.sim.frames.length, boxes: shot.sim.boxes };
    ps.lastPrediction = shot.prediction ? { score: shot.prediction.score, ms: shot.prediction.ms, boxes: Array.from(shot.prediction.boxes), objects: shot.prediction.objects, maskSize: shot.prediction.mask_size } : null;
    verdict();
    P.frame = 0;
    play();
  }

  // What the classifier said, in words: within 5 points of 50 % it has no opinion.
  function modelVerdict(score) {
    const pct = Math.round(score * 100);
    if (Math.abs(score - 0.5) < 0.05) return { text: `undecided (${pct} %)`, says: null };
    return { text: `predicted ${score > 0.5 ? "success" : "failure"} (${pct} %)`, says: score > 0.5 };
  }

  function verdict() {
    const sim = P.shot.sim;
    const box = $("phyre-verdict");
    box.textContent = "";
    const solved = sim.status === "solved";
    const a = document.createElement("span");
    a.className = solved ? "yes" : "no";
    a.textContent = solved ? `solved after ${(sim.steps / 60).toFixed(1)} s` : "not solved within 1000 steps";
    box.append("Simulator: ", a, ".");
    $("phyre-sim").textContent = `${sim.status}, ${sim.steps} steps`;
    const p = P.shot.prediction;
    if (p) {
      $("phyre-pred").textContent = `${p.ms.toFixed(0)} ms (encode 1 + ${STEPS} steps)`;
      if (Number.isFinite(p.score)) {
        const m = modelVerdict(p.score);
        const b = document.createElement("span");
        b.className = m.says === null ? "" : m.says === solved ? "yes" : "no";
        b.textContent = m.text;
        const agree = m.says === null ? "" : m.says === solved ? ", as the simulator found" : ", unlike the simulator";
        box.append(" Model: ", b, `${agree}.`);
      }
    }
  }

  // -------------------------------------------------------------------------------------------
  // Playback.

  let last = 0;
  function play() {
    if (!P.shot) return;
    if (P.frame >= P.shot.sim.frames.length - 1) P.frame = 0;
    P.playing = true;
    $("phyre-play").textContent = "❚❚";
    last = performance.now();
    requestAnimationFrame(tick);
  }
  function pause() {
    P.playing = false;
    $("phyre-play").textContent = "▶";
  }
  function tick(now) {
    if (!P.playing || !P.shot) return;
    if (now - last >= 1000 / PER_SECOND / 2) {
      // twice real time
      last = now;
      P.frame++;
      if (P.frame >= P.shot.sim.frames.length - 1) {
        P.frame = P.shot.sim.frames.length - 1;
        pause();
      }
      draw();
    }
    if (P.playing) requestAnimationFrame(tick);
  }

  // -------------------------------------------------------------------------------------------
  // Drawing.

  const draw = onNextFrame(paint, showError);

  function paint() {
    const { ctx: g, w } = fit(canvas);
    const s = w / SIZE;
    g.fillStyle = "#fff";
    g.fillRect(0, 0, w, w);
    if (!P.task) return;
    const X = (x) => x * s;
    const Y = (y) => (SIZE - y) * s;
    const shot = P.shot;
    const frames = shot && shot.sim.frames;
    const f = frames ? Math.min(P.frame, frames.length - 1) : -1;
    const pose = (i) => (f >= 0 ? frames[f].slice(3 * i, 3 * i + 3) : null);
    const goal = new Set([P.task.goal.body1, P.task.goal.body2]);
    const bodies = [...P.task.bodies];
    let ball = null;
    if (shot && shot.sim.ball) ball = shot.sim.ball;
    else if (P.ball && P.ball.valid) ball = P.ball.ball;
    if (ball) bodies.push({ color: P.task.red, dynamic: true, position: [ball.x, ball.y], angle: 0, shapes: [{ circle: { radius: ball.radius } }], user: true });
    const heat = !shot && P.heat && P.heat.id === P.task.task_id ? P.heat : null;
    $("phyre-heat-legend").hidden = !heat;
    bodies.forEach((b, i) => {
      const p = pose(i) || [b.position[0], b.position[1], b.angle];
      g.save();
      g.translate(X(p[0]), Y(p[1]));
      g.rotate(-p[2]);
      g.fillStyle = `rgb(${b.color[0]},${b.color[1]},${b.color[2]})`;
      for (const sh of b.shapes) {
        g.beginPath();
        if (sh.circle) g.arc(0, 0, sh.circle.radius * s, 0, Math.PI * 2);
        else sh.polygon.vertices.forEach(([vx, vy], k) => (k ? g.lineTo(vx * s, -vy * s) : g.moveTo(vx * s, -vy * s)));
        g.closePath();
        g.fill();
        if (goal.has(i)) {
          g.strokeStyle = "#111";
          g.lineWidth = Math.max(1, s * 0.8);
          g.setLineDash([s * 2, s * 1.5]);
          g.stroke();
          g.setLineDash([]);
        }
      }
      g.restore();
    });
    // The classifier's success probability at each scored candidate's ball centre.
    if (heat) {
      for (let j = 0; j < heat.n; j++) {
        const [bx, by] = heat.c.subarray(j * 6 + 3, j * 6 + 5);
        g.beginPath();
        g.arc(X(bx), Y(by), Math.max(2.5, s * 2.2), 0, Math.PI * 2);
        g.fillStyle = heatColor(heat.scores[j]);
        g.globalAlpha = 0.85;
        g.fill();
        g.globalAlpha = 1;
      }
    }
    // The ball being placed (outline; red dashed when it cannot go there).
    if (!shot && P.ball) {
      const [ax, ay, ar] = P.action;
      const r = 30 * ar + 2;
      g.save();
      g.lineWidth = Math.max(1.5, s * 0.7);
      g.strokeStyle = P.ball.valid ? "#1b1b1b" : "#d40000";
      if (!P.ball.valid) g.setLineDash([s * 2, s * 2]);
      g.beginPath();
      g.arc(X(ax * 255), Y(ay * 255), r * s, 0, Math.PI * 2);
      g.stroke();
      g.restore();
    }
    if (shot) paintBoxes(g, s, X, Y, f);
    ps.draws++;
    const t = f >= 0 ? f / PER_SECOND : 0;
    $("phyre-scrub").max = String(frames ? frames.length - 1 : 0);
    $("phyre-scrub").value = String(Math.max(0, f));
    $("phyre-time").textContent = frames ? `${t.toFixed(1)} s` : "–";
  }

  /** Boxes at the current second: simulated (solid) and predicted (dashed), with trails. */
  function paintBoxes(g, s, X, Y, f) {
    const sim = P.shot.sim;
    const pred = P.shot.prediction;
    const n = sim.objects.length;
    const sec = Math.min(Math.round(f / PER_SECOND), sim.boxes.length - 1);
    const centre = (b) => [X((b[0] + b[2]) / 2), Y((b[1] + b[3]) / 2)];
    const bodies = P.task.bodies;
    for (let o = 0; o < n; o++) {
      const bi = sim.objects[o];
      const c = bi < bodies.length ? bodies[bi].color : P.task.red;
      // The object's own colour, darkened so that it reads on white.
      const col = `rgb(${c.map((v) => Math.round(v * 0.6)).join(",")})`;
      g.save();
      g.lineWidth = Math.max(1.5, s * 0.6);
      g.strokeStyle = col;
      // Trails through the 1 fps boxes.
      g.globalAlpha = 0.55;
      g.beginPath();
      sim.boxes.slice(0, sec + 1).forEach((fb, j) => {
        const [cx, cy] = centre(fb[o]);
        if (j) g.lineTo(cx, cy);
        else g.moveTo(cx, cy);
      });
      g.stroke();
      if (pred && sec >= 1) {
        g.setLineDash([s * 2.5, s * 1.5]);
        g.beginPath();
        let [cx, cy] = centre(sim.boxes[0][o]);
        g.moveTo(cx, cy);
        for (let j = 0; j < Math.min(sec, STEPS); j++) {
          const b = pred.boxes.subarray((j * pred.objects + o) * 4, (j * pred.objects + o) * 4 + 4);
          [cx, cy] = centre(b);
          g.lineTo(cx, cy);
        }
        g.stroke();
      }
      g.globalAlpha = 1;
      g.setLineDash([]);
      const b = sim.boxes[sec][o];
      g.strokeRect(X(b[0]), Y(b[3]), (b[2] - b[0]) * s, (b[3] - b[1]) * s);
      g.fillStyle = col;
      g.font = `600 ${Math.max(10, 5 * s)}px system-ui, sans-serif`;
      g.fillText(String(o + 1), X(b[0]) + 2, Y(b[3]) - 3);
      if (pred && sec >= 1 && sec <= STEPS) {
        const j = sec - 1;
        const q = pred.boxes.subarray((j * pred.objects + o) * 4, (j * pred.objects + o) * 4 + 4);
        if (P.masks && pred.mask_size) paintMask(g, s, X, Y, q, pred, j * pred.objects + o, col);
        g.setLineDash([s * 2.5, s * 1.5]);
        g.strokeRect(X(q[0]), Y(q[3]), (q[2] - q[0]) * s, (q[3] - q[1]) * s);
      }
      g.restore();
    }
  }

  /** The predicted mask of one object (`k` = step * objects + object) inside its predicted box:
   * cells over 50 % filled, translucent, in the object's colour; row 0 is the box's bottom. */
  function paintMask(g, s, X, Y, q, pred, k, col) {
    const m = pred.mask_size;
    const mask = pred.masks.subarray(k * m * m, (k + 1) * m * m);
    const cw = (q[2] - q[0]) / m;
    const ch = (q[3] - q[1]) / m;
    g.save();
    g.fillStyle = col;
    g.globalAlpha = 0.35;
    // Cell edges on whole pixels, so that neighbouring cells neither overlap nor leave seams.
    const xs = Array.from({ length: m + 1 }, (_, c) => Math.round(X(q[0] + c * cw)));
    const ys = Array.from({ length: m + 1 }, (_, r) => Math.round(Y(q[1] + r * ch)));
    for (let r = 0; r < m; r++) {
      for (let c = 0; c < m; c++) {
        if (mask[r * m + c] > 0.5) g.fillRect(xs[c], ys[r + 1], xs[c + 1] - xs[c], ys[r] - ys[r + 1]);
      }
    }
    g.restore();
    ps.masks.drawn++;
  }

  // -------------------------------------------------------------------------------------------
  // Input.

  canvas.addEventListener("pointerdown", (ev) => {
    if (!P.task) return;
    ev.preventDefault();
    canvas.focus({ preventScroll: true });
    canvas.setPointerCapture(ev.pointerId);
    P.dragging = true;
    P.seq++;
    P.shot = null;
    pause();
    $("phyre-hint").classList.add("gone");
    P.action = toAction(ev);
    requestPlace();
  });
  canvas.addEventListener("pointermove", (ev) => {
    if (!P.dragging) return;
    P.action = toAction(ev);
    requestPlace();
  });
  canvas.addEventListener("pointerup", async (ev) => {
    if (!P.dragging) return;
    P.dragging = false;
    if (canvas.hasPointerCapture(ev.pointerId)) canvas.releasePointerCapture(ev.pointerId);
    P.action = toAction(ev);
    await placing;
    runShot().catch(showError);
  });
  canvas.addEventListener("pointercancel", () => (P.dragging = false));

  function onKey(ev) {
    if (state.mode !== "phyre" || !P.task) return;
    const tag = ev.target && ev.target.tagName;
    if (["INPUT", "SELECT", "TEXTAREA", "BUTTON"].includes(tag)) return;
    const d = (ev.shiftKey ? 0.5 : 2) / 255;
    const a = P.action;
    switch (ev.key) {
      case "ArrowLeft": a[0] = Math.max(0, a[0] - d); break;
      case "ArrowRight": a[0] = Math.min(1, a[0] + d); break;
      case "ArrowUp": a[1] = Math.min(1, a[1] + d); break;
      case "ArrowDown": a[1] = Math.max(0, a[1] - d); break;
      case "+": case "=": a[2] = Math.min(1, a[2] + 0.05); $("phyre-radius").value = String(a[2]); break;
      case "-": a[2] = Math.max(0, a[2] - 0.05); $("phyre-radius").value = String(a[2]); break;
      case "Enter": case " ":
        ev.preventDefault();
        runShot().catch(showError);
        return;
      case "r": case "R":
        P.seq++;
        P.shot = null;
        pause();
        draw();
        return;
      default:
        return;
    }
    ev.preventDefault();
    P.seq++;
    P.shot = null;
    pause();
    requestPlace();
  }
  document.addEventListener("keydown", onKey);

  $("phyre-template").onchange = () => {
    const t = P.templates.find((x) => x.id === $("phyre-template").value);
    openTask(t.tasks[0]).catch(showError);
  };
  $("phyre-task").onchange = () => openTask($("phyre-task").value).catch(showError);
  $("phyre-prev").onclick = () => step(-1);
  $("phyre-next").onclick = () => step(1);
  $("phyre-random").onclick = () => {
    const ids = allTaskIds();
    openTask(ids[Math.floor(Math.random() * ids.length)]).catch(showError);
  };
  $("phyre-radius").oninput = () => {
    P.action[2] = Number($("phyre-radius").value);
    P.seq++;
    P.shot = null;
    pause();
    requestPlace();
  };
  $("phyre-save-clip").onclick = () => {
    if (!P.shot) {
      ctx.showNotice("Run the red ball first: a clip holds a run.");
      return;
    }
    ps.clip = { saving: true };
    saveClip(
      canvas,
      () => {
        P.frame = 0;
        play();
      },
      () => P.playing,
      ps.clip,
    )
      .catch(showError)
      .finally(() => (ps.clip.saving = false));
  };
  $("phyre-masks").onchange = () => {
    P.masks = ps.masks.on = $("phyre-masks").checked;
    draw();
  };
  $("phyre-play").onclick = () => (P.playing ? pause() : P.shot ? play() : runShot().catch(showError));
  $("phyre-scrub").oninput = () => {
    pause();
    P.frame = Number($("phyre-scrub").value);
    draw();
  };
  new ResizeObserver(() => {
    updateBallPx();
    draw();
  }).observe(canvas);

  // -------------------------------------------------------------------------------------------
  // Solve with the model: score candidate actions with the success classifier (batched, with
  // progress, cancellable), then try them in rank order in the simulator, as AUCCESS counts.

  let solving = null; // {cancelled}
  const canSolve = () => Boolean(P.model && P.model.config.seq_picked_states.length && P.task);

  async function solve() {
    if (!canSolve() || solving) return;
    const job = (solving = { cancelled: false });
    const id = P.task.task_id;
    const bar = $("phyre-solve-progress");
    const status = $("phyre-solve-status");
    const controlsDone = jobControls($("phyre-solve"), $("phyre-solve-cancel"), bar);
    const S = (ps.solve = { taskId: id, candidates: 0, scored: 0, attempts: 0, solved: false, auccess: 0, done: false, cancelled: false, scoreMs: 0 });
    P.seq++;
    P.shot = null;
    pause();
    try {
      const c = await engine.call("phyreSolveStart", { id, n: SOLVE_CANDIDATES });
      const n = c.length / 6;
      S.candidates = n;
      P.heat = { id, c, scores: new Float32Array(n), n: 0 };
      const t0 = performance.now();
      while (S.scored < n) {
        if (job.cancelled) return;
        const scores = await engine.call("phyreSolveScore", { batch: SOLVE_BATCH });
        if (job.cancelled) return;
        P.heat.scores = scores;
        P.heat.n = S.scored = scores.length;
        bar.value = (0.5 * S.scored) / n;
        status.textContent = `Scoring candidate actions with the classifier: ${S.scored} / ${n}`;
        draw();
      }
      S.scoreMs = performance.now() - t0;
      const tries = Math.min(SOLVE_ATTEMPTS, n);
      for (;;) {
        if (job.cancelled) return;
        const a = await engine.call("phyreSolveAttempt", { attempts: SOLVE_ATTEMPTS });
        if (!a) break;
        S.attempts = a.attempt;
        bar.value = 0.5 + (0.5 * a.attempt) / tries;
        status.textContent = `Attempt ${a.attempt}: predicted ${Math.round(100 * a.score)}% success, simulator: ${a.solved ? "solved" : "not solved"}`;
        if (a.solved) {
          S.solved = true;
          S.auccess = a.auccess;
          P.action = a.action.map((v) => Number(v.toFixed(4)));
        }
      }
      S.done = true;
      const took = `Scoring ${n} actions took ${(S.scoreMs / 1000).toFixed(1)} s.`;
      status.textContent = S.solved
        ? `Solved at attempt ${S.attempts} (AUCCESS for this task ${(100 * S.auccess).toFixed(1)}). ${took}`
        : `Not solved in ${S.attempts} attempts (AUCCESS 0). ${took}`;
      if (S.solved && !job.cancelled) {
        $("phyre-radius").value = String(P.action[2]);
        await runShot();
      }
    } finally {
      if (job.cancelled) {
        S.cancelled = true;
        status.textContent = "Cancelled.";
      }
      if (solving === job) solving = null;
      controlsDone();
      $("phyre-solve").disabled = !canSolve();
      draw();
    }
  }
  $("phyre-solve").onclick = () => solve().catch(showError);
  $("phyre-solve-cancel").onclick = () => {
    if (solving) solving.cancelled = true;
  };

  // -------------------------------------------------------------------------------------------
  // Model: a PHYRE model loads the first time the tab opens, when one is available.

  async function loadModel() {
    if (P.modelTried) return;
    P.modelTried = true;
    const url = ctx.params.get("phyre_weights") || (ctx.buildInfo() && ctx.buildInfo().weights && ctx.buildInfo().weights.phyre);
    const note = $("phyre-note");
    if (!url) {
      $("phyre-model").textContent = "none";
      note.textContent = "No PHYRE model weights in this build: the tab shows the simulator's ground truth only.";
      return;
    }
    $("phyre-model").textContent = "loading…";
    try {
      const m = await engine.call("phyreLoad", { weightsUrl: url });
      P.model = m;
      $("phyre-model").textContent = `${m.config.name} (${(m.weightsBytes / 1e6).toFixed(1)} MB, CPU)`;
      note.textContent = m.config.seq_picked_states.length ? "" : "This model has no success classifier: the verdict is the simulator's.";
      $("phyre-solve").disabled = !canSolve();
      $("phyre-solve").title = canSolve() ? `Rank ${SOLVE_CANDIDATES} candidate actions by the classifier, then try the best in the simulator` : "This model has no success classifier";
    } catch (e) {
      $("phyre-model").textContent = "failed";
      ctx.showNotice(`The PHYRE model could not be loaded: ${e.message}`);
    }
  }

  return {
    async activate(h) {
      await loadTemplates();
      await loadModel();
      const id = h.task || (P.task && P.task.task_id) || P.templates[0].tasks[0];
      const same = P.task && P.task.task_id === id;
      if (!same || h.a) await openTask(id, h.a, Boolean(h.a));
      else draw();
      ps.ready = true;
    },
    hash(withRun) {
      const out = {};
      if (P.task) out.task = P.task.task_id;
      if (withRun) out.a = P.action.map((v) => v.toFixed(4)).join(",");
      return out;
    },
    get running() {
      return Boolean(P.shot);
    },
  };
}
