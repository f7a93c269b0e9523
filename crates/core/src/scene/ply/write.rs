//! Writing the INRIA 3DGS PLY layout (for tests, synthetic scenes and exports).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use crate::scene::{Gaussians, SceneError};

/// Pre-activation 3DGS parameters, exactly what the PLY stores.
#[derive(Debug, Clone, Default)]
pub struct RawGaussians {
    pub positions: Vec<[f32; 3]>,
    /// `log` of the scales (`scale_0..2`).
    pub log_scales: Vec<[f32; 3]>,
    /// (w, x, y, z); need not be normalized (the reader normalizes), must not be zero.
    pub rotations_wxyz: Vec<[f32; 4]>,
    /// Logit of the opacity.
    pub opacity_logits: Vec<f32>,
    pub sh_degree: u8,
    /// Same layout as [`Gaussians::sh`]: `[n][coeff j][channel c]`, `N·(deg+1)²·3` values.
    pub sh: Vec<f32>,
}

impl RawGaussians {
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Inverse activation of loaded Gaussians. Opacities are clamped to `[1e-6, 1 − 1e-6]`
    /// first, because 0 and 1 have infinite logits; `g.sh` must be loaded (not empty).
    pub fn from_activated(g: &Gaussians) -> RawGaussians {
        RawGaussians {
            positions: g.positions.clone(),
            log_scales: g.scales.iter().map(|s| s.map(f32::ln)).collect(),
            rotations_wxyz: g.rotations.clone(),
            opacity_logits: g
                .opacities
                .iter()
                .map(|&o| {
                    let o = o.clamp(1e-6, 1.0 - 1e-6);
                    (o / (1.0 - o)).ln()
                })
                .collect(),
            sh_degree: g.sh_degree,
            sh: g.sh.clone(),
        }
    }
}

/// Writes `raw` as binary little-endian PLY with the trainer's property order
/// `x y z nx ny nz f_dc_0..2 f_rest_* opacity scale_0..2 rot_0..3` (normals written as 0).
pub fn write_ply(path: &Path, raw: &RawGaussians) -> Result<(), SceneError> {
    let n = raw.len();
    if raw.sh_degree > 3 {
        return Err(SceneError::Inconsistent(format!(
            "{}: SH degree {} not supported (0..=3)",
            path.display(),
            raw.sh_degree
        )));
    }
    let coeffs = (raw.sh_degree as usize + 1).pow(2);
    let lens_ok = raw.log_scales.len() == n
        && raw.rotations_wxyz.len() == n
        && raw.opacity_logits.len() == n
        && raw.sh.len() == n * coeffs * 3;
    if !lens_ok {
        return Err(SceneError::Inconsistent(format!(
            "{}: RawGaussians arrays disagree: {n} positions, {} scales, {} rotations, \
             {} opacities, {} SH values (expected {})",
            path.display(),
            raw.log_scales.len(),
            raw.rotations_wxyz.len(),
            raw.opacity_logits.len(),
            raw.sh.len(),
            n * coeffs * 3
        )));
    }
    let k = coeffs - 1;
    let mut header = format!("ply\nformat binary_little_endian 1.0\nelement vertex {n}\n");
    for p in [
        "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2",
    ] {
        header.push_str(&format!("property float {p}\n"));
    }
    for i in 0..3 * k {
        header.push_str(&format!("property float f_rest_{i}\n"));
    }
    for p in [
        "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3",
    ] {
        header.push_str(&format!("property float {p}\n"));
    }
    header.push_str("end_header\n");

    let io = |e| SceneError::io(path, e);
    let mut w = BufWriter::new(File::create(path).map_err(io)?);
    w.write_all(header.as_bytes()).map_err(io)?;
    let mut rec: Vec<f32> = Vec::with_capacity(14 + 3 * coeffs);
    for (i, sh) in raw.sh.chunks_exact(coeffs * 3).enumerate().take(n) {
        rec.clear();
        // Lengths were checked above, so `get` never misses; it keeps indexing panic-free.
        let (Some(p), Some(s), Some(r), Some(&o)) = (
            raw.positions.get(i),
            raw.log_scales.get(i),
            raw.rotations_wxyz.get(i),
            raw.opacity_logits.get(i),
        ) else {
            break;
        };
        rec.extend_from_slice(p);
        rec.extend_from_slice(&[0.0; 3]);
        rec.extend(sh.iter().take(3));
        // Memory is [coeff][channel]; disk is channel-major f_rest_{c*K + j-1}.
        for c in 0..3 {
            rec.extend(sh.iter().skip(3 + c).step_by(3));
        }
        rec.push(o);
        rec.extend_from_slice(s);
        rec.extend_from_slice(r);
        for v in &rec {
            w.write_all(&v.to_le_bytes()).map_err(io)?;
        }
    }
    w.flush().map_err(io)
}
