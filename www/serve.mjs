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

/** Maps a request path to a file inside one of ROOTS, or null (never outside a root). */
export function resolvePath(urlPath) {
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
    return file;
  }
  return null;
}

async function handle(req, res) {
  const send = (code, text) => {
    res.writeHead(code, { "Content-Type": "text/plain; charset=utf-8", "Cache-Control": "no-store" });
    res.end(req.method === "HEAD" ? undefined : text + "\n");
  };
  if (req.method !== "GET" && req.method !== "HEAD") return send(405, "method not allowed");
  const url = new URL(req.url, "http://localhost");
  let file = resolvePath(url.pathname);
  if (!file) return send(403, "forbidden");
  let st;
  try {
    st = await fs.stat(file);
    if (st.isDirectory()) {
      file = join(file, "index.html");
      st = await fs.stat(file);
    }
  } catch {
    return send(404, "not found: " + url.pathname);
  }
  if (!st.isFile()) return send(404, "not found: " + url.pathname);
  res.writeHead(200, {
    "Content-Type": MIME[extname(file).toLowerCase()] || "application/octet-stream",
    "Content-Length": st.size,
    "Cache-Control": "no-cache",
    "X-Content-Type-Options": "nosniff",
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
