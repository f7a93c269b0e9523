// Measures the viewer on one scene in headless Chromium (software WebGL on SwiftShader here):
// time from opening /scenes/{id}/view to the first drawn frame with splats on it, the frame
// time while orbiting (mouse drags), and the bytes the page received. Prints one JSON object.
//
//   node web/test/measure.mjs --base http://127.0.0.1:7878 --scene ID [--runs 3] [--size 1280x800]
//        [--data auto|ply|splat] [--orbit STEPS]

import puppeteer from "puppeteer-core";

const args = Object.fromEntries(
  process.argv
    .slice(2)
    .reduce((acc, a, i, all) => (a.startsWith("--") ? [...acc, [a.slice(2), all[i + 1]]] : acc), []),
);
const base = args.base ?? "http://127.0.0.1:7878";
const scene = args.scene ?? "demo";
const runs = Number(args.runs ?? 3);
const [width, height] = (args.size ?? "1280x800").split("x").map(Number);
const orbitSteps = Number(args.orbit ?? 30);
/** ply, splat, or auto (the viewer's own choice). */
const data = args.data ?? "auto";

const browser = await puppeteer.launch({
  executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium",
  headless: true,
  args: ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"],
  defaultViewport: { width, height },
});
const median = (a) => [...a].sort((p, q) => p - q)[Math.floor(a.length / 2)];
const runsOut = [];
for (let run = 0; run < runs; run++) {
  const page = await browser.newPage();
  const cdp = await page.createCDPSession();
  await cdp.send("Network.enable");
  await cdp.send("Network.setCacheDisabled", { cacheDisabled: true });
  const bytes = new Map();
  const urls = new Map();
  cdp.on("Network.requestWillBeSent", (e) => urls.set(e.requestId, new URL(e.request.url).pathname));
  cdp.on("Network.loadingFinished", (e) => bytes.set(e.requestId, e.encodedDataLength));
  const t0 = Date.now();
  await page.goto(`${base}/scenes/${scene}/view${data === "auto" ? "" : `?data=${data}`}`, { waitUntil: "load" });
  await page.waitForFunction(() => window.lightsplat?.view?.count > 0, { timeout: 600000, polling: 100 });
  const parsed = Date.now() - t0;
  await page.waitForFunction(() => window.lightsplat.view.coverage() > 0.02, { timeout: 600000, polling: 100 });
  const firstFrame = Date.now() - t0;
  await page.evaluate(() => window.lightsplat.settle());
  const canvas = await page.evaluate(() => [window.lightsplat.view.canvas.width, window.lightsplat.view.canvas.height]);
  // Orbit: drag across the canvas; each move waits for its frame.
  const box = await (await page.$("#canvas")).boundingBox();
  const cx = box.x + box.width / 2;
  const cy = box.y + box.height / 2;
  await page.mouse.move(cx, cy);
  await page.mouse.down();
  const drawn0 = await page.evaluate(() => window.lightsplat.view.drawn);
  const o0 = Date.now();
  for (let i = 1; i <= orbitSteps; i++) {
    await page.mouse.move(cx + i * 8, cy + Math.sin(i / 5) * 20);
    await page.evaluate(() => window.lightsplat.frames(1));
  }
  const orbitMs = Date.now() - o0;
  const drawn = (await page.evaluate(() => window.lightsplat.view.drawn)) - drawn0;
  await page.mouse.up();
  const sorts = await page.evaluate(() => window.lightsplat.view.frames.durations.length);
  let total = 0;
  const byPath = {};
  for (const [id, n] of bytes) {
    total += n;
    const p = urls.get(id) ?? "?";
    const key = p.startsWith("/assets/") ? "/assets/*" : p;
    byPath[key] = (byPath[key] ?? 0) + n;
  }
  runsOut.push({
    ms_to_parsed: parsed,
    ms_to_first_frame: firstFrame,
    orbit_frames: drawn,
    orbit_ms_per_frame: orbitMs / Math.max(1, drawn),
    canvas,
    bytes_received: total,
    bytes_by_path: byPath,
    frames_recorded: sorts,
  });
  console.error(`run ${run + 1}: ${JSON.stringify(runsOut.at(-1))}`);
  await page.close();
}
const gaussians = await (await fetch(`${base}/scenes/${scene}`)).json();
console.log(
  JSON.stringify(
    {
      scene,
      data,
      gaussians: gaussians.counts?.gaussians,
      window: [width, height],
      runs,
      median_ms_to_parsed: median(runsOut.map((r) => r.ms_to_parsed)),
      median_ms_to_first_frame: median(runsOut.map((r) => r.ms_to_first_frame)),
      median_orbit_ms_per_frame: median(runsOut.map((r) => r.orbit_ms_per_frame)),
      bytes_received: runsOut[0].bytes_received,
      bytes_by_path: runsOut[0].bytes_by_path,
      canvas: runsOut[0].canvas,
    },
    null,
    2,
  ),
);
await browser.close();
