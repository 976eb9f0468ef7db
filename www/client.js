// Promise wrapper around worker.js, shared by the demo and the benchmark page.

export class Engine {
  constructor({ onProgress, onFatal, pkg = "pkg" } = {}) {
    this.pkg = pkg;
    this.onProgress = onProgress || (() => {});
    this.onFatal = onFatal || (() => {});
    this.pending = new Map();
    this.nextId = 1;
    this.dead = null;
    const url = new URL("./worker.js", import.meta.url);
    if (pkg !== "pkg") url.searchParams.set("pkg", pkg);
    this.worker = new Worker(url, { type: "module", name: `rpin ${pkg}` });
    this.worker.onmessage = (ev) => this.#receive(ev.data);
    this.worker.onerror = (ev) => {
      ev.preventDefault();
      this.#die(`the compute worker failed: ${ev.message || "script error (is the wasm package built?)"}`);
    };
    this.worker.onmessageerror = () => this.#die("the compute worker sent an unreadable message");
  }

  #die(message) {
    if (this.dead) return;
    this.dead = message;
    for (const { reject } of this.pending.values()) reject(new Error(message));
    this.pending.clear();
    this.onFatal(message);
  }

  #receive(m) {
    if (!m) return;
    if (m.type === "progress") return this.onProgress(m);
    if (m.type === "panic") return this.#die(`the wasm module panicked: ${m.message}`);
    const p = this.pending.get(m.rid);
    if (!p) return;
    this.pending.delete(m.rid);
    if (m.ok) p.resolve(m.result);
    else p.reject(new Error(m.error));
  }

  /** Sends one request; resolves with its result, rejects with its error message. */
  call(op, args = {}) {
    if (this.dead) return Promise.reject(new Error(this.dead));
    const id = this.nextId++;
    return new Promise((resolve, reject) => {
      this.pending.set(id, { resolve, reject });
      this.worker.postMessage({ rid: id, op, args });
    });
  }

  /** Stops the worker; pending requests fail, onFatal is not called. */
  terminate(why = "stopped") {
    this.worker.terminate();
    this.dead = this.dead || why;
    for (const { reject } of this.pending.values()) reject(new Error(why));
    this.pending.clear();
  }

  get busy() {
    return this.pending.size > 0;
  }
}

/** Whether the browser offers a WebGPU adapter (checked on the page's thread). */
export async function webgpuAvailable() {
  try {
    if (!navigator.gpu) return { ok: false, why: "navigator.gpu is missing" };
    const a = await navigator.gpu.requestAdapter();
    if (!a) return { ok: false, why: "no WebGPU adapter" };
    return { ok: true, fallback: Boolean(a.isFallbackAdapter || (a.info && a.info.isFallbackAdapter)) };
  } catch (e) {
    return { ok: false, why: e.message };
  }
}

export function median(xs) {
  const s = [...xs].sort((a, b) => a - b);
  const n = s.length;
  return n === 0 ? NaN : n % 2 ? s[(n - 1) / 2] : 0.5 * (s[n / 2 - 1] + s[n / 2]);
}

/** The build manifest written by scripts/build-web.sh (null when absent). */
export async function manifest() {
  try {
    const r = await fetch(new URL("./pkg/build.json", import.meta.url), { cache: "no-cache" });
    return r.ok ? await r.json() : null;
  } catch {
    return null;
  }
}
