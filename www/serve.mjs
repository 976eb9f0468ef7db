// A tiny static server for the demo (no dependencies).
//
//   node www/serve.mjs [PORT]        (default 8080; PORT=0 picks a free port)
//
// Serves www/ at /, and /pkg/, /weights/, /assets/ from the repository, on 127.0.0.1 only.
// Prints "listening http://127.0.0.1:PORT/" once ready (the browser test reads that line).
import { createServer } from "node:http";
import { createReadStream, promises as fs } from "node:fs";
import { dirname, extname, join, resolve, sep } from "node:path";
import { fileURLToPath } from "node:url";

const www = dirname(fileURLToPath(import.meta.url));
const repo = resolve(www, "..");

// URL prefix -> directory; the first match wins.
const ROOTS = [
  ["/pkg/", join(repo, "pkg")],
  // RPIN_WEIGHTS_DIR serves another folder at /weights/ (the browser test uses it when the
  // trained weights are absent).
  ["/weights/", process.env.RPIN_WEIGHTS_DIR ? resolve(process.env.RPIN_WEIGHTS_DIR) : join(repo, "weights")],
  ["/assets/", join(repo, "assets")],
  ["/", www],
];

const MIME = {
  ".html": "text/html; charset=utf-8",
  ".js": "text/javascript; charset=utf-8",
  ".mjs": "text/javascript; charset=utf-8",
  ".css": "text/css; charset=utf-8",
  ".json": "application/json; charset=utf-8",
  ".wasm": "application/wasm",
  ".png": "image/png",
  ".svg": "image/svg+xml",
  ".ico": "image/x-icon",
  ".txt": "text/plain; charset=utf-8",
  ".safetensors": "application/octet-stream",
  ".bin": "application/octet-stream",
};

/** Maps a request path to {file, dir}: a path inside one of ROOTS and that root, or null. */
function locate(urlPath) {
  let path;
  try {
    path = decodeURIComponent(urlPath);
  } catch {
    return null;
  }
  if (path.includes("\0") || path.includes("\\")) return null;
  for (const [prefix, dir] of ROOTS) {
    if (!path.startsWith(prefix)) continue;
    const rest = path.slice(prefix.length);
    if (rest.split("/").some((part) => part === "..")) return null;
    const file = resolve(dir, "." + sep + rest);
    if (file !== dir && !file.startsWith(dir + sep)) return null;
    return { file, dir };
  }
  return null;
}

/** Maps a request path to a file inside one of ROOTS, or null (never outside a root). */
export function resolvePath(urlPath) {
  const hit = locate(urlPath);
  return hit ? hit.file : null;
}

/**
 * The regular file a request path names, after symlinks: {file, size}, or {code} (403 for a
 * path that leaves its root, symlinks included; 404 for nothing there).
 */
export async function resolveFile(urlPath) {
  const hit = locate(urlPath);
  if (!hit) return { code: 403 };
  let root, file;
  try {
    root = await fs.realpath(hit.dir);
    file = await fs.realpath(hit.file);
    if ((await fs.stat(file)).isDirectory()) file = await fs.realpath(join(file, "index.html"));
  } catch {
    return { code: 404 };
  }
  if (file !== root && !file.startsWith(root + sep)) return { code: 403 };
  const st = await fs.stat(file).catch(() => null);
  if (!st || !st.isFile()) return { code: 404 };
  return { file, size: st.size };
}

// Cross-origin isolation: the threaded CPU package needs shared memory (SharedArrayBuffer).
const ISOLATION = { "Cross-Origin-Opener-Policy": "same-origin", "Cross-Origin-Embedder-Policy": "require-corp" };

async function handle(req, res) {
  const send = (code, text) => {
    res.writeHead(code, { "Content-Type": "text/plain; charset=utf-8", "Cache-Control": "no-store", ...ISOLATION });
    res.end(req.method === "HEAD" ? undefined : text + "\n");
  };
  if (req.method !== "GET" && req.method !== "HEAD") return send(405, "method not allowed");
  let url;
  try {
    url = new URL(req.url, "http://localhost");
  } catch {
    return send(400, "bad request");
  }
  // The raw target too: URL parsing removes "/../" before `resolveFile` could see it.
  const raw = req.url.split("?")[0];
  if (raw.split("/").some((part) => part === ".." || part === ".")) return send(403, "forbidden");
  const hit = await resolveFile(url.pathname);
  if (hit.code === 403) return send(403, "forbidden");
  if (hit.code) return send(404, "not found: " + url.pathname);
  const { file, size } = hit;
  res.writeHead(200, {
    "Content-Type": MIME[extname(file).toLowerCase()] || "application/octet-stream",
    "Content-Length": size,
    "Cache-Control": "no-cache",
    "X-Content-Type-Options": "nosniff",
    ...ISOLATION,
  });
  if (req.method === "HEAD") return res.end();
  createReadStream(file)
    .on("error", () => res.destroy())
    .pipe(res);
}

export function serve(port = 8080, host = "127.0.0.1") {
  return new Promise((ok, fail) => {
    const server = createServer((req, res) => {
      handle(req, res).catch(() => {
        if (!res.headersSent) res.writeHead(500);
        res.end();
      });
    });
    server.once("error", fail);
    server.listen(port, host, () => ok(server));
  });
}

if (process.argv[1] && resolve(process.argv[1]) === fileURLToPath(import.meta.url)) {
  const arg = process.argv[2] ?? process.env.PORT ?? "8080";
  const port = Number(arg);
  if (!Number.isInteger(port) || port < 0 || port > 65535) {
    console.error(`bad port '${arg}'`);
    process.exit(2);
  }
  serve(port).then(
    (server) => console.log(`listening http://127.0.0.1:${server.address().port}/`),
    (e) => {
      console.error(`cannot listen on 127.0.0.1:${port}: ${e.message}`);
      process.exit(1);
    },
  );
}
