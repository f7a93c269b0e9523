//! Rotating spherical-harmonic colour with its Gaussian. Each band l = 1..3 of 3DGS's real SH
//! basis is closed under rotation, so rotating the object by R maps band-l coefficients by a
//! (2l+1)×(2l+1) matrix. It is computed here numerically in the renderer's own basis
//! ([`crate::render::sh::eval`] conventions, signs included) rather than from Wigner formulas:
//! with Y(d) the band's basis at direction d, the rotated colour is f(Rᵀd), and
//! Y(Rᵀd) = M Y(d) is solved by least squares over well-spread directions; the new
//! coefficients are Mᵀ c.

/// The band-l basis functions of [`crate::render::sh::eval`] (without the DC term) at `d`.
fn basis(l: usize, d: [f64; 3]) -> Vec<f64> {
    let [x, y, z] = d;
    const C1: f64 = 0.488_602_511_902_919_9;
    const C2: [f64; 5] = [
        1.092_548_430_592_079_2,
        -1.092_548_430_592_079_2,
        0.315_391_565_252_520_05,
        -1.092_548_430_592_079_2,
        0.546_274_215_296_039_6,
    ];
    const C3: [f64; 7] = [
        -0.590_043_589_926_643_5,
        2.890_611_442_640_554,
        -0.457_045_799_464_465_8,
        0.373_176_332_590_115_4,
        -0.457_045_799_464_465_8,
        1.445_305_721_320_277,
        -0.590_043_589_926_643_5,
    ];
    let (xx, yy, zz) = (x * x, y * y, z * z);
    match l {
        1 => vec![-C1 * y, C1 * z, -C1 * x],
        2 => vec![
            C2[0] * x * y,
            C2[1] * y * z,
            C2[2] * (2.0 * zz - xx - yy),
            C2[3] * x * z,
            C2[4] * (xx - yy),
        ],
        _ => vec![
            C3[0] * y * (3.0 * xx - yy),
            C3[1] * x * y * z,
            C3[2] * y * (4.0 * zz - xx - yy),
            C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
            C3[4] * x * (4.0 * zz - xx - yy),
            C3[5] * z * (xx - yy),
            C3[6] * x * (xx - 3.0 * yy),
        ],
    }
}

/// Well-spread unit directions (a Fibonacci sphere).
fn directions(n: usize) -> Vec<[f64; 3]> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let y = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - y * y).sqrt();
            let t = golden * i as f64;
            [r * t.cos(), y, r * t.sin()]
        })
        .collect()
}

/// Solves the symmetric positive definite `a x = b` (Gaussian elimination with partial
/// pivoting; `a` is at most 7×7 here).
fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Vec<f64> {
    let n = b.len();
    for col in 0..n {
        let pivot = (col..n)
            .max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))
            .unwrap_or(col);
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in col + 1..n {
            let f = a[row][col] / a[col][col];
            for k in col..n {
                a[row][k] -= f * a[col][k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = vec![0.0; n];
    for row in (0..n).rev() {
        let s: f64 = (row + 1..n).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    x
}

/// For each band l = 1..=3, the matrix T (row-major, (2l+1)²) with new coefficients
/// `c' = T c` after rotating by `r` (row-major 3×3, world → world).
pub fn band_rotations(r: [[f64; 3]; 3]) -> [Vec<f64>; 3] {
    let dirs = directions(64);
    let rt = |d: [f64; 3]| {
        [
            r[0][0] * d[0] + r[1][0] * d[1] + r[2][0] * d[2],
            r[0][1] * d[0] + r[1][1] * d[1] + r[2][1] * d[2],
            r[0][2] * d[0] + r[1][2] * d[1] + r[2][2] * d[2],
        ]
    };
    let band = |l: usize| -> Vec<f64> {
        let m = 2 * l + 1;
        let ys: Vec<Vec<f64>> = dirs.iter().map(|&d| basis(l, d)).collect();
        let yr: Vec<Vec<f64>> = dirs.iter().map(|&d| basis(l, rt(d))).collect();
        // Normal equations: (Yᵀ Y) Mᵀ = Yᵀ Yr, column by column of Mᵀ.
        let mut gram = vec![vec![0.0; m]; m];
        for y in &ys {
            for i in 0..m {
                for j in 0..m {
                    gram[i][j] += y[i] * y[j];
                }
            }
        }
        // mt[i][k]: row i of Mᵀ... solve for each column k of Mᵀ.
        let mut mt = vec![vec![0.0; m]; m];
        for k in 0..m {
            let rhs: Vec<f64> = (0..m)
                .map(|i| ys.iter().zip(&yr).map(|(y, v)| y[i] * v[k]).sum())
                .collect();
            let col = solve(gram.clone(), rhs);
            for i in 0..m {
                mt[i][k] = col[i];
            }
        }
        // Y(Rᵀd) = M Y(d) with M = (Mᵀ)ᵀ; f(Rᵀd) = cᵀ M Y(d), so c' = Mᵀ c.
        mt.into_iter().flatten().collect()
    };
    [band(1), band(2), band(3)]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rot(axis: [f64; 3], deg: f64) -> [[f64; 3]; 3] {
        let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
        let (x, y, z) = (axis[0] / n, axis[1] / n, axis[2] / n);
        let (s, c) = deg.to_radians().sin_cos();
        let t = 1.0 - c;
        [
            [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
            [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
            [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
        ]
    }

    #[test]
    fn a_rotated_band_evaluates_like_the_original_at_the_back_rotated_direction() {
        let r = rot([0.3, -1.0, 0.5], 73.0);
        let t = band_rotations(r);
        for (b, l) in [1usize, 2, 3].into_iter().enumerate() {
            let m = 2 * l + 1;
            let c: Vec<f64> = (0..m).map(|i| (i as f64 * 0.37).sin()).collect();
            let c2: Vec<f64> = (0..m)
                .map(|i| (0..m).map(|k| t[b][i * m + k] * c[k]).sum())
                .collect();
            for d in directions(17) {
                // f'(d) = f(Rᵀ d).
                let back = [
                    r[0][0] * d[0] + r[1][0] * d[1] + r[2][0] * d[2],
                    r[0][1] * d[0] + r[1][1] * d[1] + r[2][1] * d[2],
                    r[0][2] * d[0] + r[1][2] * d[1] + r[2][2] * d[2],
                ];
                let want: f64 = basis(l, back).iter().zip(&c).map(|(y, c)| y * c).sum();
                let got: f64 = basis(l, d).iter().zip(&c2).map(|(y, c)| y * c).sum();
                assert!((want - got).abs() < 1e-9, "band {l}: {want} vs {got}");
            }
        }
        // The identity is the identity.
        let id = band_rotations([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
        for (b, l) in [1usize, 2, 3].into_iter().enumerate() {
            let m = 2 * l + 1;
            for i in 0..m {
                for k in 0..m {
                    let want = if i == k { 1.0 } else { 0.0 };
                    assert!((id[b][i * m + k] - want).abs() < 1e-9);
                }
            }
        }
    }
}
