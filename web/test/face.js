// The cartoon's parts for frames given on stdin (JSON lines: {params, pose, eyes, now}),
// one JSON line of parts each on stdout: tests/test_web_face.py compares them with the
// Python cartoon's, vertex by vertex. Bundled to dist-test/face.mjs and run with node.

import { createInterface } from "node:readline";

import { CartoonFace, PRESETS } from "../src/cartoon.js";
import { HeadMotion } from "../src/head.js";

const rl = createInterface({ input: process.stdin });
rl.on("line", (line) => {
  const f = JSON.parse(line);
  const preset = f.preset ?? "standard";
  // A fresh face per frame, as the test makes a fresh Python face (the mouth latch and the
  // blinks keep state between frames).
  const face = new CartoonFace(PRESETS[preset], { random: () => 0 });
  face.blinker.after = () => Infinity;
  const pose = new HeadMotion().update(f.pose ?? null, f.now ?? 0);
  const params = f.params.map((r) => (r === null ? null : r.map((x) => (x === null ? NaN : x))));
  const parts = face.frame(params, f.now ?? 0, pose, f.eyes ?? null);
  process.stdout.write(JSON.stringify(parts.map((p) => ({ name: p.name, colour: p.colour, tris: Array.from(p.tris) }))) + "\n");
});
