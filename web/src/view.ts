// The 3D view of one scene: three.js + Spark, orbit/fly controls, training-camera jumps with
// the camera's exact intrinsics, picking, and on-demand rendering (software WebGL is slow, so
// frames are drawn only while something changes).

import * as THREE from "three";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";
import { SparkRenderer, SplatFileType, SplatMesh } from "@sparkjsdev/spark";
import type { Camera } from "./api";
import { Look } from "./look";

export const NO_CLUSTER = 0xffff;

export interface FrameStats {
  /** performance.now() of each drawn frame's start, and its CPU-side duration (ms). */
  times: number[];
  durations: number[];
}

export class SceneView {
  readonly renderer: THREE.WebGLRenderer;
  readonly scene = new THREE.Scene();
  readonly camera = new THREE.PerspectiveCamera(60, 1, 0.01, 1000);
  readonly controls: OrbitControls;
  readonly spark: SparkRenderer;
  mesh: SplatMesh | null = null;
  look: Look | null = null;
  positions: Float32Array = new Float32Array();
  count = 0;
  /** Set while the view is a training camera's (exact intrinsics); cleared by any interaction. */
  trainingCamera: Camera | null = null;
  /** A fixed pixel size for the canvas (tests, screenshots); null: fill the stage. */
  fixedSize: { width: number; height: number } | null = null;
  up = new THREE.Vector3(0, 1, 0);
  centre = new THREE.Vector3();
  radius = 1;
  frames: FrameStats = { times: [], durations: [] };
  /** Frames drawn since the view was made. */
  drawn = 0;
  private dirtyFrames = 0;
  private keys = new Set<string>();
  private lastTick = performance.now();
  private disposed = false;

  constructor(readonly canvas: HTMLCanvasElement) {
    this.renderer = new THREE.WebGLRenderer({
      canvas,
      antialias: false,
      // Screenshots and pixel reads between frames (the tests, "save image").
      preserveDrawingBuffer: true,
    });
    this.renderer.setClearColor(0x000000, 1);
    this.spark = new SparkRenderer({ renderer: this.renderer, onDirty: () => this.invalidate() });
    this.scene.add(this.spark);
    this.scene.add(this.camera);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.enableDamping = false;
    this.controls.addEventListener("start", () => this.leaveTrainingCamera());
    this.controls.addEventListener("change", () => this.invalidate());
    window.addEventListener("resize", () => this.resize());
    window.addEventListener("keydown", (e) => {
      if ((e.target as HTMLElement)?.closest?.("input, textarea, select")) return;
      this.keys.add(e.key.toLowerCase());
      this.invalidate();
    });
    window.addEventListener("keyup", (e) => this.keys.delete(e.key.toLowerCase()));
    window.addEventListener("blur", () => this.keys.clear());
    this.resize();
    const loop = () => {
      if (this.disposed) return;
      requestAnimationFrame(loop);
      this.tick();
    };
    requestAnimationFrame(loop);
  }

  /** Parses the PLY bytes and shows them; resolves once Spark has the splats. */
  async load(bytes: Uint8Array, name: string, compact = false): Promise<void> {
    this.clear();
    const fileType = compact ? SplatFileType.SPLAT : SplatFileType.PLY;
    const mesh = new SplatMesh({ fileBytes: bytes, fileType, fileName: name });
    await mesh.initialized;
    this.mesh = mesh;
    let n = 0;
    mesh.forEachSplat((i) => {
      if (i + 1 > n) n = i + 1;
    });
    this.count = n;
    const positions = new Float32Array(n * 3);
    mesh.forEachSplat((i, c) => {
      positions[3 * i] = c.x;
      positions[3 * i + 1] = c.y;
      positions[3 * i + 2] = c.z;
    });
    this.positions = positions;
    this.look = new Look(mesh, n);
    this.scene.add(mesh);
    this.measure();
    this.invalidate();
  }

  clear(): void {
    if (this.mesh) {
      this.scene.remove(this.mesh);
      this.mesh.dispose();
    }
    this.mesh = null;
    this.look = null;
    this.count = 0;
    this.positions = new Float32Array();
    this.trainingCamera = null;
    this.invalidate();
  }

  /** The scene's centre and size, robust to floaters: per-axis medians, 90th-percentile radius. */
  private measure(): void {
    const n = this.count;
    if (n === 0) return;
    const step = Math.max(1, Math.floor(n / 50000));
    const xs: number[] = [];
    const ys: number[] = [];
    const zs: number[] = [];
    for (let i = 0; i < n; i += step) {
      xs.push(this.positions[3 * i]);
      ys.push(this.positions[3 * i + 1]);
      zs.push(this.positions[3 * i + 2]);
    }
    const median = (a: number[]) => a.sort((p, q) => p - q)[Math.floor(a.length / 2)];
    this.centre.set(median(xs), median(ys), median(zs));
    const d: number[] = [];
    for (let k = 0; k < xs.length; k++) {
      d.push(Math.hypot(xs[k] - this.centre.x, ys[k] - this.centre.y, zs[k] - this.centre.z));
    }
    d.sort((p, q) => p - q);
    this.radius = Math.max(1e-3, d[Math.floor(d.length * 0.9)]);
  }

  /** World up from the training cameras (OpenCV: image y points down). */
  setCameras(cameras: Camera[]): void {
    const up = new THREE.Vector3();
    for (const c of cameras) up.add(new THREE.Vector3(...c.rotation[1]).negate());
    if (up.lengthSq() > 1e-12) this.up.copy(up.normalize());
    this.camera.up.copy(this.up);
    // OrbitControls reads camera.up when built: rebuild its frame.
    (this.controls as unknown as { _quat: THREE.Quaternion })._quat?.setFromUnitVectors(
      this.camera.up,
      new THREE.Vector3(0, 1, 0),
    );
    (this.controls as unknown as { _quatInverse: THREE.Quaternion })._quatInverse?.copy(
      (this.controls as unknown as { _quat: THREE.Quaternion })._quat.clone().invert(),
    );
  }

  /**
   * Looks at the whole scene from above the side the first training camera saw it from
   * (55° over the horizon: into a room rather than at its outer wall).
   */
  fit(cameras: Camera[]): void {
    this.leaveTrainingCamera();
    const fov = THREE.MathUtils.degToRad(this.camera.fov);
    const dist = (this.radius * 1.1) / Math.sin(fov / 2);
    const side = cameras.length ? new THREE.Vector3(...cameras[0].position).sub(this.centre) : new THREE.Vector3(1, 0, 0);
    side.addScaledVector(this.up, -side.dot(this.up));
    if (side.lengthSq() < 1e-12) side.set(1, 0, 0).addScaledVector(this.up, -this.up.x);
    side.normalize();
    const elevation = THREE.MathUtils.degToRad(55);
    const dir = side.multiplyScalar(Math.cos(elevation)).addScaledVector(this.up, Math.sin(elevation));
    this.camera.position.copy(this.centre).addScaledVector(dir, dist);
    this.camera.near = Math.max(1e-3, dist / 1000);
    this.camera.far = dist * 20;
    this.controls.target.copy(this.centre);
    this.controls.update();
    this.resize();
  }

  /** The view of a training camera: its pose and intrinsics, exactly. */
  jumpTo(c: Camera): void {
    this.trainingCamera = c;
    const R = c.rotation;
    const right = new THREE.Vector3(...R[0]);
    const down = new THREE.Vector3(...R[1]);
    const forward = new THREE.Vector3(...R[2]);
    const basis = new THREE.Matrix4().makeBasis(right, down.clone().negate(), forward.clone().negate());
    this.camera.position.set(c.position[0], c.position[1], c.position[2]);
    this.camera.quaternion.setFromRotationMatrix(basis);
    this.camera.updateMatrixWorld(true);
    // Orbit about a point ahead of the camera, at the scene's distance.
    const ahead = Math.max(this.radius * 0.5, this.camera.position.distanceTo(this.centre));
    this.controls.target.copy(this.camera.position).addScaledVector(forward, ahead);
    this.camera.fov = THREE.MathUtils.radToDeg(2 * Math.atan(c.height / (2 * c.fy)));
    this.resize();
  }

  private intrinsicsProjection(c: Camera): THREE.Matrix4 {
    const { width: w, height: h, fx, fy, cx, cy } = c;
    const near = Math.max(1e-3, this.radius / 1000);
    const far = Math.max(near * 10, this.radius * 100);
    return new THREE.Matrix4().set(
      (2 * fx) / w, 0, 1 - (2 * cx) / w, 0,
      0, (2 * fy) / h, (2 * cy) / h - 1, 0,
      0, 0, -(far + near) / (far - near), (-2 * far * near) / (far - near),
      0, 0, -1, 0,
    );
  }

  leaveTrainingCamera(): void {
    if (!this.trainingCamera) return;
    this.trainingCamera = null;
    this.resize();
  }

  /** Sizes the drawing buffer to the canvas (or `fixedSize`) and sets the projection. */
  resize(): void {
    const parent = this.canvas.parentElement;
    let width: number;
    let height: number;
    let ratio = window.devicePixelRatio || 1;
    const c = this.trainingCamera;
    if (this.fixedSize) {
      ({ width, height } = this.fixedSize);
      ratio = 1;
      this.canvas.style.width = `${width}px`;
      this.canvas.style.height = `${height}px`;
    } else if (c && parent) {
      // Letterbox to the camera's aspect so its intrinsics fill the canvas exactly.
      const pw = parent.clientWidth;
      const ph = parent.clientHeight;
      const s = Math.min(pw / c.width, ph / c.height);
      width = Math.max(1, Math.floor(c.width * s));
      height = Math.max(1, Math.floor(c.height * s));
      this.canvas.style.width = `${width}px`;
      this.canvas.style.height = `${height}px`;
    } else {
      width = parent?.clientWidth || 640;
      height = parent?.clientHeight || 480;
      this.canvas.style.width = "100%";
      this.canvas.style.height = "100%";
    }
    this.renderer.setPixelRatio(ratio);
    this.renderer.setSize(width, height, false);
    if (c) {
      const p = this.intrinsicsProjection(c);
      this.camera.projectionMatrix.copy(p);
      this.camera.projectionMatrixInverse.copy(p).invert();
    } else {
      this.camera.aspect = width / height;
      this.camera.updateProjectionMatrix();
    }
    this.invalidate();
  }

  /** Draw the next few frames (Spark sorts asynchronously: one change can take several). */
  invalidate(frames = 2): void {
    this.dirtyFrames = Math.max(this.dirtyFrames, frames);
  }

  private tick(): void {
    const now = performance.now();
    const dt = Math.min(0.1, (now - this.lastTick) / 1000);
    this.lastTick = now;
    if (this.keys.size && this.fly(dt)) this.dirtyFrames = Math.max(this.dirtyFrames, 2);
    if (this.dirtyFrames <= 0) return;
    this.dirtyFrames--;
    // No controls.update() here: OrbitControls updates itself on input, and calling it every
    // frame moves the camera by rounding noise, which makes Spark re-sort without end.
    const start = performance.now();
    this.renderer.render(this.scene, this.camera);
    this.drawn++;
    this.frames.times.push(start);
    this.frames.durations.push(performance.now() - start);
    if (this.frames.times.length > 1000) {
      this.frames.times.splice(0, 500);
      this.frames.durations.splice(0, 500);
    }
  }

  /** WASD/QE (shift: faster) move the camera and its orbit centre together. */
  private fly(dt: number): boolean {
    const speed = this.radius * (this.keys.has("shift") ? 1.5 : 0.5) * dt;
    const forward = new THREE.Vector3();
    this.camera.getWorldDirection(forward);
    const right = new THREE.Vector3().crossVectors(forward, this.up).normalize();
    const move = new THREE.Vector3();
    if (this.keys.has("w")) move.add(forward);
    if (this.keys.has("s")) move.sub(forward);
    if (this.keys.has("d")) move.add(right);
    if (this.keys.has("a")) move.sub(right);
    if (this.keys.has("e")) move.add(this.up);
    if (this.keys.has("q")) move.sub(this.up);
    if (move.lengthSq() === 0) return false;
    this.leaveTrainingCamera();
    move.normalize().multiplyScalar(speed);
    this.camera.position.add(move);
    this.controls.target.add(move);
    return true;
  }

  /**
   * The Gaussian under a canvas pixel: Spark's ray–ellipsoid test gives the nearest hit along
   * the ray; the splat whose centre is closest to that point (among those with a cluster, if
   * `clusterIds` is given) is the answer.
   */
  pick(x: number, y: number, clusterIds?: Uint16Array): number | null {
    if (!this.mesh) return null;
    const rect = this.canvas.getBoundingClientRect();
    const ndc = new THREE.Vector2(((x - rect.left) / rect.width) * 2 - 1, -(((y - rect.top) / rect.height) * 2 - 1));
    const ray = new THREE.Raycaster();
    ray.setFromCamera(ndc, this.camera);
    const hits: { distance: number; point: THREE.Vector3; object: THREE.Object3D }[] = [];
    this.mesh.raycast(ray, hits);
    if (!hits.length) return null;
    hits.sort((a, b) => a.distance - b.distance);
    const p = hits[0].point;
    let best = -1;
    let bestD = Infinity;
    const pos = this.positions;
    for (let i = 0; i < this.count; i++) {
      if (clusterIds && clusterIds[i] === NO_CLUSTER) continue;
      const dx = pos[3 * i] - p.x;
      const dy = pos[3 * i + 1] - p.y;
      const dz = pos[3 * i + 2] - p.z;
      const d = dx * dx + dy * dy + dz * dz;
      if (d < bestD) {
        bestD = d;
        best = i;
      }
    }
    // Too far from anything with a cluster: nothing selectable under the cursor.
    if (best < 0 || Math.sqrt(bestD) > this.radius * 0.05) return null;
    return best;
  }

  /** Fraction of canvas pixels that are not the background (a cheap "something is drawn"). */
  coverage(): number {
    const gl = this.renderer.getContext();
    const w = gl.drawingBufferWidth;
    const h = gl.drawingBufferHeight;
    const px = new Uint8Array(w * h * 4);
    gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
    let lit = 0;
    for (let i = 0; i < px.length; i += 4) if (px[i] + px[i + 1] + px[i + 2] > 24) lit++;
    return lit / (w * h);
  }

  dispose(): void {
    this.disposed = true;
    this.clear();
    this.renderer.dispose();
  }
}
