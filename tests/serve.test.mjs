// www/serve.mjs serves only files inside its roots: traversal in any spelling, NUL bytes,
// backslashes and symlinks that leave a root get 403 or 404, never a file outside.
//
//   node --test tests/serve.test.mjs
import { test, before, after } from "node:test";
import assert from "node:assert/strict";
import { request } from "node:http";
import { mkdtempSync, mkdirSync, readFileSync, symlinkSync, writeFileSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const repo = join(dirname(fileURLToPath(import.meta.url)), "..");
const scratch = mkdtempSync(join(tmpdir(), "rpin-serve-"));
const served = join(scratch, "weights");
const outside = join(scratch, "outside");
mkdirSync(served);
mkdirSync(outside);
const SECRET = "secret outside the served folders";
writeFileSync(join(outside, "secret.txt"), SECRET);
writeFileSync(join(served, "ok.safetensors"), "inside");
symlinkSync(join(outside, "secret.txt"), join(served, "link.txt"));
symlinkSync(outside, join(served, "linkdir"));
symlinkSync(join(served, "ok.safetensors"), join(served, "inner.bin"));
// ROOTS are read when the module loads.
process.env.RPIN_WEIGHTS_DIR = served;
const { serve } = await import(join(repo, "www", "serve.mjs"));

let server;
let port;
before(async () => {
  server = await serve(0);
  port = server.address().port;
});
after(() => {
  server.close();
  rmSync(scratch, { recursive: true, force: true });
});

/** GET with the path sent exactly as written (no client-side normalisation). */
function get(path, method = "GET") {
  return new Promise((ok, fail) => {
    const req = request({ host: "127.0.0.1", port, path, method }, (res) => {
      let body = "";
      res.on("data", (d) => (body += d));
      res.on("end", () => ok({ code: res.statusCode, body }));
    });
    req.on("error", fail);
    req.end();
  });
}

test("files inside the roots are served", async () => {
  const index = await get("/");
  assert.equal(index.code, 200);
  assert.equal(index.body, readFileSync(join(repo, "www", "index.html"), "utf8"));
  assert.equal((await get("/weights/ok.safetensors")).body, "inside");
  // A symlink that stays inside its root is fine.
  assert.equal((await get("/weights/inner.bin")).body, "inside");
  assert.equal((await get("/assets/phyre/LICENSE")).code, 200);
});

const ATTACKS = [
  "/../README.md",
  "/../../../../etc/passwd",
  "/%2e%2e/README.md",
  "/%2e%2e%2fREADME.md",
  "/%2E%2E%2F%2E%2E%2Fetc%2Fpasswd",
  "/assets/%2e%2e%2fCargo.toml",
  "/assets/..%2fCargo.toml",
  "/weights/..%2f..%2fREADME.md",
  "/..%5cREADME.md",
  "/assets/%5c..%5cCargo.toml",
  "/index.html%00.js",
  "/%00",
  "/weights/ok.safetensors%00",
  "//etc/passwd",
  "/assets//etc/passwd",
  "/assets/%2fetc%2fpasswd",
  "/weights/link.txt",
  "/weights/linkdir/secret.txt",
  "/weights/linkdir/",
  "/%",
  "/%E0%A4%A",
  "/./README.md",
];

for (const path of ATTACKS) {
  test(`refused: ${path}`, async () => {
    const r = await get(path);
    assert.ok(r.code === 403 || r.code === 404, `${path}: ${r.code}`);
    assert.ok(!r.body.includes(SECRET) && !r.body.includes("[package]") && !r.body.includes("root:"), `${path} leaked a file`);
  });
}

test("only GET and HEAD", async () => {
  assert.equal((await get("/", "POST")).code, 405);
  assert.equal((await get("/", "HEAD")).code, 200);
});
