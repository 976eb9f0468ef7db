// The page's URL hash (mode, scene, shot, PHYRE task and action), parsed without the DOM so it
// can be tested under node.

/**
 * Parses `hash` ("#mode=simb&balls=3..."). Returns the usable values, plus `bad`: the keys
 * whose values cannot be used (garbage, out of range, NaN) or that are unknown. Those are
 * reported and ignored, so a bad link still opens a usable page.
 */
export function parseHash(hash, maxSpeed) {
  const h = new URLSearchParams(String(hash).replace(/^#/, ""));
  const out = {};
  const bad = [];
  const take = (key, parse) => {
    if (!h.has(key)) return;
    const v = parse(h.get(key));
    if (v === undefined) bad.push(key);
    else out[key] = v;
  };
  take("mode", (m) => (m === "simb" || m === "phyre" ? m : undefined));
  take("balls", (x) => {
    const balls = Number(x);
    return Number.isInteger(balls) && balls >= 3 && balls <= 6 ? balls : undefined;
  });
  take("seed", (x) => {
    const seed = x.trim() === "" ? NaN : Number(x);
    return Number.isInteger(seed) && seed >= 0 && seed < 2 ** 32 ? seed : undefined;
  });
  take("steps", (x) => ([20, 40, 60, 96].includes(Number(x)) ? Number(x) : undefined));
  take("v", (x) => {
    const v = x.split(",").map(Number);
    return v.length === 2 && v.every(Number.isFinite) && Math.hypot(v[0], v[1]) <= maxSpeed + 1e-6 ? v : undefined;
  });
  take("task", (x) => (/^\d{5}:\d{3}$/.test(x) ? x : undefined));
  take("a", (x) => {
    const a = x.split(",").map(Number);
    return a.length === 3 && a.every((v) => Number.isFinite(v) && v >= 0 && v <= 1) ? a : undefined;
  });
  const known = new Set(["mode", "balls", "seed", "steps", "v", "task", "a"]);
  for (const k of h.keys()) if (!known.has(k) && !bad.includes(k)) bad.push(k);
  out.bad = bad;
  return out;
}
