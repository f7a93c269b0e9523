//! `cameras.bin` / `images.bin` (little endian). Every count is checked against the bytes left
//! before anything is allocated or skipped, so a corrupt count is a "truncated" error, never an
//! allocation failure.

use std::fs::File;
use std::io::{BufRead, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use super::model::{
    intrinsics_from_model, model_name, quaternion_from_rotation, Image, Intrinsics,
};
use crate::scene::{Camera, SceneError};

/// Smallest possible records, used to bound counts: camera = id, model, width, height;
/// image = id, q, t, camera id, empty name + NUL, n_points2D.
const MIN_CAMERA_BYTES: u64 = 4 + 4 + 8 + 8;
const MIN_IMAGE_BYTES: u64 = 4 + 7 * 8 + 4 + 1 + 8;
/// One 2D point: f64 x, f64 y, i64 point3D id.
const POINT2D_BYTES: u64 = 24;
/// Image names are file paths; anything longer is corruption, not a name.
const MAX_NAME_BYTES: usize = 4096;

/// A bounds-checked little-endian cursor over a file.
struct Bin<R> {
    path: PathBuf,
    r: R,
    pos: u64,
    len: u64,
}

impl<R: BufRead> Bin<R> {
    /// `len` is the reader's total length, against which every count is checked.
    fn new(path: &Path, r: R, len: u64) -> Bin<R> {
        Bin {
            path: path.to_path_buf(),
            r,
            pos: 0,
            len,
        }
    }

    fn left(&self) -> u64 {
        self.len.saturating_sub(self.pos)
    }

    fn truncated(&self, what: &str, need: u64) -> SceneError {
        SceneError::malformed(
            &self.path,
            format!(
                "truncated: {what} needs {need} bytes at offset {} but the file has {} bytes",
                self.pos, self.len
            ),
        )
    }

    fn bytes<const N: usize>(&mut self, what: &str) -> Result<[u8; N], SceneError> {
        if self.left() < N as u64 {
            return Err(self.truncated(what, N as u64));
        }
        let mut b = [0u8; N];
        self.r
            .read_exact(&mut b)
            .map_err(|e| SceneError::io(&self.path, e))?;
        self.pos += N as u64;
        Ok(b)
    }

    fn u64(&mut self, what: &str) -> Result<u64, SceneError> {
        self.bytes::<8>(what).map(u64::from_le_bytes)
    }

    fn i32(&mut self, what: &str) -> Result<i32, SceneError> {
        self.bytes::<4>(what).map(i32::from_le_bytes)
    }

    fn f64(&mut self, what: &str) -> Result<f64, SceneError> {
        self.bytes::<8>(what).map(f64::from_le_bytes)
    }

    /// A count of records of at least `min_bytes` each that must fit in the rest of the file.
    fn count(&mut self, what: &str, min_bytes: u64) -> Result<u64, SceneError> {
        let n = self.u64(what)?;
        match n.checked_mul(min_bytes) {
            Some(need) if need <= self.left() => Ok(n),
            _ => Err(SceneError::malformed(
                &self.path,
                format!(
                    "truncated: {what} says {n} but only {} bytes follow at offset {}",
                    self.left(),
                    self.pos
                ),
            )),
        }
    }

    fn skip(&mut self, n: u64, what: &str) -> Result<(), SceneError> {
        if self.left() < n {
            return Err(self.truncated(what, n));
        }
        let copied = std::io::copy(&mut self.r.by_ref().take(n), &mut std::io::sink())
            .map_err(|e| SceneError::io(&self.path, e))?;
        if copied != n {
            return Err(self.truncated(what, n));
        }
        self.pos += n;
        Ok(())
    }

    fn name(&mut self, what: &str) -> Result<String, SceneError> {
        let mut buf = Vec::new();
        let cap = self.left().min(MAX_NAME_BYTES as u64 + 1);
        let n = self
            .r
            .by_ref()
            .take(cap)
            .read_until(0, &mut buf)
            .map_err(|e| SceneError::io(&self.path, e))?;
        if buf.pop() != Some(0) {
            return Err(SceneError::malformed(
                &self.path,
                format!(
                    "{what}: no NUL terminator within {n} bytes at offset {}",
                    self.pos
                ),
            ));
        }
        self.pos += n as u64;
        String::from_utf8(buf)
            .map_err(|_| SceneError::malformed(&self.path, format!("{what}: not UTF-8")))
    }

    fn finish(&self) -> Result<(), SceneError> {
        if self.left() > 0 {
            return Err(SceneError::malformed(
                &self.path,
                format!(
                    "{} unexpected trailing bytes after the last record",
                    self.left()
                ),
            ));
        }
        Ok(())
    }
}

fn param_count(model: i32) -> Option<usize> {
    match model {
        0 => Some(3),
        1 => Some(4),
        2 => Some(4),
        _ => None,
    }
}

pub(super) fn read_cameras(
    path: &Path,
    reader: impl BufRead,
    len: u64,
) -> Result<Vec<Intrinsics>, SceneError> {
    let mut b = Bin::new(path, reader, len);
    let n = b.count("camera count", MIN_CAMERA_BYTES)?;
    let mut out = Vec::new();
    for i in 0..n {
        let what = format!("camera record {i}");
        let id = b.i32(&what)?;
        let model = b.i32(&what)?;
        let width = b.u64(&what)?;
        let height = b.u64(&what)?;
        // Unknown models have unknown parameter counts, so the rest of the file is unreadable.
        let Some(np) = param_count(model) else {
            return Err(SceneError::malformed(
                path,
                format!(
                    "camera {id}: unsupported camera model {model} ({}); only SIMPLE_PINHOLE, \
                     PINHOLE and SIMPLE_RADIAL are supported (undistort the images first)",
                    model_name(model as i64)
                ),
            ));
        };
        let mut params = [0f64; 4];
        for p in params.iter_mut().take(np) {
            *p = b.f64(&what)?;
        }
        let params = params.get(..np).unwrap_or_default();
        let intr =
            intrinsics_from_model(id as i64, model_name(model as i64), width, height, params)
                .map_err(|m| SceneError::malformed(path, m))?;
        out.push(intr);
    }
    b.finish()?;
    Ok(out)
}

pub(super) fn read_images(
    path: &Path,
    reader: impl BufRead,
    len: u64,
) -> Result<Vec<Image>, SceneError> {
    let mut b = Bin::new(path, reader, len);
    let n = b.count("image count", MIN_IMAGE_BYTES)?;
    let mut out = Vec::new();
    for i in 0..n {
        let what = format!("image record {i}");
        let id = b.i32(&what)? as i64;
        let mut qvec = [0f64; 4];
        for q in &mut qvec {
            *q = b.f64(&what)?;
        }
        let mut tvec = [0f64; 3];
        for t in &mut tvec {
            *t = b.f64(&what)?;
        }
        let camera_id = b.i32(&what)? as i64;
        let name = b.name(&what)?;
        let n_points = b.count(&format!("{what}: n_points2D"), POINT2D_BYTES)?;
        // `count` guaranteed n_points * 24 fits in the file, so this cannot overflow.
        b.skip(n_points * POINT2D_BYTES, &what)?;
        out.push(Image {
            id,
            qvec,
            tvec,
            camera_id,
            name,
        });
    }
    b.finish()?;
    Ok(out)
}

/// Writes `cameras.bin` and `images.bin` into `dir` (created if needed): one PINHOLE camera per
/// image (ids 1..), poses as stored in `cams`, no 2D points.
pub fn write_colmap_binary(dir: &Path, cams: &[Camera]) -> Result<(), SceneError> {
    std::fs::create_dir_all(dir).map_err(|e| SceneError::io(dir, e))?;
    let cam_path = dir.join("cameras.bin");
    let mut w = Vec::new();
    w.extend((cams.len() as u64).to_le_bytes());
    for (i, c) in cams.iter().enumerate() {
        w.extend(id_of(&cam_path, i)?.to_le_bytes());
        w.extend(1i32.to_le_bytes());
        w.extend((c.width as u64).to_le_bytes());
        w.extend((c.height as u64).to_le_bytes());
        for p in [c.fx, c.fy, c.cx, c.cy] {
            w.extend(p.to_le_bytes());
        }
    }
    write_file(&cam_path, &w)?;

    let img_path = dir.join("images.bin");
    let mut w = Vec::new();
    w.extend((cams.len() as u64).to_le_bytes());
    for (i, c) in cams.iter().enumerate() {
        let id = id_of(&img_path, i)?;
        if c.name.contains('\0') {
            return Err(SceneError::Inconsistent(format!(
                "{}: image name {:?} contains NUL",
                img_path.display(),
                c.name
            )));
        }
        w.extend(id.to_le_bytes());
        for q in quaternion_from_rotation(&c.rotation) {
            w.extend(q.to_le_bytes());
        }
        for t in c.translation {
            w.extend(t.to_le_bytes());
        }
        w.extend(id.to_le_bytes());
        w.extend(c.name.as_bytes());
        w.push(0);
        w.extend(0u64.to_le_bytes());
    }
    write_file(&img_path, &w)
}

/// 1-based COLMAP id of the i-th camera.
fn id_of(path: &Path, i: usize) -> Result<i32, SceneError> {
    i32::try_from(i + 1).map_err(|_| {
        SceneError::Inconsistent(format!("{}: too many cameras for i32 ids", path.display()))
    })
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), SceneError> {
    let io = |e| SceneError::io(path, e);
    let mut f = BufWriter::new(File::create(path).map_err(io)?);
    f.write_all(bytes).map_err(io)?;
    f.flush().map_err(io)
}
