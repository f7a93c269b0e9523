//! View-dependent colour from spherical harmonics (degree 0..3), INRIA's `computeColorFromSH`.

use rayon::prelude::*;

use crate::scene::Gaussians;

const C0: f32 = 0.282_094_79;
const C1: f32 = 0.488_602_51;
const C2: [f32; 5] = [
    1.092_548_4,
    -1.092_548_4,
    0.315_391_57,
    -1.092_548_4,
    0.546_274_2,
];
const C3: [f32; 7] = [
    -0.590_043_6,
    2.890_611_4,
    -0.457_045_8,
    0.373_176_34,
    -0.457_045_8,
    1.445_305_7,
    -0.590_043_6,
];

/// Colour of every Gaussian seen from `eye`: `0.5 + Σ SH`, clamped at 0. Without SH data the
/// colours are mid grey.
pub fn colours(g: &Gaussians, eye: [f64; 3]) -> Vec<[f32; 3]> {
    let k = g.sh_coeffs();
    if g.sh.len() != g.len() * k * 3 {
        return vec![[0.5; 3]; g.len()];
    }
    (0..g.len())
        .into_par_iter()
        .map(|i| {
            let p = g.positions[i];
            let d = [
                p[0] as f64 - eye[0],
                p[1] as f64 - eye[1],
                p[2] as f64 - eye[2],
            ];
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-12);
            let dir = [(d[0] / n) as f32, (d[1] / n) as f32, (d[2] / n) as f32];
            eval(&g.sh[i * k * 3..(i + 1) * k * 3], g.sh_degree, dir)
        })
        .collect()
}

/// Evaluates one Gaussian's coefficients (`[coeff][channel]`) in direction `dir`.
pub fn eval(sh: &[f32], degree: u8, dir: [f32; 3]) -> [f32; 3] {
    let [x, y, z] = dir;
    let coef = |j: usize, c: usize| sh[j * 3 + c];
    let mut out = [0.0f32; 3];
    for (c, o) in out.iter_mut().enumerate() {
        let mut v = C0 * coef(0, c);
        if degree >= 1 {
            v += -C1 * y * coef(1, c) + C1 * z * coef(2, c) - C1 * x * coef(3, c);
        }
        if degree >= 2 {
            let (xx, yy, zz, xy, yz, xz) = (x * x, y * y, z * z, x * y, y * z, x * z);
            v += C2[0] * xy * coef(4, c)
                + C2[1] * yz * coef(5, c)
                + C2[2] * (2.0 * zz - xx - yy) * coef(6, c)
                + C2[3] * xz * coef(7, c)
                + C2[4] * (xx - yy) * coef(8, c);
            if degree >= 3 {
                v += C3[0] * y * (3.0 * xx - yy) * coef(9, c)
                    + C3[1] * xy * z * coef(10, c)
                    + C3[2] * y * (4.0 * zz - xx - yy) * coef(11, c)
                    + C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * coef(12, c)
                    + C3[4] * x * (4.0 * zz - xx - yy) * coef(13, c)
                    + C3[5] * z * (xx - yy) * coef(14, c)
                    + C3[6] * x * (xx - 3.0 * yy) * coef(15, c);
            }
        }
        *o = (v + 0.5).max(0.0);
    }
    out
}
