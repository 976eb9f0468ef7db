// Canvas drawing for the SimB table: balls, true and predicted paths, the aim, the error chart.

/** Display colours (colour-blind safe, after Okabe and Ito), in the order of the model's balls. */
export const SAFE = ["#e8743b", "#19b394", "#4c9be8", "#f0e442", "#d17fb5", "#9ad2f5", "#ffffff", "#b0b0b0"];
/** Dash patterns for predicted paths, in ball radii, so balls differ by more than colour. */
const PRED_DASH = [[1.6, 1.0], [0.5, 0.7], [2.4, 0.8, 0.5, 0.8], [1.0, 1.0, 0.2, 1.0], [3.0, 1.2], [0.8, 0.5, 0.8, 1.6]];

export function ballCss(scene, k, modelColours) {
  if (modelColours) {
    const c = scene.colours[k] || [1, 1, 1];
    return `rgb(${Math.round(c[0] * 255)},${Math.round(c[1] * 255)},${Math.round(c[2] * 255)})`;
  }
  return SAFE[k % SAFE.length];
}

function luminance(css) {
  const m = /^#(..)(..)(..)$/.exec(css) || [];
  let r, g, b;
  if (m.length) [r, g, b] = [1, 2, 3].map((i) => parseInt(m[i], 16) / 255);
  else [r, g, b] = (css.match(/\d+/g) || [255, 255, 255]).map((x) => x / 255);
  return 0.2126 * r + 0.7152 * g + 0.0722 * b;
}

/** Sets up a canvas for its CSS size at the device pixel ratio; returns CSS width, height. */
export function fit(canvas) {
  const r = canvas.getBoundingClientRect();
  const dpr = Math.min(window.devicePixelRatio || 1, 3);
  const w = Math.max(1, Math.round(r.width * dpr));
  const h = Math.max(1, Math.round(r.height * dpr));
  if (canvas.width !== w || canvas.height !== h) {
    canvas.width = w;
    canvas.height = h;
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(w / Math.max(r.width, 1), 0, 0, h / Math.max(r.height, 1), 0, 0);
  return { ctx, w: r.width, h: r.height };
}

/** Table background with a faint grid (one line per 8 model pixels). */
export function table(ctx, size) {
  ctx.fillStyle = "#07090d";
  ctx.fillRect(0, 0, size, size);
  ctx.strokeStyle = "rgba(255,255,255,0.045)";
  ctx.lineWidth = 1;
  ctx.beginPath();
  for (let i = 1; i < 8; i++) {
    const p = Math.round((i * size) / 8) + 0.5;
    ctx.moveTo(p, 0);
    ctx.lineTo(p, size);
    ctx.moveTo(0, p);
    ctx.lineTo(size, p);
  }
  ctx.stroke();
}

/** Polyline through frames [from, to] of a flat video (`balls` balls per frame). */
function pathOf(ctx, flat, balls, k, from, to, s) {
  ctx.beginPath();
  for (let f = from; f <= to; f++) {
    const x = flat[(f * balls + k) * 2] * s;
    const y = flat[(f * balls + k) * 2 + 1] * s;
    if (f === from) ctx.moveTo(x, y);
    else ctx.lineTo(x, y);
  }
}

export function truthPath(ctx, video, balls, k, to, s, colour) {
  if (to < 1) return;
  ctx.save();
  ctx.lineJoin = ctx.lineCap = "round";
  ctx.strokeStyle = "rgba(0,0,0,0.7)";
  ctx.lineWidth = s * 0.9;
  pathOf(ctx, video, balls, k, 0, to, s);
  ctx.stroke();
  ctx.strokeStyle = colour;
  ctx.lineWidth = s * 0.5;
  ctx.stroke();
  ctx.restore();
}

/** Predicted path: from the last input frame `start` (a truth state) through the prediction. */
export function predPath(ctx, start, pred, balls, k, upto, s, colour) {
  if (upto < 0) return;
  ctx.save();
  ctx.lineJoin = ctx.lineCap = "butt";
  const dash = PRED_DASH[k % PRED_DASH.length].map((d) => d * 2 * s);
  ctx.beginPath();
  ctx.moveTo(start[2 * k] * s, start[2 * k + 1] * s);
  for (let j = 0; j <= upto; j++) ctx.lineTo(pred[(j * balls + k) * 2] * s, pred[(j * balls + k) * 2 + 1] * s);
  ctx.setLineDash(dash);
  ctx.strokeStyle = "rgba(0,0,0,0.75)";
  ctx.lineWidth = s * 0.75;
  ctx.stroke();
  ctx.strokeStyle = colour;
  ctx.lineWidth = s * 0.38;
  ctx.stroke();
  ctx.restore();
}

export function ball(ctx, x, y, r, s, colour, label, { cue = false, alpha = 1 } = {}) {
  ctx.save();
  ctx.globalAlpha = alpha;
  ctx.shadowColor = colour;
  ctx.shadowBlur = r * s * 0.9;
  ctx.fillStyle = colour;
  ctx.beginPath();
  ctx.arc(x * s, y * s, r * s, 0, Math.PI * 2);
  ctx.fill();
  ctx.shadowBlur = 0;
  ctx.fillStyle = luminance(colour) > 0.45 ? "#111" : "#fff";
  ctx.font = `600 ${Math.max(9, r * s * 1.05)}px system-ui, sans-serif`;
  ctx.textAlign = "center";
  ctx.textBaseline = "middle";
  ctx.fillText(label, x * s, y * s + 0.5);
  if (cue) {
    ctx.strokeStyle = "#fff";
    ctx.lineWidth = Math.max(1.5, s * 0.25);
    ctx.setLineDash([s * 0.7, s * 0.5]);
    ctx.beginPath();
    ctx.arc(x * s, y * s, r * s + s * 0.9, 0, Math.PI * 2);
    ctx.stroke();
  }
  ctx.restore();
}

/** Predicted position: a dashed ring with the ball's number. */
export function ghost(ctx, x, y, r, s, colour, label) {
  ctx.save();
  ctx.strokeStyle = colour;
  ctx.lineWidth = Math.max(1.5, s * 0.3);
  ctx.setLineDash([s * 0.6, s * 0.4]);
  ctx.beginPath();
  ctx.arc(x * s, y * s, r * s, 0, Math.PI * 2);
  ctx.stroke();
  ctx.setLineDash([]);
  ctx.fillStyle = colour;
  ctx.font = `600 ${Math.max(8, r * s * 0.8)}px system-ui, sans-serif`;
  ctx.textAlign = "center";
  ctx.textBaseline = "middle";
  ctx.fillText(label, x * s, y * s + 0.5);
  ctx.restore();
}

/** A goal position: a ring of the ball's size with a cross-hair, and a caption beside it. */
export function target(ctx, x, y, r, s, colour, caption) {
  ctx.save();
  ctx.strokeStyle = colour;
  ctx.lineWidth = Math.max(1.5, s * 0.3);
  ctx.beginPath();
  ctx.arc(x * s, y * s, (r + 1) * s, 0, Math.PI * 2);
  ctx.stroke();
  ctx.strokeStyle = "rgba(255,255,255,0.85)";
  ctx.lineWidth = Math.max(1, s * 0.15);
  ctx.beginPath();
  for (const [dx, dy] of [[1, 0], [-1, 0], [0, 1], [0, -1]]) {
    ctx.moveTo((x + dx * (r + 0.4)) * s, (y + dy * (r + 0.4)) * s);
    ctx.lineTo((x + dx * (r + 1.8)) * s, (y + dy * (r + 1.8)) * s);
  }
  ctx.stroke();
  ctx.fillStyle = "rgba(255,255,255,0.85)";
  ctx.font = `${Math.max(10, s * 2.2)}px system-ui, sans-serif`;
  ctx.textBaseline = "bottom";
  ctx.fillText(caption, (x + r + 1.5) * s, (y - r - 0.5) * s);
  ctx.restore();
}

/** The cue: pull-back line from the ball to the pointer, and the strike arrow. */
export function aim(ctx, cue, v, maxSpeed, pull, s, dragging) {
  const speed = Math.hypot(v[0], v[1]);
  ctx.save();
  ctx.lineCap = "round";
  if (pull && dragging) {
    ctx.strokeStyle = "rgba(255,255,255,0.55)";
    ctx.lineWidth = Math.max(1, s * 0.18);
    ctx.setLineDash([s * 0.5, s * 0.5]);
    ctx.beginPath();
    ctx.moveTo(cue[0] * s, cue[1] * s);
    ctx.lineTo(pull[0] * s, pull[1] * s);
    ctx.stroke();
    ctx.setLineDash([]);
    ctx.fillStyle = "rgba(255,255,255,0.8)";
    ctx.beginPath();
    ctx.arc(pull[0] * s, pull[1] * s, s * 0.6, 0, Math.PI * 2);
    ctx.fill();
  }
  if (speed > 1e-3) {
    const len = 3 + speed * 2.2; // table pixels
    const ux = v[0] / speed;
    const uy = v[1] / speed;
    const x0 = cue[0] + ux * 3;
    const y0 = cue[1] + uy * 3;
    const x1 = cue[0] + ux * (3 + len);
    const y1 = cue[1] + uy * (3 + len);
    const t = Math.min(1, speed / maxSpeed);
    ctx.strokeStyle = `hsl(${50 - 50 * t}, 95%, 62%)`;
    ctx.fillStyle = ctx.strokeStyle;
    ctx.lineWidth = s * 0.45;
    ctx.beginPath();
    ctx.moveTo(x0 * s, y0 * s);
    ctx.lineTo(x1 * s, y1 * s);
    ctx.stroke();
    const hx = -uy;
    const hy = ux;
    ctx.beginPath();
    ctx.moveTo((x1 + ux * 1.6) * s, (y1 + uy * 1.6) * s);
    ctx.lineTo((x1 + hx * 1.1) * s, (y1 + hy * 1.1) * s);
    ctx.lineTo((x1 - hx * 1.1) * s, (y1 - hy * 1.1) * s);
    ctx.closePath();
    ctx.fill();
  }
  ctx.restore();
}

// Viridis (readable with every common colour-vision deficiency), 0 -> dark purple, 1 -> yellow.
const VIRIDIS = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
export function heatColor(v) {
  const x = Math.min(1, Math.max(0, v)) * (VIRIDIS.length - 1);
  const i = Math.min(VIRIDIS.length - 2, Math.floor(x));
  const t = x - i;
  const c = VIRIDIS[i].map((a, k) => Math.round(a + (VIRIDIS[i + 1][k] - a) * t));
  return `rgb(${c.join(",")})`;
}

/**
 * Candidate strikes as arrows from the cue ball, length by speed, coloured by the model's cost
 * (lowest = best = yellow); the chosen one drawn thicker and outlined.
 */
export function strikeArrows(ctx, cue, strikes, costs, chosen, s) {
  const n = costs.length;
  let lo = Infinity;
  let hi = -Infinity;
  for (const c of costs) {
    lo = Math.min(lo, c);
    hi = Math.max(hi, c);
  }
  const span = hi - lo || 1;
  ctx.save();
  ctx.lineCap = "round";
  const arrow = (j, width) => {
    const vx = strikes[2 * j];
    const vy = strikes[2 * j + 1];
    const sp = Math.hypot(vx, vy) || 1;
    const [ux, uy] = [vx / sp, vy / sp];
    const x1 = cue[0] + ux * (3 + sp * 2.2);
    const y1 = cue[1] + uy * (3 + sp * 2.2);
    ctx.lineWidth = width;
    ctx.beginPath();
    ctx.moveTo((cue[0] + ux * 2.5) * s, (cue[1] + uy * 2.5) * s);
    ctx.lineTo(x1 * s, y1 * s);
    ctx.stroke();
    ctx.beginPath();
    ctx.arc(x1 * s, y1 * s, width * 0.9, 0, Math.PI * 2);
    ctx.fill();
  };
  // Worst first, so the best lie on top.
  const order = [...Array(n).keys()].sort((a, b) => costs[b] - costs[a]);
  for (const j of order) {
    ctx.strokeStyle = ctx.fillStyle = heatColor(1 - (costs[j] - lo) / span);
    arrow(j, Math.max(1, s * 0.22));
  }
  if (chosen !== null && chosen < n) {
    ctx.strokeStyle = ctx.fillStyle = "#ffffff";
    arrow(chosen, Math.max(2.5, s * 0.6));
    ctx.strokeStyle = ctx.fillStyle = heatColor(1);
    arrow(chosen, Math.max(1.5, s * 0.35));
  }
  ctx.restore();
}

/**
 * A long job's controls while it runs: its start button disabled, Cancel and the progress bar
 * shown. Returns the function that hides them again (the caller re-enables the start button).
 */
export function jobControls(start, cancel, bar) {
  start.disabled = true;
  cancel.hidden = false;
  bar.hidden = false;
  bar.value = 0;
  return () => {
    cancel.hidden = true;
    bar.hidden = true;
  };
}

/** Per-step error bars (pixels), the current step highlighted. */
export function errorChart(canvas, errors, current, k) {
  const { ctx, w, h } = fit(canvas);
  ctx.clearRect(0, 0, w, h);
  ctx.textAlign = "left";
  ctx.fillStyle = "#9aa0ad";
  ctx.font = "11px system-ui, sans-serif";
  ctx.textBaseline = "top";
  if (!errors || errors.length === 0) {
    ctx.fillText("per-step error of the prediction appears after a strike", 4, 4);
    return;
  }
  const fmt = (v) => (v >= 100 ? v.toFixed(0) : v >= 10 ? v.toFixed(1) : v.toFixed(2));
  const left = 40;
  const top = 18;
  const bottom = h - 14;
  const peak = Math.max(...errors);
  const max = Math.max(1, peak) * 1.05;
  const bw = (w - left - 4) / errors.length;
  const j0 = current - k;
  const now = j0 >= 0 && j0 < errors.length ? `; step ${j0 + 1}: ${fmt(errors[j0])} px` : "";
  ctx.fillText(`prediction error per step (px, mean over balls)${now}`, 4, 2);
  for (let j = 0; j < errors.length; j++) {
    const bh = Math.max(1, ((bottom - top) * errors[j]) / max);
    ctx.fillStyle = j === j0 ? "#56b4e9" : j < j0 ? "#4a6f88" : "#2d3442";
    ctx.fillRect(left + j * bw + 0.5, bottom - bh, Math.max(1, bw - 1), bh);
  }
  ctx.fillStyle = "#9aa0ad";
  ctx.textAlign = "right";
  ctx.textBaseline = "middle";
  ctx.fillText(fmt(peak), left - 4, bottom - ((bottom - top) * peak) / max);
  ctx.fillText("0", left - 4, bottom);
  ctx.textBaseline = "top";
  ctx.textAlign = "left";
  ctx.fillText(`frame ${k}`, left, bottom + 1);
  ctx.textAlign = "right";
  ctx.fillText(`frame ${k + errors.length - 1}`, w - 4, bottom + 1);
}

/** Small legend swatch: a line in the ball's colour with its dash pattern. */
export function swatch(canvas, colour, k, predicted) {
  const { ctx, w, h } = fit(canvas);
  ctx.clearRect(0, 0, w, h);
  ctx.lineWidth = 3;
  ctx.strokeStyle = colour;
  if (predicted) ctx.setLineDash(PRED_DASH[k % PRED_DASH.length].map((d) => d * 4));
  ctx.beginPath();
  ctx.moveTo(2, h / 2);
  ctx.lineTo(w - 2, h / 2);
  ctx.stroke();
}

/** A function that runs `paint` at the next animation frame, once however often it is called
 * before then; what `paint` throws goes to `onError`. */
export function onNextFrame(paint, onError) {
  let queued = false;
  return () => {
    if (queued) return;
    queued = true;
    requestAnimationFrame(() => {
      queued = false;
      try {
        paint();
      } catch (e) {
        onError(e);
      }
    });
  };
}

/** Records `canvas` as WebM from now until `playing()` turns false (checked every 100 ms);
 * resolves to the clip. No dependency: the browser's own MediaRecorder. */
export function recordCanvas(canvas, playing) {
  return new Promise((resolve, reject) => {
    const type = typeof MediaRecorder === "undefined" || !canvas.captureStream ? null : ["video/webm;codecs=vp9", "video/webm;codecs=vp8", "video/webm"].find((t) => MediaRecorder.isTypeSupported(t));
    if (!type) {
      reject(new Error("this browser cannot record a canvas as WebM"));
      return;
    }
    const rec = new MediaRecorder(canvas.captureStream(30), { mimeType: type });
    const chunks = [];
    rec.ondataavailable = (e) => e.data.size && chunks.push(e.data);
    rec.onstop = () => resolve(new Blob(chunks, { type: "video/webm" }));
    rec.onerror = (e) => reject(e.error || new Error("recording failed"));
    rec.start(100);
    const poll = () => (playing() ? setTimeout(poll, 100) : setTimeout(() => rec.stop(), 300));
    setTimeout(poll, 100);
  });
}

/** Offers `blob` as a download named `name`. */
export function saveBlob(blob, name) {
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = name;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 60000);
}

/** The clip's file name: the page's link (mode, scene, action), made safe for a file system. */
export function clipName() {
  let hash = location.hash.slice(1);
  try {
    hash = decodeURIComponent(hash);
  } catch {
    // a malformed escape stays as it is; the next line makes it safe
  }
  const scene = hash.replace(/:/g, "-").replace(/[^a-z0-9=.,-]+/gi, "_");
  return `rpin-${scene || "scene"}.webm`;
}

let clipUrl = null; // the last clip's object URL (in the page's state), freed by the next clip

/** Plays the current comparison from its start while recording it, then saves the clip; the
 * clip's facts go to `into` (for the page's state). */
export async function saveClip(canvas, start, playing, into) {
  start();
  const blob = await recordCanvas(canvas, playing);
  const name = clipName();
  if (clipUrl) URL.revokeObjectURL(clipUrl);
  clipUrl = URL.createObjectURL(blob);
  Object.assign(into, { name, bytes: blob.size, type: blob.type, url: clipUrl });
  saveBlob(blob, name);
}
