//! A 3DGS PLY opened for streaming, record by record: for writers that keep every property of
//! the input bit for bit (edits, labelled exports) without holding the scene in memory. Reads in
//! chunks of a few MiB; records are handed out as raw bytes, with the offsets of the 3DGS
//! properties so that a writer can change those and copy everything else.

use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use super::header::{self, Field, VertexLayout};
use crate::cancel::Cancel;
use crate::scene::SceneError;

/// Records read per chunk; bounds the buffer to a few MiB whatever the file size.
const CHUNK_BYTES: usize = 4 << 20;

/// Byte offsets (in a vertex record) of the 3DGS properties, all little-endian f32.
#[derive(Debug, Clone)]
pub struct GaussianOffsets {
    pub position: [usize; 3],
    /// `scale_0..2` (log scales).
    pub scale: [usize; 3],
    /// `rot_0..3`: (w, x, y, z), not necessarily normalised.
    pub rotation: [usize; 4],
    /// `opacity` (logit).
    pub opacity: usize,
    /// `[coeff j][channel c]`, j = 0 being `f_dc_c` (the on-disk `f_rest` order is
    /// channel-major; this table already maps it).
    pub sh: Vec<usize>,
}

/// What [`PlyStream::for_each`] hands out.
pub enum Record<'a> {
    /// The bytes of elements stored before the vertices.
    Prefix(&'a [u8]),
    /// A vertex record and its index.
    Vertex(usize, &'a [u8]),
}

/// A PLY's header and vertex layout, ready to stream its records.
pub struct PlyStream {
    pub path: PathBuf,
    layout: VertexLayout,
    pub offsets: GaussianOffsets,
}

fn f32_offset(path: &Path, f: &Field) -> Result<usize, SceneError> {
    if !f.is_f32() {
        return Err(SceneError::malformed(
            path,
            format!(
                "property {} is not a float; only float 3DGS properties can be rewritten",
                f.name
            ),
        ));
    }
    Ok(f.offset)
}

impl PlyStream {
    pub fn open(path: &Path) -> Result<PlyStream, SceneError> {
        let file = File::open(path).map_err(|e| SceneError::io(path, e))?;
        let file_len = file.metadata().map_err(|e| SceneError::io(path, e))?.len();
        let mut reader = BufReader::new(file);
        let layout = header::read_layout(path, &mut reader, file_len)?;
        if layout.after_vertex {
            return Err(SceneError::malformed(
                path,
                "elements after the vertices (faces?) are not supported for rewriting",
            ));
        }
        let off = |f: &Field| f32_offset(path, f);
        let offsets = GaussianOffsets {
            position: [
                off(&layout.position[0])?,
                off(&layout.position[1])?,
                off(&layout.position[2])?,
            ],
            scale: [
                off(&layout.scale[0])?,
                off(&layout.scale[1])?,
                off(&layout.scale[2])?,
            ],
            rotation: [
                off(&layout.rotation[0])?,
                off(&layout.rotation[1])?,
                off(&layout.rotation[2])?,
                off(&layout.rotation[3])?,
            ],
            opacity: off(&layout.opacity)?,
            sh: layout.sh_fields.iter().map(off).collect::<Result<_, _>>()?,
        };
        Ok(PlyStream {
            path: path.to_path_buf(),
            layout,
            offsets,
        })
    }

    pub fn count(&self) -> usize {
        self.layout.count
    }

    pub fn record_size(&self) -> usize {
        self.layout.record_size
    }

    pub fn sh_degree(&self) -> u8 {
        self.layout.sh_degree
    }

    /// The header with the vertex count set to `count` and `extra` vertex properties
    /// (`(type, name)`, e.g. `("ushort", "cluster_id")`) appended after the last one. Every
    /// other line is kept as it was.
    pub fn header_with(&self, count: usize, extra: &[(&str, &str)]) -> Vec<u8> {
        let text = String::from_utf8_lossy(&self.layout.header);
        let mut out = String::with_capacity(text.len() + 64 * extra.len());
        let mut in_vertex = false;
        let mut extra_done = extra.is_empty();
        for line in text.split_inclusive('\n') {
            let mut words = line.split_whitespace();
            let first = words.next();
            let second = words.next();
            let leaving_vertex = in_vertex && matches!(first, Some("element") | Some("end_header"));
            if leaving_vertex && !extra_done {
                for (ty, name) in extra {
                    out.push_str(&format!("property {ty} {name}\n"));
                }
                extra_done = true;
            }
            if first == Some("element") {
                in_vertex = second == Some("vertex");
                if in_vertex {
                    out.push_str(&format!("element vertex {count}\n"));
                    continue;
                }
            }
            out.push_str(line);
        }
        out.into_bytes()
    }

    /// Calls `f` with the bytes of the elements stored before the vertices (rare; empty
    /// otherwise), then with every vertex record in order. `cancel` is checked before each
    /// chunk of records is read ([`SceneError::Canceled`] once it is raised).
    pub fn for_each<E: From<SceneError>>(
        &self,
        cancel: &Cancel,
        mut f: impl FnMut(Record<'_>) -> Result<(), E>,
    ) -> Result<(), E> {
        let path = &self.path;
        let mut reader = BufReader::new(File::open(path).map_err(|e| SceneError::io(path, e))?);
        let mut skip = vec![0u8; self.layout.header.len()];
        reader
            .read_exact(&mut skip)
            .map_err(|e| SceneError::io(path, e))?;
        let mut pre = Vec::new();
        (&mut reader)
            .take(self.layout.body_skip)
            .read_to_end(&mut pre)
            .map_err(|e| SceneError::io(path, e))?;
        if pre.len() as u64 != self.layout.body_skip {
            return Err(SceneError::malformed(path, "truncated before the vertices").into());
        }
        f(Record::Prefix(&pre))?;
        let rs = self.layout.record_size;
        let n = self.layout.count;
        let per_chunk = (CHUNK_BYTES / rs.max(1)).max(1);
        let mut buf = vec![0u8; per_chunk * rs];
        let mut done = 0usize;
        while done < n {
            cancel.check().map_err(SceneError::from)?;
            let k = per_chunk.min(n - done);
            let bytes = &mut buf[..k * rs];
            reader.read_exact(bytes).map_err(|e| {
                SceneError::malformed(path, format!("truncated body at vertex {done}: {e}"))
            })?;
            for (i, rec) in bytes.chunks_exact(rs).enumerate() {
                f(Record::Vertex(done + i, rec))?;
            }
            done += k;
        }
        Ok(())
    }
}

impl PlyStream {
    /// Every Gaussian's position, read straight from the records (no other property decoded).
    pub fn positions(&self, cancel: &Cancel) -> Result<Vec<[f32; 3]>, SceneError> {
        let mut out = Vec::with_capacity(self.count());
        let o = self.offsets.position;
        self.for_each(cancel, |r| {
            if let Record::Vertex(i, rec) = r {
                let p = o.map(|k| get_f32(rec, k));
                if p.iter().any(|v| !v.is_finite()) {
                    return Err(SceneError::malformed(
                        &self.path,
                        format!("non-finite position of vertex {i}"),
                    ));
                }
                out.push(p);
            }
            Ok(())
        })?;
        Ok(out)
    }
}

/// Reads the little-endian f32 at `offset` of a record.
#[inline]
pub fn get_f32(rec: &[u8], offset: usize) -> f32 {
    let mut b = [0u8; 4];
    b.copy_from_slice(&rec[offset..offset + 4]);
    f32::from_le_bytes(b)
}

/// Writes the little-endian f32 at `offset` of a record.
#[inline]
pub fn set_f32(rec: &mut [u8], offset: usize, v: f32) {
    rec[offset..offset + 4].copy_from_slice(&v.to_le_bytes());
}
