// Builds the viewer into dist/: one bundled script, the page and its style sheet.
// Run by scripts/setup.sh (npm ci, then node build.mjs); the daemon serves dist/.
import { build } from "esbuild";
import { copyFileSync, mkdirSync } from "node:fs";

const out = new URL("./dist/", import.meta.url).pathname;
mkdirSync(out, { recursive: true });
await build({
  entryPoints: ["src/main.js"],
  bundle: true,
  minify: true,
  format: "iife",
  target: ["es2020"],
  outfile: out + "app.js",
  legalComments: "linked",
  logLevel: "warning",
});
for (const f of ["index.html", "app.css"]) copyFileSync(`src/${f}`, out + f);
console.log(`built ${out}`);

// The protocol checks the tests run in the browser (not served by the daemon).
const testOut = new URL("./dist-test/", import.meta.url).pathname;
await build({ entryPoints: ["test/vectors.js"], bundle: true, format: "iife", target: ["es2020"], outfile: testOut + "vectors.js", logLevel: "warning" });
await build({ entryPoints: ["test/face.js"], bundle: true, format: "esm", platform: "node", outfile: testOut + "face.mjs", logLevel: "warning" });
