// The viewer in a real browser: headless Chromium (the system's, through puppeteer-core; WebGL2
// on SwiftShader) against a running `lightsplat serve --demo`. Run by tests/it/browser.rs, which
// starts the server and writes the archives; by hand:
//
//   node web/test/e2e.mjs --base http://127.0.0.1:7878 --out web/test/screenshots \
//        [--good scene.tar.gz --bad broken.tar.gz] [--keyed-base URL --key KEY]
//
// Each step prints one line "ok <step> <json>" or "FAIL <step> <why>"; the exit status is the
// number of failed steps. Screenshots of every step go to --out.

import { mkdirSync, readdirSync, readFileSync, rmSync, writeFileSync } from "node:fs";
import { join } from "node:path";
import puppeteer from "puppeteer-core";

const args = Object.fromEntries(
  process.argv
    .slice(2)
    .reduce((acc, a, i, all) => (a.startsWith("--") ? [...acc, [a.slice(2), all[i + 1]]] : acc), []),
);
const base = args.base ?? "http://127.0.0.1:7878";
const out = args.out ?? "web/test/screenshots";
const chromium = process.env.CHROMIUM ?? "/usr/bin/chromium";
/** Below this IoU the highlight is not where the server says the object is (see README). */
const MIN_IOU = Number(process.env.LIGHTSPLAT_MIN_IOU ?? 0.85);
const QUERY = "sofa";
const CAMERA = "frame_00017";
const SCALE = 1;

rmSync(out, { recursive: true, force: true });
mkdirSync(out, { recursive: true });
const downloads = join(out, "downloads");
mkdirSync(downloads, { recursive: true });

let failures = 0;
const results = {};
function ok(step, value = {}) {
  results[step] = value;
  console.log(`ok ${step} ${JSON.stringify(value)}`);
}
function bad(step, why) {
  failures++;
  results[step] = { failed: String(why) };
  console.log(`FAIL ${step} ${why}`);
}
async function step(name, fn) {
  const t0 = Date.now();
  try {
    await fn();
    console.log(`   ${name}: ${((Date.now() - t0) / 1000).toFixed(1)} s`);
  } catch (e) {
    bad(name, e?.stack ?? e);
    try {
      await page.screenshot({ path: join(out, `FAILED-${name}.png`) });
    } catch {
      /* the page is gone */
    }
  }
}

const browser = await puppeteer.launch({
  executablePath: chromium,
  headless: true,
  args: [
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
    "--window-size=1400,900",
  ],
  defaultViewport: { width: 1400, height: 900 },
});
let page = await browser.newPage();
const consoleErrors = [];
page.on("console", (m) => {
  if (m.type() === "error") consoleErrors.push(m.text());
});
page.on("pageerror", (e) => consoleErrors.push(String(e)));

const shot = (name) => page.screenshot({ path: join(out, `${name}.png`) });
const canvasShot = async (name) => (await page.$("#canvas")).screenshot({ path: join(out, `${name}.png`) });

/** Fills the query box, submits and waits for the answer. */
async function query(text, mode = "multi") {
  await page.click(`input[name="mode"][value="${mode}"]`);
  await page.$eval("#query", (e, t) => (e.value = t), text);
  await page.$eval("#query-status", (e) => (e.textContent = ""));
  await page.click("#query-form button");
  await page.waitForFunction(() => /Gaussians/.test(document.querySelector("#query-status").textContent), {
    timeout: 30000,
  });
  await page.evaluate(() => window.lightsplat.settle());
}

async function setRange(id, value) {
  await page.$eval(
    `#${id}`,
    (e, v) => {
      e.value = String(v);
      e.dispatchEvent(new Event("input", { bubbles: true }));
      e.dispatchEvent(new Event("change", { bubbles: true }));
    },
    value,
  );
  await page.evaluate(() => window.lightsplat.settle());
}

/**
 * In the page: the server's mask PNG for (q, camera), scaled to the canvas, and the canvas'
 * pixels. Returns the IoU of "lit" pixels (red channel > litAbove) with "mask > 0.5", plus the
 * precision and recall, and the IoU with a second mask (another object's) for contrast.
 */
async function compareWithMask(q, otherQ, litAbove) {
  return page.evaluate(
    async ({ q, otherQ, camera, litAbove }) => {
      const v = window.lightsplat.view;
      const gl = v.renderer.getContext();
      const w = gl.drawingBufferWidth;
      const h = gl.drawingBufferHeight;
      const px = new Uint8Array(w * h * 4);
      gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
      const lit = new Uint8Array(w * h);
      for (let y = 0; y < h; y++)
        for (let x = 0; x < w; x++) lit[y * w + x] = px[4 * ((h - 1 - y) * w + x)] > litAbove ? 1 : 0;
      async function mask(text) {
        const r = await fetch(`/scenes/demo/select?q=${encodeURIComponent(text)}&mode=multi&format=png&camera=${camera}`);
        if (!r.ok) throw new Error(`mask ${text}: ${r.status}`);
        const bmp = await createImageBitmap(await r.blob());
        const c = new OffscreenCanvas(w, h);
        const ctx = c.getContext("2d");
        ctx.imageSmoothingEnabled = false;
        ctx.drawImage(bmp, 0, 0, w, h);
        const d = ctx.getImageData(0, 0, w, h).data;
        const m = new Uint8Array(w * h);
        for (let i = 0; i < w * h; i++) m[i] = d[4 * i] > 127 ? 1 : 0;
        return m;
      }
      function iou(a, b) {
        let i = 0, u = 0, na = 0, nb = 0;
        for (let k = 0; k < a.length; k++) {
          i += a[k] & b[k];
          u += a[k] | b[k];
          na += a[k];
          nb += b[k];
        }
        return { iou: u ? i / u : 0, precision: na ? i / na : 0, recall: nb ? i / nb : 0, lit: na / a.length, mask: nb / a.length };
      }
      const own = iou(lit, await mask(q));
      const other = iou(lit, await mask(otherQ));
      return { width: w, height: h, ...own, other_query: otherQ, other_iou: other.iou };
    },
    { q, otherQ, camera: CAMERA, litAbove },
  );
}

// ------------------------------------------------------------------ the list
await step("list", async () => {
  await page.goto(`${base}/`, { waitUntil: "load" });
  await page.waitForSelector('#scenes li[data-id="demo"][data-status="ready"]', { timeout: 120000 });
  const webgl2 = await page.evaluate(() => !!document.createElement("canvas").getContext("webgl2"));
  if (!webgl2) throw new Error("this Chromium has no WebGL2 (SwiftShader flags?)");
  const renderer = await page.evaluate(() => {
    const gl = document.createElement("canvas").getContext("webgl2");
    const ext = gl.getExtension("WEBGL_debug_renderer_info");
    return ext ? gl.getParameter(ext.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER);
  });
  await shot("01-scene-list");
  ok("list", { webgl2, renderer });
});

// ------------------------------------------------------------------ open: splats render
await step("open", async () => {
  const t0 = Date.now();
  await page.click('#scenes li[data-id="demo"] button.open-scene');
  await page.waitForFunction(() => window.lightsplat.view?.count > 0, { timeout: 120000 });
  await page.waitForFunction(() => window.lightsplat.view.coverage() > 0.05, { timeout: 60000, polling: 200 });
  const ms = Date.now() - t0;
  const info = await page.evaluate(() => ({
    count: window.lightsplat.view.count,
    coverage: window.lightsplat.view.coverage(),
    path: location.pathname,
    ply_bytes: window.lightsplat.state.plyBytes,
  }));
  if (info.path !== "/scenes/demo/view") throw new Error(`the address is ${info.path}`);
  await shot("02-scene-open");
  ok("open", { ...info, ms_to_first_lit_frame: ms });
});

// ------------------------------------------------------------------ query → highlight == server mask
await step("query", async () => {
  const jumped = await page.evaluate((c, s) => window.lightsplat.jumpToCamera(c, s), CAMERA, SCALE);
  if (!jumped) throw new Error(`no camera ${CAMERA}`);
  await page.evaluate(() => window.lightsplat.settle());
  await canvasShot("03-camera-plain");
  await query(QUERY, "multi");
  // The default look (the rest dimmed to 0.25), for people.
  await canvasShot("04-query-highlight");
  await shot("04-query-highlight-page");
  // The rest hidden: what is drawn is the selection alone, as the server's mask renders it.
  await setRange("dim", 0);
  await canvasShot("05-query-selection-only");
  const m = await compareWithMask(QUERY, "table", 100);
  const listed = await page.$$eval("#clusters li", (l) => l.length);
  if (listed < 1) throw new Error("no scored clusters listed");
  if (!(m.iou >= MIN_IOU)) throw new Error(`IoU ${m.iou.toFixed(3)} < ${MIN_IOU}: ${JSON.stringify(m)}`);
  if (!(m.other_iou < 0.2)) throw new Error(`the highlight matches another object's mask too: ${JSON.stringify(m)}`);
  // Toggling the clusters off leaves nothing lit.
  await page.$$eval("#clusters li input[type=checkbox]", (boxes) =>
    boxes.forEach((b) => {
      b.checked = false;
      b.dispatchEvent(new Event("change"));
    }),
  );
  await page.evaluate(() => window.lightsplat.settle());
  const off = await compareWithMask(QUERY, "table", 100);
  if (off.lit > 0.001) throw new Error(`clusters toggled off but ${off.lit} of the pixels are lit`);
  const latency = await page.$eval("#query-status", (e) => e.textContent);
  ok("query", { ...m, clusters_listed: listed, status: latency, lit_after_toggling_off: off.lit, min_iou: MIN_IOU });
  await setRange("dim", 0.25);
});

// ------------------------------------------------------------------ a query that names nothing
await step("no-match", async () => {
  await query("a purple elephant");
  const shown = await page.$eval("#no-match", (e) => !e.hidden && e.textContent);
  if (!shown || !/No match/.test(shown)) throw new Error(`"No match" is not shown: ${shown}`);
  const lit = await page.evaluate(() => window.lightsplat.selectedClusters().length);
  if (lit !== 0) throw new Error(`${lit} clusters lit for a query that matches nothing`);
  await shot("no-match");
  await page.$eval("#query-status", (e) => (e.textContent = ""));
  await page.click("#best-guess");
  await page.waitForFunction(() => /Gaussians/.test(document.querySelector("#query-status").textContent), {
    timeout: 30000,
  });
  await page.evaluate(() => window.lightsplat.settle());
  const guessed = await page.evaluate(() => window.lightsplat.selectedClusters().length);
  if (guessed === 0) throw new Error("the best guess lights nothing");
  ok("no-match", { text: shown.trim(), best_guess_clusters: guessed });
});

// ------------------------------------------------------------------ click → the cluster under the cursor
await step("pick", async () => {
  await query(QUERY, "top1");
  const target = await page.evaluate(async (camera) => {
    const ls = window.lightsplat;
    const top = ls.selectedClusters()[0];
    const multi = await (await fetch(`/scenes/demo/select?q=sofa&mode=multi&indices=false`)).json();
    const v = ls.view;
    const w = v.canvas.width;
    const h = v.canvas.height;
    const r = await fetch(`/scenes/demo/select?q=sofa&format=png&camera=${camera}`);
    const bmp = await createImageBitmap(await r.blob());
    const c = new OffscreenCanvas(w, h);
    const ctx = c.getContext("2d");
    ctx.drawImage(bmp, 0, 0, w, h);
    const d = ctx.getImageData(0, 0, w, h).data;
    // The most solid pixel of the top cluster's mask, nearest its centroid.
    let sx = 0, sy = 0, n = 0;
    for (let y = 0; y < h; y++) for (let x = 0; x < w; x++) if (d[4 * (y * w + x)] > 240) { sx += x; sy += y; n++; }
    if (!n) return null;
    const cx = sx / n, cy = sy / n;
    let best = null, bestD = Infinity;
    for (let y = 0; y < h; y++)
      for (let x = 0; x < w; x++)
        if (d[4 * (y * w + x)] > 240) {
          const dd = (x - cx) ** 2 + (y - cy) ** 2;
          if (dd < bestD) { bestD = dd; best = { x, y }; }
        }
    const rect = v.canvas.getBoundingClientRect();
    return {
      top,
      sofa: multi.clusters.map((k) => k.id),
      x: rect.left + ((best.x + 0.5) * rect.width) / w,
      y: rect.top + ((best.y + 0.5) * rect.height) / h,
    };
  }, CAMERA);
  if (!target) throw new Error("the top cluster has no solid pixel from this camera");
  // Clear the query, then click.
  await page.$eval("#query", (e) => (e.value = ""));
  await page.click("#query-form button");
  await page.mouse.click(target.x, target.y);
  await page.waitForFunction(() => window.lightsplat.state.picked !== null, { timeout: 10000 });
  await page.evaluate(() => window.lightsplat.settle());
  const picked = await page.evaluate(() => window.lightsplat.state.picked);
  const shown = await page.$eval("#clusters li", (e) => e.textContent);
  await canvasShot("06-picked");
  if (!target.sofa.includes(picked)) throw new Error(`clicked the sofa (clusters ${target.sofa}) but picked cluster ${picked}`);
  ok("pick", { clicked: [Math.round(target.x), Math.round(target.y)], picked, top1: target.top, sofa_clusters: target.sofa, shown });
});

// ------------------------------------------------------------------ segmentation
await step("segment", async () => {
  const classes = "sofa, table, floor, wall, chair, cabinet";
  await page.$eval("#classes", (e, t) => (e.value = t), classes);
  await page.click("#segment-form button");
  await page.waitForFunction(() => document.querySelectorAll("#legend li").length > 0, { timeout: 30000 });
  await page.evaluate(() => window.lightsplat.settle());
  const legend = await page.$$eval("#legend li", (l) => l.map((e) => e.textContent));
  await canvasShot("07-segmentation");
  await shot("07-segmentation-page");
  if (legend.length !== 6) throw new Error(`legend: ${legend}`);
  ok("segment", { legend });
});

// ------------------------------------------------------------------ edit preview + download
await step("edit", async () => {
  await query(QUERY, "multi");
  await setRange("dim", 1);
  const before = await compareWithMask(QUERY, "table", 100);
  await page.click("#edit-remove");
  await page.evaluate(() => window.lightsplat.settle());
  await canvasShot("08-edit-removed");
  const after = await compareWithMask(QUERY, "table", 100);
  await page.click("#edit-reset");
  await page.$eval("#edit-color", (e) => (e.value = "#2080ff"));
  await page.click("#edit-recolor");
  await page.$eval("#edit-factor", (e) => (e.value = "1.3"));
  await page.click("#edit-enlarge");
  await page.evaluate(() => window.lightsplat.settle());
  await canvasShot("09-edit-recolored-enlarged");
  const cdp = await page.createCDPSession();
  await cdp.send("Browser.setDownloadBehavior", { behavior: "allow", downloadPath: downloads });
  await page.click("#edit-download");
  const deadline = Date.now() + 60000;
  let file = null;
  while (Date.now() < deadline) {
    file = readdirSync(downloads).find((f) => f.endsWith(".ply"));
    if (file) break;
    await new Promise((r) => setTimeout(r, 200));
  }
  if (!file) throw new Error("no edited PLY was downloaded");
  const head = readFileSync(join(downloads, file)).subarray(0, 200).toString("latin1");
  if (!head.startsWith("ply\n")) throw new Error(`the download is not a PLY: ${head.slice(0, 40)}`);
  const ops = await page.$$eval("#edit-ops li", (l) => l.map((e) => e.textContent));
  // Removing the selection turns its pixels off: far fewer bright pixels inside its mask.
  if (!(after.precision * after.lit < 0.5 * before.precision * before.lit))
    throw new Error(`removal did not show: before ${JSON.stringify(before)}, after ${JSON.stringify(after)}`);
  ok("edit", { lit_in_mask_before: before.precision * before.lit, lit_in_mask_after_remove: after.precision * after.lit, ops, download: file });
  await page.click("#edit-reset");
  await setRange("dim", 0.25);
});

// ------------------------------------------------------------------ the compact .splat: same Gaussians, same order
await step("compact", async () => {
  const main = page;
  page = await browser.newPage();
  try {
    await page.goto(`${base}/scenes/demo/view?data=splat`, { waitUntil: "load" });
    await page.waitForFunction(() => window.lightsplat?.view?.count > 0, { timeout: 120000 });
    const info = await page.evaluate(() => ({ format: window.lightsplat.state.format, bytes: window.lightsplat.state.plyBytes, count: window.lightsplat.view.count }));
    if (info.format !== "splat" || info.bytes !== 32 * info.count) throw new Error(`not the .splat: ${JSON.stringify(info)}`);
    await page.evaluate((c, s) => window.lightsplat.jumpToCamera(c, s), CAMERA, SCALE);
    await query(QUERY, "multi");
    await setRange("dim", 0);
    const m = await compareWithMask(QUERY, "table", 100);
    await canvasShot("14-compact-selection-only");
    if (!(m.iou >= MIN_IOU)) throw new Error(`IoU ${m.iou.toFixed(3)} < ${MIN_IOU}: ${JSON.stringify(m)}`);
    ok("compact", { ...info, iou: m.iou, other_iou: m.other_iou });
  } finally {
    await page.close();
    page = main;
  }
});

// ------------------------------------------------------------------ the picture for the README
await step("readme-shot", async () => {
  // The free view fitted to the scene, then the training camera at 3.5× its size (the room's
  // walls hide the sofa from outside).
  await page.evaluate(() => window.lightsplat.freeView());
  await page.evaluate(() => window.lightsplat.settle());
  await canvasShot("00-viewer-fit");
  await page.evaluate((c) => window.lightsplat.jumpToCamera(c, 3.5), CAMERA);
  await query(QUERY, "multi");
  await setRange("dim", 0.25);
  await shot("00-viewer-query");
  ok("readme-shot", { file: "00-viewer-query.png" });
});

// ------------------------------------------------------------------ uploads through the page
async function uploadAndWait(path, want) {
  const before = await page.$$eval("#scenes li", (l) => l.map((e) => e.dataset.id));
  const input = await page.$("#upload-input");
  await input.uploadFile(path);
  await page.waitForFunction(
    (known, want) =>
      [...document.querySelectorAll("#scenes li")].some((e) => !known.includes(e.dataset.id) && e.dataset.status === want),
    { timeout: 300000, polling: 250 },
    before,
    want,
  );
  return page.$$eval(
    "#scenes li",
    (l, known) => l.filter((e) => !known.includes(e.dataset.id)).map((e) => ({ id: e.dataset.id, status: e.dataset.status, text: e.textContent })),
    before,
  );
}

if (args.good) {
  await step("upload", async () => {
    const added = await uploadAndWait(args.good, "ready");
    await shot("10-uploaded-ready");
    ok("upload", { added });
  });
}
if (args.bad) {
  await step("failed-scene", async () => {
    const added = await uploadAndWait(args.bad, "failed");
    const error = await page.$eval(`#scenes li[data-id="${added[0].id}"] .error`, (e) => e.textContent);
    if (!error || error.length < 10) throw new Error(`the failed scene shows no error (${error})`);
    if (/\/input\/|\/tmp\//.test(error)) throw new Error(`the error shows the server's own paths: ${error}`);
    await shot("11-failed-scene");
    ok("failed-scene", { error });
  });
}

// ------------------------------------------------------------------ no WebGL2: the server's picture
await step("fallback", async () => {
  const p = await browser.newPage();
  await p.goto(`${base}/scenes/demo/view?nowebgl`, { waitUntil: "load" });
  await p.waitForFunction(() => document.querySelector("#fallback-image")?.naturalWidth > 0, { timeout: 120000 });
  const size = await p.$eval("#fallback-image", (e) => [e.naturalWidth, e.naturalHeight]);
  await p.screenshot({ path: join(out, "12-fallback.png") });
  await p.close();
  ok("fallback", { image: size });
});

// ------------------------------------------------------------------ a server with an API key
if (args["keyed-base"]) {
  await step("api-key", async () => {
    const p = await browser.newPage();
    await p.goto(`${args["keyed-base"]}/`, { waitUntil: "load" });
    await p.waitForSelector("#key-dialog[open]", { timeout: 30000 });
    await p.screenshot({ path: join(out, "13-api-key.png") });
    await p.type("#key-input", args.key);
    await p.click("#key-save");
    await p.waitForSelector('#scenes li[data-id="demo"]', { timeout: 60000 });
    const stored = await p.evaluate(() => sessionStorage.getItem("lightsplat.apiKey") !== null);
    await p.close();
    ok("api-key", { stored_in_session: stored });
  });
}

const unexpected = consoleErrors.filter((e) => !/favicon|Failed to load resource/.test(e));
if (unexpected.length) console.log(`console errors: ${JSON.stringify(unexpected.slice(0, 10))}`);
writeFileSync(join(out, "results.json"), JSON.stringify(results, null, 2));
await browser.close();
console.log(`${failures ? "FAILED" : "passed"}: ${Object.keys(results).length - failures} of ${Object.keys(results).length} browser steps`);
process.exit(failures);
