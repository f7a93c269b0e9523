// How each Gaussian is drawn: a Spark object modifier that reads one RGBA texel per splat (the
// "style") and applies the highlight, the dimming of the rest, a segmentation colour or an edit
// preview on the GPU. The style is written on the CPU from the cluster ids (a few ms for 1M
// splats); the SH-evaluated colour Spark computes is kept and only blended, so the scene keeps
// its view-dependent look.
//
// Style texel (r, g, b, a), a as a code:
//   a = 0          untouched
//   a = 1          "the rest": colour and opacity times `dim`
//   a = 2..254     blend towards (r, g, b) by a/255 (segmentation)
//   a = 255        the selection: blend towards (r, g, b) by `tint`, then the edit preview

import * as THREE from "three";
import { RgbaArray, SplatMesh, dyno, readRgbaArray } from "@sparkjsdev/spark";

export const REST = 1;
export const SELECTED = 255;

export class Look {
  readonly style: RgbaArray;
  readonly dim = new dyno.DynoFloat({ value: 1 });
  readonly tint = new dyno.DynoFloat({ value: 0.65 });
  /** Edit preview: x = remove (0/1), y = recolour (0/1), z = scale factor. */
  readonly edit = new dyno.DynoVec3({ value: new THREE.Vector3(0, 0, 1) });
  readonly recolor = new dyno.DynoVec3({ value: new THREE.Vector3(1, 1, 1) });
  readonly centroid = new dyno.DynoVec3({ value: new THREE.Vector3() });

  constructor(
    private mesh: SplatMesh,
    readonly count: number,
  ) {
    this.style = new RgbaArray({ capacity: 0 });
    this.style.ensureCapacity(count);
    this.style.count = count;
    const style = this.style;
    const { dim, tint, edit, recolor, centroid } = this;
    mesh.objectModifier = dyno.dynoBlock({ gsplat: dyno.Gsplat }, { gsplat: dyno.Gsplat }, ({ gsplat }) => {
      if (!gsplat) throw new Error("no gsplat");
      const index = dyno.splitGsplat(gsplat).outputs.index;
      const texel = readRgbaArray(style.dyno, index);
      const out = dyno.dyno({
        inTypes: {
          gsplat: dyno.Gsplat,
          texel: "vec4",
          dim: "float",
          tint: "float",
          edit: "vec3",
          recolor: "vec3",
          centroid: "vec3",
        },
        outTypes: { gsplat: dyno.Gsplat },
        inputs: { gsplat, texel, dim, tint, edit, recolor, centroid },
        statements: ({ inputs: i, outputs: o }) =>
          dyno.unindentLines(`
            ${o.gsplat} = ${i.gsplat};
            int code = int(round(${i.texel}.a * 255.0));
            if (code == ${REST}) {
              ${o.gsplat}.rgba *= vec4(vec3(${i.dim}), ${i.dim});
            } else if (code >= 2 && code < ${SELECTED}) {
              ${o.gsplat}.rgba.rgb = mix(${o.gsplat}.rgba.rgb, ${i.texel}.rgb, ${i.texel}.a);
            } else if (code == ${SELECTED}) {
              ${o.gsplat}.rgba.rgb = mix(${o.gsplat}.rgba.rgb, ${i.texel}.rgb, ${i.tint});
              if (${i.edit}.y > 0.5) {
                ${o.gsplat}.rgba.rgb = ${i.recolor};
              }
              if (${i.edit}.x > 0.5) {
                ${o.gsplat}.rgba.a = 0.0;
              }
              float s = ${i.edit}.z;
              ${o.gsplat}.center = ${i.centroid} + (${o.gsplat}.center - ${i.centroid}) * s;
              ${o.gsplat}.scales *= s;
            }
          `),
      }).outputs.gsplat;
      return { gsplat: out };
    });
    mesh.updateGenerator();
  }

  get array(): Uint8Array {
    const a = this.style.array;
    if (!a) throw new Error("style array missing");
    return a;
  }

  /** Call after writing `array` or changing a uniform. */
  changed(styleToo = true): void {
    if (styleToo) this.style.needsUpdate = true;
    this.mesh.updateVersion();
  }
}

/** `#rrggbb` → [r, g, b] in 0..255. */
export function hexRgb(hex: string): [number, number, number] {
  const m = /^#?([0-9a-f]{2})([0-9a-f]{2})([0-9a-f]{2})$/i.exec(hex.trim());
  if (!m) return [255, 208, 0];
  return [parseInt(m[1], 16), parseInt(m[2], 16), parseInt(m[3], 16)];
}

/** Distinct colours for segmentation classes (golden-angle hues). */
export function classColour(i: number): [number, number, number] {
  const c = new THREE.Color().setHSL((i * 0.618034) % 1, 0.75, 0.55);
  return [Math.round(c.r * 255), Math.round(c.g * 255), Math.round(c.b * 255)];
}
