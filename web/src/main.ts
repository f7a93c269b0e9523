// LightSplat's viewer: the scene list (live status, upload, delete), one scene in 3D, text
// queries lighting up their Gaussians, click-to-select, segmentation colours, edit previews and
// the edited PLY's download. Everything it shows comes from the HTTP API (openapi.yaml).

import "./style.css";
import {
  ApiError,
  type Camera,
  type Ready,
  type Scene,
  type ScoredCluster,
  type SelectAnswer,
  download,
  getJson,
  postJson,
  request,
  setApiKey,
  uploadScene,
} from "./api";
import { REST, SELECTED, classColour, hexRgb } from "./look";
import { NO_CLUSTER, SceneView } from "./view";

const $ = <T extends HTMLElement = HTMLElement>(id: string): T => {
  const e = document.getElementById(id);
  if (!e) throw new Error(`the page has no #${id}`);
  return e as T;
};

// ---------------------------------------------------------------- messages and the API key

let messageTimer = 0;
function say(text: string, kind: "error" | "info" = "error"): void {
  const m = $("message");
  m.textContent = text;
  m.className = kind === "info" ? "info" : "";
  m.hidden = false;
  window.clearTimeout(messageTimer);
  messageTimer = window.setTimeout(() => (m.hidden = true), kind === "info" ? 4000 : 12000);
}

/** Shows an API failure; a 401 asks for the key and retries `retry` once it is given. */
function fail(e: unknown, what: string, retry?: () => void): void {
  if (e instanceof ApiError && e.status === 401) {
    askKey(retry);
    return;
  }
  const text = e instanceof ApiError ? `${e.message} (${e.code})` : String((e as Error)?.message ?? e);
  say(`${what}: ${text}`);
  console.error(what, e);
}

let afterKey: (() => void) | undefined;
function askKey(retry?: () => void): void {
  afterKey = retry;
  const d = $<HTMLDialogElement>("key-dialog");
  if (!d.open) d.showModal();
}

$<HTMLDialogElement>("key-dialog").addEventListener("close", () => {
  const d = $<HTMLDialogElement>("key-dialog");
  if (d.returnValue === "save") {
    setApiKey($<HTMLInputElement>("key-input").value.trim() || null);
    $<HTMLInputElement>("key-input").value = "";
    const retry = afterKey;
    afterKey = undefined;
    retry?.();
    void refreshScenes();
  }
});
$("key-button").addEventListener("click", () => askKey());

// ---------------------------------------------------------------- state

interface Query {
  text: string;
  mode: "top1" | "multi";
  delta: number;
  clusters: ScoredCluster[];
  enabled: Set<number>;
  latencyMs: number;
}

interface EditOp {
  op: "remove" | "recolor" | "scale";
  color?: string;
  factor?: number;
}

const state = {
  scenes: [] as Scene[],
  open: null as Scene | null,
  cameras: [] as Camera[],
  clusterIds: null as Uint16Array | null,
  query: null as Query | null,
  /** Clusters picked by clicking (replaces the query's set). */
  picked: null as number | null,
  segment: null as { classes: string[]; labels: Uint16Array } | null,
  edits: [] as EditOp[],
  loading: false,
  /** performance.now() when the scene was opened, and when its first frame was drawn. */
  openedAt: 0,
  firstFrameAt: 0,
  plyBytes: 0,
  /** What was downloaded: the PLY or the compact .splat. */
  format: "ply" as "ply" | "splat",
  webgl2: hasWebGl2(),
};

function hasWebGl2(): boolean {
  if (new URLSearchParams(location.search).has("nowebgl")) return false;
  try {
    return !!document.createElement("canvas").getContext("webgl2");
  } catch {
    return false;
  }
}

let view: SceneView | null = null;

// ---------------------------------------------------------------- the scene list

const FINAL = new Set(["ready", "failed", "canceled"]);
let pollTimer = 0;

async function refreshScenes(): Promise<void> {
  window.clearTimeout(pollTimer);
  try {
    const { scenes } = await getJson<{ scenes: Scene[] }>("/scenes");
    state.scenes = scenes.sort((a, b) => (b.created ?? 0) - (a.created ?? 0));
    renderScenes();
    const open = state.open && scenes.find((s) => s.id === state.open?.id);
    if (state.open && !open) closeScene("the open scene was deleted");
  } catch (e) {
    fail(e, "listing the scenes", () => void refreshScenes());
  }
  const busy = state.scenes.some((s) => !FINAL.has(s.status));
  pollTimer = window.setTimeout(() => void refreshScenes(), busy ? 1000 : 5000);
}

function errorText(s: Scene): string {
  const e = s.error;
  if (!e) return "";
  return typeof e === "string" ? e : `${e.message} (${e.code})`;
}

function renderScenes(): void {
  const list = $("scenes");
  list.replaceChildren();
  if (!state.scenes.length) {
    const li = document.createElement("li");
    li.className = "muted";
    li.textContent = "No scenes yet.";
    list.append(li);
  }
  for (const s of state.scenes) {
    const li = document.createElement("li");
    li.dataset.id = s.id;
    li.dataset.status = s.status;
    if (state.open?.id === s.id) li.classList.add("open");
    const name = document.createElement("div");
    name.className = "name";
    name.textContent = s.name || s.id;
    const status = document.createElement("div");
    status.className = `status ${s.status}`;
    let text = s.status;
    if (s.status === "running") {
      text += ` · ${s.stage ?? ""}`;
      const unit = s.stage === "preprocess" ? "photos" : "views";
      if (s.views_total) text += ` · ${unit} ${s.views_done ?? 0}/${s.views_total}`;
    }
    if (s.status === "ready" && s.counts) {
      text += ` · ${s.counts.gaussians.toLocaleString()} Gaussians · ${s.counts.clusters} clusters`;
    }
    status.textContent = text;
    li.append(name, status);
    if (s.status === "running" && s.views_total) {
      const p = document.createElement("progress");
      p.max = s.views_total;
      p.value = s.views_done ?? 0;
      li.append(p);
    }
    if (s.status === "queued" || (s.status === "running" && !s.views_total)) {
      li.append(document.createElement("progress"));
    }
    if (s.status === "failed") {
      const err = document.createElement("div");
      err.className = "error";
      err.textContent = errorText(s);
      li.append(err);
    }
    const row = document.createElement("div");
    row.className = "row";
    if (s.status === "ready") {
      const open = document.createElement("button");
      open.textContent = "Open";
      open.className = "open-scene";
      open.addEventListener("click", () => void openScene(s.id, true));
      row.append(open);
    }
    const del = document.createElement("button");
    del.textContent = "Delete";
    del.className = "delete-scene";
    del.addEventListener("click", () => void deleteScene(s));
    row.append(del);
    li.append(row);
    list.append(li);
  }
}

async function deleteScene(s: Scene): Promise<void> {
  if (!window.confirm(`Delete the scene "${s.name || s.id}" and everything derived from it?`)) return;
  try {
    await request(`/scenes/${encodeURIComponent(s.id)}`, { method: "DELETE" });
    say(`deleted ${s.name || s.id}`, "info");
  } catch (e) {
    fail(e, "deleting the scene", () => void deleteScene(s));
  }
  await refreshScenes();
}

// ---------------------------------------------------------------- uploads

const dropzone = $("dropzone");
for (const ev of ["dragenter", "dragover"]) {
  dropzone.addEventListener(ev, (e) => {
    e.preventDefault();
    dropzone.classList.add("over");
  });
}
for (const ev of ["dragleave", "drop"]) dropzone.addEventListener(ev, () => dropzone.classList.remove("over"));
dropzone.addEventListener("drop", (e) => {
  e.preventDefault();
  const file = (e as DragEvent).dataTransfer?.files?.[0];
  if (file) void upload(file);
});
// The whole window accepts a drop too (and a stray drop never navigates away from the page).
window.addEventListener("dragover", (e) => e.preventDefault());
window.addEventListener("drop", (e) => {
  e.preventDefault();
  const file = e.dataTransfer?.files?.[0];
  if (file && !(e.target as HTMLElement)?.closest?.("#dropzone")) void upload(file);
});
$<HTMLInputElement>("upload-input").addEventListener("change", (e) => {
  const input = e.target as HTMLInputElement;
  const file = input.files?.[0];
  if (file) void upload(file);
  input.value = "";
});

async function upload(file: File): Promise<void> {
  if (!/\.(tar|tar\.gz|tgz|zip)$/i.test(file.name)) {
    say(`${file.name}: a scene is uploaded as a .tar, .tar.gz or .zip archive`);
    return;
  }
  const box = $("upload-progress");
  const bar = box.querySelector("progress") as HTMLProgressElement;
  const label = box.querySelector("span") as HTMLSpanElement;
  box.hidden = false;
  const name = file.name.replace(/\.(tar\.gz|tgz|tar|zip)$/i, "");
  try {
    const started = performance.now();
    const answer = await uploadScene(file, name, (sent, total) => {
      bar.max = total || 1;
      bar.value = sent;
      const mbs = sent / 1e6 / Math.max(1e-3, (performance.now() - started) / 1000);
      label.textContent = `${mib(sent)} / ${mib(total)} MiB · ${mbs.toFixed(1)} MB/s`;
    });
    say(`uploaded ${file.name}: scene ${answer.id} is ${answer.status}`, "info");
  } catch (e) {
    fail(e, `uploading ${file.name}`, () => void upload(file));
  } finally {
    box.hidden = true;
  }
  await refreshScenes();
}

const mib = (b: number) => (b / 1048576).toFixed(1);

// ---------------------------------------------------------------- opening a scene

window.addEventListener("popstate", () => void route());

async function route(): Promise<void> {
  const m = /^\/scenes\/([^/]+)\/view\/?$/.exec(location.pathname);
  if (m) await openScene(decodeURIComponent(m[1]), false);
  else closeScene();
}

function closeScene(why?: string): void {
  view?.clear();
  state.open = null;
  state.clusterIds = null;
  state.query = null;
  state.segment = null;
  state.picked = null;
  state.edits = [];
  $("tools").hidden = true;
  $("empty").hidden = false;
  $("crumb").textContent = "";
  $("hud").textContent = "";
  $("fallback").hidden = true;
  if (why) say(why, "info");
  renderScenes();
}

async function openScene(id: string, push: boolean): Promise<void> {
  if (state.loading) return;
  let scene: Scene;
  try {
    scene = await getJson<Scene>(`/scenes/${encodeURIComponent(id)}`);
  } catch (e) {
    fail(e, `opening scene ${id}`, () => void openScene(id, push));
    return;
  }
  if (scene.status !== "ready") {
    say(`scene ${scene.name || id} is ${scene.status}${scene.status === "failed" ? `: ${errorText(scene)}` : ""}; only a ready scene opens`);
    return;
  }
  if (push) history.pushState({}, "", `/scenes/${encodeURIComponent(id)}/view`);
  closeScene();
  state.open = scene;
  state.loading = true;
  state.openedAt = performance.now();
  state.firstFrameAt = 0;
  $("crumb").textContent = `/ ${scene.name || id}`;
  $("empty").hidden = true;
  $("tools").hidden = false;
  renderScenes();
  const base = `/scenes/${encodeURIComponent(id)}`;
  try {
    const [cams, ids] = await Promise.all([
      getJson<{ cameras: Camera[] }>(`${base}/cameras`),
      request(`${base}/cluster-ids`).then((r) => r.arrayBuffer()),
    ]);
    state.cameras = cams.cameras;
    state.clusterIds = new Uint16Array(ids);
    fillCameraList();
    if (!state.webgl2) {
      showFallback();
      return;
    }
    const progress = $("load-progress");
    const bar = progress.querySelector("progress") as HTMLProgressElement;
    const label = progress.querySelector("span") as HTMLSpanElement;
    progress.hidden = false;
    const compact = await useCompact(base);
    state.format = compact ? "splat" : "ply";
    label.textContent = compact ? "writing the compact scene on the server…" : "";
    const bytes = await download(`${base}/${state.format}`, (loaded, total) => {
      bar.max = total || 1;
      bar.value = loaded;
      label.textContent = `scene (${state.format}) ${mib(loaded)} / ${mib(total)} MiB`;
    });
    state.plyBytes = bytes.length;
    label.textContent = "parsing the Gaussians…";
    view ??= new SceneView($<HTMLCanvasElement>("canvas"));
    await view.load(bytes, `${id}.${state.format}`, compact);
    progress.hidden = true;
    if (view.count !== state.clusterIds.length) {
      say(`the PLY has ${view.count} Gaussians but the field ${state.clusterIds.length}: highlighting is off`);
      state.clusterIds = null;
    }
    view.setCameras(state.cameras);
    view.fit(state.cameras);
    requestAnimationFrame(() =>
      requestAnimationFrame(() => {
        state.firstFrameAt = performance.now();
      }),
    );
    hud();
  } catch (e) {
    $("load-progress").hidden = true;
    fail(e, `loading scene ${id}`, () => void openScene(id, false));
  } finally {
    state.loading = false;
  }
}

/** Above this PLY size "auto" downloads the compact .splat (32 B per Gaussian, no SH). */
const COMPACT_ABOVE = 64 << 20;

/** Whether to download the compact .splat: `?data=ply|splat`, else the panel's choice. */
async function useCompact(base: string): Promise<boolean> {
  const asked = new URLSearchParams(location.search).get("data") ?? $<HTMLSelectElement>("scene-data").value;
  if (asked === "splat") return true;
  if (asked === "ply") return false;
  const head = await request(`${base}/ply`, { method: "HEAD" });
  return Number(head.headers.get("content-length") ?? 0) > COMPACT_ABOVE;
}

$<HTMLSelectElement>("scene-data").addEventListener("change", () => {
  if (state.open) void openScene(state.open.id, false);
});

function fillCameraList(): void {
  const sel = $<HTMLSelectElement>("cameras");
  sel.replaceChildren(new Option("training cameras…", ""));
  for (const c of state.cameras) sel.append(new Option(`${c.name} (${c.width}×${c.height})`, c.name));
}

$<HTMLSelectElement>("cameras").addEventListener("change", (e) => {
  const name = (e.target as HTMLSelectElement).value;
  const c = state.cameras.find((k) => k.name === name);
  if (!c) return;
  if (view && state.webgl2) {
    view.jumpTo(c);
    hud();
  } else void showFallback();
});
$("fit").addEventListener("click", () => view?.fit(state.cameras));

function hud(extra = ""): void {
  const parts: string[] = [];
  if (view && state.open) {
    parts.push(`${view.count.toLocaleString()} Gaussians`);
    if (state.plyBytes) parts.push(`${mib(state.plyBytes)} MiB ${state.format === "splat" ? ".splat (no SH)" : "PLY"}`);
    if (view.trainingCamera) parts.push(`camera ${view.trainingCamera.name}`);
    parts.push("drag: orbit · right-drag: pan · wheel: zoom · WASD/QE: fly · click: select");
  }
  if (extra) parts.unshift(extra);
  $("hud").textContent = parts.join(" · ");
}

// ---------------------------------------------------------------- the 2D fallback

async function showFallback(): Promise<void> {
  const box = $("fallback");
  box.hidden = false;
  $("canvas").hidden = true;
  const sel = $<HTMLSelectElement>("cameras");
  const cam = state.cameras.find((c) => c.name === sel.value) ?? state.cameras[0];
  if (!state.open || !cam) return;
  if (!sel.value) sel.value = cam.name;
  const base = `/scenes/${encodeURIComponent(state.open.id)}`;
  const ids = selectedClusters();
  let path: string;
  if (state.query && ids.length) {
    const q = state.query;
    const mode = q.mode === "multi" ? `&mode=multi&delta=${q.delta}` : "";
    path = `${base}/select?q=${encodeURIComponent(q.text)}${mode}&format=png&overlay=true&camera=${encodeURIComponent(cam.name)}`;
  } else {
    path = `${base}/render?camera=${encodeURIComponent(cam.name)}`;
  }
  try {
    const blob = await (await request(path)).blob();
    const img = $<HTMLImageElement>("fallback-image");
    if (img.src.startsWith("blob:")) URL.revokeObjectURL(img.src);
    img.src = URL.createObjectURL(blob);
  } catch (e) {
    fail(e, "rendering on the server", () => void showFallback());
  }
}

// ---------------------------------------------------------------- highlighting

/** The clusters lit now: the picked one, or the query's enabled ones. */
function selectedClusters(): number[] {
  if (state.picked !== null) return [state.picked];
  if (!state.query) return [];
  return state.query.clusters.map((c) => c.id).filter((id) => state.query?.enabled.has(id));
}

/** Writes every splat's style from the current selection or segmentation. */
function restyle(): void {
  const look = view?.look;
  const ids = state.clusterIds;
  if (!look || !ids) {
    if (!state.webgl2 && state.open) void showFallback();
    return;
  }
  const a = look.array;
  const n = look.count;
  const dim = Number($<HTMLInputElement>("dim").value);
  look.dim.value = dim;
  if (state.segment) {
    const labels = state.segment.labels;
    const colours = state.segment.classes.map((_, i) => classColour(i));
    for (let i = 0; i < n; i++) {
      const l = labels[i];
      const c = colours[l];
      if (c) {
        a[4 * i] = c[0];
        a[4 * i + 1] = c[1];
        a[4 * i + 2] = c[2];
        a[4 * i + 3] = 200;
      } else {
        a[4 * i + 3] = REST;
      }
    }
  } else {
    const lit = selectedClusters();
    if (!state.query && state.picked === null) {
      a.fill(0);
    } else {
      const on = new Uint8Array(65536);
      for (const c of lit) on[c] = 1;
      const [r, g, b] = hexRgb(getComputedStyle(document.documentElement).getPropertyValue("--accent") || "#ffb02e");
      const sum = [0, 0, 0];
      let count = 0;
      const pos = view?.positions ?? new Float32Array();
      for (let i = 0; i < n; i++) {
        if (on[ids[i]]) {
          a[4 * i] = r;
          a[4 * i + 1] = g;
          a[4 * i + 2] = b;
          a[4 * i + 3] = SELECTED;
          sum[0] += pos[3 * i];
          sum[1] += pos[3 * i + 1];
          sum[2] += pos[3 * i + 2];
          count++;
        } else {
          a[4 * i + 3] = REST;
        }
      }
      if (count) look.centroid.value.set(sum[0] / count, sum[1] / count, sum[2] / count);
    }
  }
  applyEditUniforms();
  look.changed();
  view?.invalidate();
}

function applyEditUniforms(): void {
  const look = view?.look;
  if (!look) return;
  let remove = 0;
  let recolor = 0;
  let scale = 1;
  for (const op of state.edits) {
    if (op.op === "remove") remove = 1;
    if (op.op === "recolor" && op.color) {
      recolor = 1;
      const [r, g, b] = hexRgb(op.color);
      look.recolor.value.set(r / 255, g / 255, b / 255);
    }
    if (op.op === "scale") scale *= op.factor ?? 1;
  }
  look.edit.value.set(remove, recolor, scale);
  // A preview shows the edited look, not the highlight tint.
  look.tint.value = state.edits.length ? 0 : 0.65;
  const ops = $("edit-ops");
  ops.replaceChildren(
    ...state.edits.map((o) => {
      const li = document.createElement("li");
      li.textContent = o.op === "recolor" ? `recolor to ${o.color}` : o.op === "scale" ? `enlarge ×${o.factor}` : "remove";
      return li;
    }),
  );
}

$<HTMLInputElement>("dim").addEventListener("input", (e) => {
  $("dim-out").textContent = Number((e.target as HTMLInputElement).value).toFixed(2);
  restyle();
});
$<HTMLInputElement>("delta").addEventListener("input", (e) => {
  $("delta-out").textContent = Number((e.target as HTMLInputElement).value).toFixed(3);
});
$<HTMLInputElement>("delta").addEventListener("change", () => {
  if (state.query && currentMode() === "multi") void runQuery();
});
for (const r of document.querySelectorAll<HTMLInputElement>('input[name="mode"]')) {
  r.addEventListener("change", () => {
    if (state.query) void runQuery();
  });
}

function currentMode(): "top1" | "multi" {
  return (document.querySelector<HTMLInputElement>('input[name="mode"]:checked')?.value as "top1" | "multi") ?? "multi";
}

$<HTMLFormElement>("query-form").addEventListener("submit", (e) => {
  e.preventDefault();
  void runQuery();
});
$("best-guess").addEventListener("click", () => void runQuery(true));

/** Asks the server for the query box's text; `bestGuess` selects the best clusters even when
 * the query matches nothing in the scene (`always_select=true`). */
async function runQuery(bestGuess = false): Promise<void> {
  if (!state.open) return;
  $("no-match").hidden = true;
  const text = $<HTMLInputElement>("query").value.trim();
  if (!text) {
    state.query = null;
    state.picked = null;
    renderClusters();
    restyle();
    return;
  }
  const mode = currentMode();
  const delta = Number($<HTMLInputElement>("delta").value);
  const params = new URLSearchParams({ q: text, mode, indices: "false" });
  if (mode === "multi") params.set("delta", String(delta));
  if (bestGuess) params.set("always_select", "true");
  const started = performance.now();
  $("query-status").textContent = "…";
  try {
    const answer = await getJson<SelectAnswer>(`/scenes/${encodeURIComponent(state.open.id)}/select?${params}`);
    const latencyMs = performance.now() - started;
    state.query = {
      text,
      mode,
      delta,
      clusters: answer.clusters,
      enabled: new Set(answer.clusters.map((c) => c.id)),
      latencyMs,
    };
    state.picked = null;
    state.segment = null;
    state.edits = [];
    $("legend").replaceChildren();
    renderClusters();
    let status = `${answer.count.toLocaleString()} of ${answer.gaussians.toLocaleString()} Gaussians · ${latencyMs.toFixed(0)} ms`;
    if (answer.encoder) status += ` · ${answer.encoder.name}`;
    $("query-status").textContent = status;
    if (answer.match === false || bestGuess) {
      // Nothing in the scene stands out for this text: say so instead of lighting noise.
      const z = answer.match_score === null ? "" : `, ${answer.match_score.toFixed(2)}× the negatives' margin`;
      const best = answer.best_score === null ? "" : `best cluster ${answer.best_score.toFixed(3)}${z}`;
      $("no-match-why").textContent = bestGuess ? `${best}; showing the best guess` : `for "${text}" (${best})`;
      $("best-guess").hidden = bestGuess;
      $("no-match").hidden = answer.match !== false;
    }
    if (answer.warning) say(answer.warning, "info");
    hud();
    restyle();
  } catch (e) {
    $("query-status").textContent = "";
    fail(e, `query "${text}"`, () => void runQuery());
  }
}

function renderClusters(): void {
  const list = $("clusters");
  list.replaceChildren();
  const q = state.query;
  if (state.picked !== null) {
    const li = document.createElement("li");
    const n = state.clusterIds?.reduce((k, v) => k + (v === state.picked ? 1 : 0), 0) ?? 0;
    li.textContent = `picked cluster ${state.picked} · ${n.toLocaleString()} Gaussians`;
    li.dataset.cluster = String(state.picked);
    li.className = "picked";
    list.append(li);
    return;
  }
  if (!q) return;
  const top = Math.max(...q.clusters.map((c) => c.score), 1e-6);
  for (const c of q.clusters) {
    const li = document.createElement("li");
    li.dataset.cluster = String(c.id);
    const box = document.createElement("input");
    box.type = "checkbox";
    box.checked = q.enabled.has(c.id);
    box.addEventListener("change", () => {
      if (box.checked) q.enabled.add(c.id);
      else q.enabled.delete(c.id);
      state.edits = [];
      restyle();
    });
    const label = document.createElement("span");
    label.textContent = `#${c.id} · ${c.score.toFixed(3)} · ${c.gaussians.toLocaleString()}`;
    const bar = document.createElement("span");
    bar.className = "bar";
    bar.style.width = `${Math.max(2, (60 * c.score) / top)}px`;
    li.append(box, label, bar);
    list.append(li);
  }
}

// ---------------------------------------------------------------- picking

let downAt: { x: number; y: number } | null = null;
$("canvas").addEventListener("pointerdown", (e) => (downAt = { x: e.clientX, y: e.clientY }));
$("canvas").addEventListener("pointerup", (e) => {
  if (!downAt || Math.hypot(e.clientX - downAt.x, e.clientY - downAt.y) > 4) return;
  downAt = null;
  pickAt(e.clientX, e.clientY);
});

function pickAt(x: number, y: number): number | null {
  if (!view || !state.clusterIds) return null;
  const i = view.pick(x, y, state.clusterIds);
  if (i === null) {
    hud("nothing selectable under the cursor");
    return null;
  }
  const cluster = state.clusterIds[i];
  state.picked = cluster;
  state.segment = null;
  state.edits = [];
  renderClusters();
  restyle();
  hud(`picked Gaussian ${i} → cluster ${cluster}`);
  return cluster;
}

// ---------------------------------------------------------------- segmentation

$<HTMLFormElement>("segment-form").addEventListener("submit", (e) => {
  e.preventDefault();
  void runSegment();
});

async function runSegment(): Promise<void> {
  if (!state.open) return;
  const classes = $<HTMLInputElement>("classes")
    .value.split(",")
    .map((s) => s.trim())
    .filter(Boolean);
  if (!classes.length) {
    state.segment = null;
    $("legend").replaceChildren();
    restyle();
    return;
  }
  try {
    const r = await postJson(`/scenes/${encodeURIComponent(state.open.id)}/segment`, { classes, format: "u16" });
    const labels = new Uint16Array(await r.arrayBuffer());
    state.segment = { classes, labels };
    state.query = null;
    state.picked = null;
    state.edits = [];
    renderClusters();
    const counts = new Array(classes.length).fill(0);
    for (const l of labels) if (l !== NO_CLUSTER && l < counts.length) counts[l]++;
    const legend = $("legend");
    legend.replaceChildren(
      ...classes.map((name, i) => {
        const li = document.createElement("li");
        const sw = document.createElement("span");
        sw.className = "swatch";
        const [cr, cg, cb] = classColour(i);
        sw.style.background = `rgb(${cr},${cg},${cb})`;
        const label = document.createElement("span");
        label.textContent = `${name} · ${counts[i].toLocaleString()}`;
        li.append(sw, label);
        return li;
      }),
    );
    restyle();
  } catch (e) {
    fail(e, "segmenting", () => void runSegment());
  }
}

// ---------------------------------------------------------------- edits

function needSelection(): boolean {
  if (selectedClusters().length) return true;
  say("select something first: a query, or a click on the scene", "info");
  return false;
}

$("edit-remove").addEventListener("click", () => {
  if (!needSelection()) return;
  state.edits.push({ op: "remove" });
  restyle();
});
$("edit-recolor").addEventListener("click", () => {
  if (!needSelection()) return;
  state.edits.push({ op: "recolor", color: $<HTMLInputElement>("edit-color").value });
  restyle();
});
$("edit-enlarge").addEventListener("click", () => {
  if (!needSelection()) return;
  const factor = Number($<HTMLInputElement>("edit-factor").value);
  if (!(factor > 0 && factor <= 10)) {
    say("the enlargement factor is a number in (0, 10]");
    return;
  }
  state.edits.push({ op: "scale", factor });
  restyle();
});
$("edit-reset").addEventListener("click", () => {
  state.edits = [];
  restyle();
});
$("edit-download").addEventListener("click", () => void downloadEdited());

async function downloadEdited(): Promise<void> {
  if (!state.open) return;
  if (!state.edits.length || !needSelection()) {
    say("add an edit (remove, recolor, enlarge) to the selection first", "info");
    return;
  }
  const ops = state.edits.map((o) =>
    o.op === "recolor" ? { op: "recolor", color: o.color } : o.op === "scale" ? { op: "scale", factor: o.factor } : { op: "remove" },
  );
  const body = { selection: { clusters: selectedClusters() }, ops };
  try {
    say("writing the edited PLY on the server…", "info");
    const r = await postJson(`/scenes/${encodeURIComponent(state.open.id)}/edits`, body);
    const blob = await r.blob();
    const a = document.createElement("a");
    a.href = URL.createObjectURL(blob);
    a.download = `${state.open.id}-edited.ply`;
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(a.href), 60000);
    say(`edited PLY: ${mib(blob.size)} MiB, ${r.headers.get("x-lightsplat-edited") ?? "?"} Gaussians edited`, "info");
  } catch (e) {
    fail(e, "editing", () => void downloadEdited());
  }
}

// ---------------------------------------------------------------- start

async function start(): Promise<void> {
  try {
    const ready = await getJson<Ready>("/readyz");
    const enc = ready.text_encoder;
    $("encoder").textContent = `${ready.backend} · ${enc.available ? (enc.models ?? []).map((m) => m.name).join(", ") : `no text encoder: ${enc.error ?? ""}`}`;
  } catch (e) {
    fail(e, "asking the server's state");
  }
  await refreshScenes();
  await route();
}

/** What the browser tests (and a curious person in the console) can reach. */
declare global {
  interface Window {
    lightsplat: unknown;
  }
}
window.lightsplat = {
  state,
  get view() {
    return view;
  },
  selectedClusters,
  pickAt,
  /** Shows a training camera at exactly its resolution times `scale` (device pixels 1:1). */
  jumpToCamera(name: string, scale = 1): boolean {
    const c = state.cameras.find((k) => k.name === name);
    if (!c || !view) return false;
    view.fixedSize = { width: Math.round(c.width * scale), height: Math.round(c.height * scale) };
    view.jumpTo(c);
    $<HTMLSelectElement>("cameras").value = c.name;
    hud();
    return true;
  },
  /**
   * Resolves once what is drawn is up to date: frames are drawn until Spark's depth sort (a
   * worker, a few frames behind a camera move) has caught up, then one more.
   */
  async settle(maxFrames = 60): Promise<number> {
    const ls = window.lightsplat as { frames(n: number): Promise<void> };
    for (let i = 0; i < maxFrames; i++) {
      await ls.frames(1);
      const spark = view?.spark as unknown as { sorting?: boolean; sortDirty?: boolean } | undefined;
      if (!spark?.sorting && !spark?.sortDirty) {
        await ls.frames(1);
        return i + 2;
      }
    }
    return maxFrames;
  },
  /** Back to the free view filling the stage, fitted to the scene. */
  freeView(): void {
    if (!view) return;
    view.fixedSize = null;
    view.fit(state.cameras);
  },
  /** Resolves after `n` more frames are drawn. */
  frames(n: number): Promise<void> {
    return new Promise((resolve) => {
      view?.invalidate(n + 1);
      const target = (view?.drawn ?? 0) + n;
      const check = () => ((view?.drawn ?? 0) >= target ? resolve() : requestAnimationFrame(check));
      requestAnimationFrame(check);
    });
  },
};

void start();
