// Bundles the viewer into dist/: assets/app-<hash>.js (three, Spark and the app, with Spark's
// WASM inlined as Spark ships it), assets/app-<hash>.css, and index.html naming them. Offline:
// nothing is fetched at run time.
import { build } from "esbuild";
import { mkdirSync, readFileSync, rmSync, writeFileSync } from "node:fs";
import { basename } from "node:path";

const dist = new URL("./dist/", import.meta.url).pathname;
rmSync(dist, { recursive: true, force: true });
mkdirSync(`${dist}assets`, { recursive: true });

const result = await build({
  entryPoints: { app: "src/main.ts" },
  bundle: true,
  format: "esm",
  target: "es2022",
  minify: true,
  sourcemap: "linked",
  outdir: `${dist}assets`,
  entryNames: "[name]-[hash]",
  assetNames: "[name]-[hash]",
  loader: { ".css": "css", ".wasm": "file" },
  metafile: true,
  legalComments: "linked",
  logLevel: "warning",
});

const outputs = Object.keys(result.metafile.outputs).map((p) => basename(p));
const js = outputs.find((f) => /^app-.*\.js$/.test(f));
const css = outputs.find((f) => /^app-.*\.css$/.test(f));
if (!js) throw new Error(`no app bundle among ${outputs.join(", ")}`);
let html = readFileSync("src/index.html", "utf8");
html = html.replace("%APP_JS%", `/assets/${js}`);
html = html.replace("%APP_CSS%", css ? `<link rel="stylesheet" href="/assets/${css}">` : "");
writeFileSync(`${dist}index.html`, html);
let total = 0;
for (const [path, out] of Object.entries(result.metafile.outputs)) {
  total += out.bytes;
  console.log(`  ${basename(path)}  ${(out.bytes / 1024).toFixed(0)} KiB`);
}
console.log(`viewer built into web/dist (${(total / 1024 / 1024).toFixed(1)} MiB)`);
