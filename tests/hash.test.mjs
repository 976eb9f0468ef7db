// The page's URL-hash parser: garbage, huge numbers, NaN and unknown keys are named in `bad`
// and ignored; good values pass through.
//
//   node --test tests/hash.test.mjs
import { test } from "node:test";
import assert from "node:assert/strict";
import { parseHash } from "../www/hash.js";

const MAX_SPEED = 8;

test("a good link gives its values and nothing bad", () => {
  const h = parseHash("#mode=phyre&balls=4&seed=4294967295&steps=40&v=1.5,-2&task=00002:026&a=0,0.5,1", MAX_SPEED);
  assert.deepEqual(h, { mode: "phyre", balls: 4, seed: 4294967295, steps: 40, v: [1.5, -2], task: "00002:026", a: [0, 0.5, 1], bad: [] });
  assert.deepEqual(parseHash("", MAX_SPEED), { bad: [] });
});

const BAD = [
  ["#balls=99999999999999999999", ["balls"]],
  ["#balls=3.5&seed=-1", ["balls", "seed"]],
  ["#seed=4294967296&steps=1e400", ["seed", "steps"]],
  ["#seed=&steps=", ["seed", "steps"]],
  ["#seed=NaN&v=NaN,1", ["seed", "v"]],
  ["#v=1e308,1e308", ["v"]],
  ["#v=1,2,3", ["v"]],
  ["#mode=%00&task=../../etc", ["mode", "task"]],
  ["#task=99999:9999&a=NaN,0.5,0.5", ["task", "a"]],
  ["#a=2,2,2", ["a"]],
  ["#a=0.5,0.5", ["a"]],
  ["#%%%garbage&&==", ["%%%garbage", ""]],
  ["#<script>alert(1)</script>", ["<script>alert(1)</script>"]],
];

for (const [hash, bad] of BAD) {
  test(`bad link ${hash}`, () => {
    const h = parseHash(hash, MAX_SPEED);
    assert.deepEqual(h.bad, bad);
    for (const k of bad) assert.ok(!(k in h) || k === "bad", `${k} was used`);
  });
}

test("a known task id that is not in the build passes the parser (the PHYRE tab reports it)", () => {
  assert.deepEqual(parseHash("#task=99999:999", MAX_SPEED), { task: "99999:999", bad: [] });
});
