// The LightSplat HTTP API, as the viewer uses it. Every call sends the API key when one was
// entered (kept in sessionStorage); every failure becomes an ApiError carrying the server's
// {"error": {"code", "message"}}.

const KEY_STORAGE = "lightsplat.apiKey";

export class ApiError extends Error {
  constructor(
    public status: number,
    public code: string,
    message: string,
  ) {
    super(message);
  }
}

export function apiKey(): string | null {
  return sessionStorage.getItem(KEY_STORAGE);
}

export function setApiKey(key: string | null): void {
  if (key) sessionStorage.setItem(KEY_STORAGE, key);
  else sessionStorage.removeItem(KEY_STORAGE);
}

function headers(extra: Record<string, string> = {}): Record<string, string> {
  const h: Record<string, string> = { ...extra };
  const key = apiKey();
  if (key) h["authorization"] = `Bearer ${key}`;
  return h;
}

async function failure(r: Response): Promise<ApiError> {
  let code = "http_" + r.status;
  let message = `${r.status} ${r.statusText}`;
  try {
    const body = await r.json();
    if (body?.error) {
      code = body.error.code ?? code;
      message = body.error.message ?? message;
    }
  } catch {
    /* not JSON: keep the status line */
  }
  return new ApiError(r.status, code, message);
}

export async function request(path: string, init: RequestInit = {}): Promise<Response> {
  let r: Response;
  try {
    r = await fetch(path, { ...init, headers: headers(init.headers as Record<string, string>) });
  } catch (e) {
    throw new ApiError(0, "network", `the server did not answer (${(e as Error).message})`);
  }
  if (!r.ok) throw await failure(r);
  return r;
}

export async function getJson<T>(path: string): Promise<T> {
  return (await request(path)).json() as Promise<T>;
}

export async function postJson(path: string, body: unknown): Promise<Response> {
  return request(path, {
    method: "POST",
    headers: { "content-type": "application/json" },
    body: JSON.stringify(body),
  });
}

export interface SceneError {
  code: string;
  message: string;
}

export interface Scene {
  id: string;
  name: string;
  status: "queued" | "running" | "ready" | "failed" | "canceled";
  stage?: string;
  views_done?: number;
  views_total?: number;
  counts?: { gaussians: number; views: number; masks_kept: number; clusters: number; gaussians_assigned: number };
  error?: SceneError | string;
  created?: number;
}

export interface Camera {
  name: string;
  width: number;
  height: number;
  fx: number;
  fy: number;
  cx: number;
  cy: number;
  rotation: number[][];
  translation: number[];
  position: number[];
}

export interface ScoredCluster {
  id: number;
  score: number;
  gaussians: number;
}

export interface SelectAnswer {
  clusters: ScoredCluster[];
  count: number;
  gaussians: number;
  encoder: { name: string; dim: number } | null;
  warning: string | null;
  /** False when the query names nothing in the scene (its selection is then empty). */
  match: boolean;
  best_score: number | null;
  /** Its margin over the canonical negatives' (null: not judged). */
  match_score: number | null;
}

export interface Ready {
  status: string;
  backend: string;
  text_encoder: { available: boolean; models?: { name: string; dim: number }[]; error?: string };
}

/** Downloads `path` with progress; `onProgress(loaded, total)` (total 0 when unknown). */
export async function download(
  path: string,
  onProgress: (loaded: number, total: number) => void,
): Promise<Uint8Array> {
  const r = await request(path);
  const total = Number(r.headers.get("content-length") ?? 0);
  if (!r.body) {
    const b = new Uint8Array(await r.arrayBuffer());
    onProgress(b.length, b.length);
    return b;
  }
  const reader = r.body.getReader();
  const chunks: Uint8Array[] = [];
  let loaded = 0;
  for (;;) {
    const { done, value } = await reader.read();
    if (done) break;
    chunks.push(value);
    loaded += value.length;
    onProgress(loaded, total);
  }
  const out = new Uint8Array(loaded);
  let at = 0;
  for (const c of chunks) {
    out.set(c, at);
    at += c.length;
  }
  return out;
}

/** Uploads a scene archive with upload progress (XMLHttpRequest: fetch reports none). */
export function uploadScene(
  file: File,
  name: string,
  onProgress: (sent: number, total: number) => void,
): Promise<{ id: string; status: string }> {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", `/scenes?name=${encodeURIComponent(name)}`);
    const lower = file.name.toLowerCase();
    const type = lower.endsWith(".zip")
      ? "application/zip"
      : lower.endsWith(".tar")
        ? "application/x-tar"
        : "application/gzip";
    xhr.setRequestHeader("content-type", type);
    const key = apiKey();
    if (key) xhr.setRequestHeader("authorization", `Bearer ${key}`);
    xhr.upload.onprogress = (e) => onProgress(e.loaded, e.lengthComputable ? e.total : file.size);
    xhr.onerror = () => reject(new ApiError(0, "network", "the upload was interrupted"));
    xhr.onload = () => {
      let body: any = null;
      try {
        body = JSON.parse(xhr.responseText);
      } catch {
        /* keep null */
      }
      if (xhr.status >= 200 && xhr.status < 300 && body) resolve(body);
      else
        reject(
          new ApiError(
            xhr.status,
            body?.error?.code ?? `http_${xhr.status}`,
            body?.error?.message ?? `${xhr.status} ${xhr.statusText}`,
          ),
        );
    };
    xhr.send(file);
  });
}
