//! INRIA 3DGS point clouds: locating `point_cloud.ply`, reading it (by property name, streaming
//! the body so multi-GB files never sit in memory twice) and writing it back.
//!
//! The header is parsed by `ply-rs-bw`; the body is decoded here because the crate's element
//! reader allocates a map per vertex, which is far too slow and large for millions of Gaussians.

mod header;
mod stream;
mod write;

#[cfg(test)]
mod tests;

use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

use super::{Gaussians, SceneError};
use header::{Field, VertexLayout};

pub use stream::{get_f32, set_f32, GaussianOffsets, PlyStream, Record};
pub use write::{write_ply, RawGaussians};

/// Checks a PLY's header and size without reading its body: binary little-endian, the 3DGS
/// properties present, no duplicate names, and as many bytes as the vertex count promises.
/// Returns the vertex count (the caller decides whether 0 is acceptable).
pub fn check_header(path: &Path) -> Result<usize, SceneError> {
    let file = File::open(path).map_err(|e| SceneError::io(path, e))?;
    let file_len = file.metadata().map_err(|e| SceneError::io(path, e))?.len();
    check_header_from_reader(path, &mut BufReader::new(file), file_len)
}

/// [`check_header`] on an open reader whose total length (header and body) is `len`; `path`
/// only names the input in errors.
pub fn check_header_from_reader(
    path: &Path,
    reader: &mut impl BufRead,
    len: u64,
) -> Result<usize, SceneError> {
    Ok(header::read_layout(path, reader, len)?.count)
}

/// `point_cloud.ply` at the scene root, else the highest-numbered
/// `point_cloud/iteration_<N>/point_cloud.ply` (the 3DGS trainer's output layout).
pub fn find_point_cloud(scene_root: &Path) -> Result<PathBuf, SceneError> {
    super::inputs::find_ply(scene_root)
        .map(|(path, _, _)| path)
        .ok_or_else(|| {
            SceneError::Missing(format!(
                "no point cloud: neither {} nor {}/iteration_<N>/point_cloud.ply exists",
                scene_root.join("point_cloud.ply").display(),
                scene_root.join("point_cloud").display()
            ))
        })
}

/// Records decoded per read call; bounds the chunk buffer to a few MiB whatever the file size.
const CHUNK_BYTES: usize = 4 << 20;

/// Reads an INRIA 3DGS PLY and activates its values (exp scales, sigmoid opacity, unit
/// quaternions). With `with_sh == false` the SH coefficients are skipped (`sh` stays empty) but
/// `sh_degree` is still reported.
pub fn read_gaussians(path: &Path, with_sh: bool) -> Result<Gaussians, SceneError> {
    let file = File::open(path).map_err(|e| SceneError::io(path, e))?;
    let file_len = file.metadata().map_err(|e| SceneError::io(path, e))?.len();
    read_gaussians_from_reader(path, &mut BufReader::new(file), file_len, with_sh)
}

/// [`read_gaussians`] from an open reader whose total length (header and body) is `len`: the
/// vertex count is checked against `len` before anything is allocated. `path` only names the
/// input in errors.
pub fn read_gaussians_from_reader(
    path: &Path,
    reader: &mut impl BufRead,
    len: u64,
    with_sh: bool,
) -> Result<Gaussians, SceneError> {
    let layout = header::read_layout(path, reader, len)?;

    let n = layout.count;
    let deg = layout.sh_degree;
    let coeffs = (deg as usize + 1) * (deg as usize + 1);
    // `n` was checked against the file length, so these allocations are bounded by the file size.
    let mut g = Gaussians {
        positions: Vec::with_capacity(n),
        scales: Vec::with_capacity(n),
        rotations: Vec::with_capacity(n),
        opacities: Vec::with_capacity(n),
        sh_degree: deg,
        sh: Vec::with_capacity(if with_sh { n * coeffs * 3 } else { 0 }),
    };

    // Skip elements stored before `vertex` (rare, but legal PLY).
    skip_bytes(path, reader, layout.body_skip)?;

    let rs = layout.record_size;
    let per_chunk = (CHUNK_BYTES / rs).max(1);
    let mut buf = vec![0u8; per_chunk * rs];
    let mut done = 0usize;
    while done < n {
        let k = per_chunk.min(n - done);
        let bytes = buf
            .get_mut(..k * rs)
            .ok_or_else(|| SceneError::malformed(path, "internal chunk sizing error"))?;
        reader.read_exact(bytes).map_err(|e| {
            SceneError::malformed(
                path,
                format!("truncated body while reading vertex {done}: {e}"),
            )
        })?;
        for (i, rec) in bytes.chunks_exact(rs).enumerate() {
            decode_vertex(path, &layout, rec, done + i, with_sh, &mut g)?;
        }
        done += k;
    }
    Ok(g)
}

fn skip_bytes(path: &Path, reader: &mut impl Read, n: u64) -> Result<(), SceneError> {
    let copied = std::io::copy(&mut reader.take(n), &mut std::io::sink())
        .map_err(|e| SceneError::io(path, e))?;
    if copied != n {
        return Err(SceneError::malformed(
            path,
            "truncated before the vertex element",
        ));
    }
    Ok(())
}

/// Reads one property and rejects NaN/Inf, naming the property and the vertex.
fn value(path: &Path, f: &Field, rec: &[u8], vertex: usize) -> Result<f32, SceneError> {
    let v = f
        .decode(rec)
        .ok_or_else(|| SceneError::malformed(path, "internal record layout error"))?;
    if !v.is_finite() {
        return Err(SceneError::malformed(
            path,
            format!(
                "non-finite value {v} in property {} of vertex {vertex}",
                f.name
            ),
        ));
    }
    Ok(v)
}

fn decode_vertex(
    path: &Path,
    l: &VertexLayout,
    rec: &[u8],
    i: usize,
    with_sh: bool,
    g: &mut Gaussians,
) -> Result<(), SceneError> {
    let v = |f: &Field| value(path, f, rec, i);
    let [x, y, z] = &l.position;
    g.positions.push([v(x)?, v(y)?, v(z)?]);

    let mut s = [0f32; 3];
    for (out, f) in s.iter_mut().zip(&l.scale) {
        let e = v(f)?.exp();
        // exp overflows f32 above ~88; such a Gaussian cannot be rendered meaningfully.
        if !e.is_finite() {
            return Err(SceneError::malformed(
                path,
                format!("{} of vertex {i} overflows exp()", f.name),
            ));
        }
        *out = e;
    }
    g.scales.push(s);

    // Numerically stable for any finite logit: exp(-x) may be +inf, giving exactly 0.
    g.opacities.push(1.0 / (1.0 + (-v(&l.opacity)?).exp()));

    let mut q = [0f64; 4];
    for (out, f) in q.iter_mut().zip(&l.rotation) {
        *out = v(f)? as f64;
    }
    // f64 so that tiny but valid quaternions do not underflow to zero norm.
    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if norm <= 0.0 {
        return Err(SceneError::malformed(
            path,
            format!("zero quaternion (rot_0..3 all 0) at vertex {i}"),
        ));
    }
    g.rotations.push(q.map(|c| (c / norm) as f32));

    if with_sh {
        // `sh_fields` is already in the [coeff j][channel c] order of `Gaussians::sh`.
        for f in &l.sh_fields {
            g.sh.push(v(f)?);
        }
    }
    Ok(())
}
