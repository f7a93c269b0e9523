//! The PLY writers: an edited scene, a labelled scene (`cluster_id` and `label` vertex
//! properties), and a scene painted in segmentation colours. Each streams the input PLY record
//! by record and copies every byte it does not change, so the output keeps the input's
//! properties, their order and its SH degree, and untouched Gaussians are bit-for-bit the
//! input's.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use super::error::EditError;
use super::{Plan, SH_C0};
use crate::cancel::Cancel;
use crate::scene::ply::{get_f32, set_f32, PlyStream, Record};
use crate::scene::SceneError;

/// What a writer wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EditSummary {
    pub input: usize,
    pub written: usize,
    pub edited: usize,
    pub bytes: u64,
}

/// A buffered output file whose write errors name it. Removed again when dropped unfinished
/// (an error, a cancel): a writer that fails leaves no partial file behind.
struct Out<'a> {
    path: &'a Path,
    w: BufWriter<File>,
    bytes: u64,
    finished: bool,
}

impl Drop for Out<'_> {
    fn drop(&mut self) {
        if !self.finished {
            let _ = std::fs::remove_file(self.path);
        }
    }
}

impl<'a> Out<'a> {
    fn create(path: &'a Path) -> Result<Self, SceneError> {
        let f = File::create(path).map_err(|e| SceneError::io(path, e))?;
        Ok(Out {
            path,
            w: BufWriter::with_capacity(1 << 20, f),
            bytes: 0,
            finished: false,
        })
    }
    fn write(&mut self, b: &[u8]) -> Result<(), SceneError> {
        self.bytes += b.len() as u64;
        self.w
            .write_all(b)
            .map_err(|e| SceneError::io(self.path, e))
    }
    fn finish(mut self) -> Result<u64, SceneError> {
        self.w.flush().map_err(|e| SceneError::io(self.path, e))?;
        self.w
            .get_ref()
            .sync_all()
            .map_err(|e| SceneError::io(self.path, e))?;
        self.finished = true;
        Ok(self.bytes)
    }
}

/// Writes `input` edited by `plan` to `out`. An operation whose result the PLY reader would
/// refuse is an error naming it and the Gaussian ([`super::StepFault`]); `cancel` is checked
/// between chunks of records. On any error (every writer here) no file is left at `out`.
pub fn write_edited(
    input: &Path,
    plan: &Plan,
    out: &Path,
    cancel: &Cancel,
) -> Result<EditSummary, EditError> {
    let ply = PlyStream::open(input)?;
    if plan.keep.len() != ply.count() {
        return Err(EditError::BadSelection(format!(
            "the selection has {} flags but {} has {} Gaussians",
            plan.keep.len(),
            input.display(),
            ply.count()
        )));
    }
    let written = plan.kept();
    let mut w = Out::create(out)?;
    w.write(&ply.header_with(written, &[]))?;
    let o = ply.offsets.clone();
    let mut rec = vec![0u8; ply.record_size()];
    let mut sh = vec![0f32; o.sh.len()];
    let mut edited = 0usize;
    ply.for_each(cancel, |r| -> Result<(), EditError> {
        let (i, raw) = match r {
            Record::Prefix(pre) => return Ok(w.write(pre)?),
            Record::Vertex(i, raw) => (i, raw),
        };
        {
            if !plan.keep[i] {
                return Ok(());
            }
            if !plan.edit[i] {
                return Ok(w.write(raw)?);
            }
            rec.copy_from_slice(raw);
            let mut pos = o.position.map(|k| get_f32(&rec, k));
            let mut scale = o.scale.map(|k| get_f32(&rec, k));
            let mut rot = o.rotation.map(|k| get_f32(&rec, k));
            let mut opacity = get_f32(&rec, o.opacity);
            for (v, &k) in sh.iter_mut().zip(&o.sh) {
                *v = get_f32(&rec, k);
            }
            plan.apply(&mut pos, &mut scale, &mut rot, &mut opacity, &mut sh)
                .map_err(|fault| fault.into_error(i))?;
            for (k, v) in o.position.iter().zip(pos) {
                set_f32(&mut rec, *k, v);
            }
            for (k, v) in o.scale.iter().zip(scale) {
                set_f32(&mut rec, *k, v);
            }
            for (k, v) in o.rotation.iter().zip(rot) {
                set_f32(&mut rec, *k, v);
            }
            set_f32(&mut rec, o.opacity, opacity);
            for (k, v) in o.sh.iter().zip(&sh) {
                set_f32(&mut rec, *k, *v);
            }
            edited += 1;
            Ok(w.write(&rec)?)
        }
    })?;
    let bytes = w.finish()?;
    Ok(EditSummary {
        input: ply.count(),
        written,
        edited,
        bytes,
    })
}

/// Writes `input` with two vertex properties appended: `cluster_id` (ushort, 65535 = none) and
/// `label` (ushort: the class index, 65535 = none). `classes` names the labels: the header
/// says `comment lightsplat label K NAME` for each, so label K reads back as a word.
pub fn write_labelled(
    input: &Path,
    cluster_ids: &[u16],
    labels: &[u16],
    classes: &[String],
    out: &Path,
    cancel: &Cancel,
) -> Result<EditSummary, EditError> {
    let ply = PlyStream::open(input)?;
    let n = ply.count();
    if cluster_ids.len() != n || labels.len() != n {
        return Err(EditError::BadSelection(format!(
            "{} cluster ids and {} labels for the {n} Gaussians of {}",
            cluster_ids.len(),
            labels.len(),
            input.display()
        )));
    }
    let header = ply.header_with(n, &[("ushort", "cluster_id"), ("ushort", "label")]);
    let mut w = Out::create(out)?;
    w.write(&with_label_comments(&header, classes))?;
    ply.for_each(cancel, |r| {
        let (i, raw) = match r {
            Record::Prefix(pre) => return w.write(pre),
            Record::Vertex(i, raw) => (i, raw),
        };
        {
            w.write(raw)?;
            w.write(&cluster_ids[i].to_le_bytes())?;
            w.write(&labels[i].to_le_bytes())
        }
    })?;
    let bytes = w.finish()?;
    Ok(EditSummary {
        input: n,
        written: n,
        edited: 0,
        bytes,
    })
}

/// `header` with one `comment lightsplat label K NAME` line per class after its `format` line
/// (a name's line breaks and other control characters become spaces: a header line cannot
/// hold them).
fn with_label_comments(header: &[u8], classes: &[String]) -> Vec<u8> {
    if classes.is_empty() {
        return header.to_vec();
    }
    let text = String::from_utf8_lossy(header);
    let mut out = String::with_capacity(text.len() + 32 * classes.len());
    let mut done = false;
    for line in text.split_inclusive('\n') {
        out.push_str(line);
        if !done && line.starts_with("format ") {
            for (k, name) in classes.iter().enumerate() {
                let clean: String = name
                    .chars()
                    .map(|c| if c.is_control() { ' ' } else { c })
                    .collect();
                out.push_str(&format!("comment lightsplat label {k} {}\n", clean.trim()));
            }
            done = true;
        }
    }
    out.into_bytes()
}

/// A distinct, bright colour for group `k` (golden-angle hues).
pub fn palette(k: usize) -> [f32; 3] {
    let h = (k as f32 * 0.618_034).fract() * 6.0;
    let (s, v) = (0.75f32, 0.95f32);
    let c = v * s;
    let x = c * (1.0 - ((h % 2.0) - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r + m, g + m, b + m]
}

/// Colour of Gaussians in no group.
pub const UNGROUPED: [f32; 3] = [0.25, 0.25, 0.25];

/// Writes `input` painted by group: each Gaussian's colour becomes its group's
/// ([`palette`]; `u16::MAX` = none: dark grey), the same from every view (higher SH bands
/// zeroed). Everything else is kept.
pub fn write_segmentation_colours(
    input: &Path,
    groups: &[u16],
    out: &Path,
    cancel: &Cancel,
) -> Result<EditSummary, EditError> {
    let ply = PlyStream::open(input)?;
    let n = ply.count();
    if groups.len() != n {
        return Err(EditError::BadSelection(format!(
            "{} groups for the {n} Gaussians of {}",
            groups.len(),
            input.display()
        )));
    }
    let o = ply.offsets.clone();
    let mut w = Out::create(out)?;
    w.write(&ply.header_with(n, &[]))?;
    let mut rec = vec![0u8; ply.record_size()];
    ply.for_each(cancel, |r| {
        let (i, raw) = match r {
            Record::Prefix(pre) => return w.write(pre),
            Record::Vertex(i, raw) => (i, raw),
        };
        {
            rec.copy_from_slice(raw);
            let colour = match groups[i] {
                u16::MAX => UNGROUPED,
                g => palette(g as usize),
            };
            for c in 0..3 {
                set_f32(&mut rec, o.sh[c], (colour[c] - 0.5) / SH_C0);
            }
            for &k in &o.sh[3..] {
                set_f32(&mut rec, k, 0.0);
            }
            w.write(&rec)
        }
    })?;
    let bytes = w.finish()?;
    Ok(EditSummary {
        input: n,
        written: n,
        edited: n,
        bytes,
    })
}

/// Bytes per Gaussian of the compact `.splat` format.
pub const SPLAT_RECORD: usize = 32;

/// Writes `input` as a `.splat` file (the antimatter15 layout web viewers read, Spark among
/// them): per Gaussian, in PLY order, position (3 × f32), activated scale (3 × f32), RGBA
/// (4 × u8: the SH DC colour `0.5 + C0·f_dc` and `sigmoid(opacity)`), and the unit rotation
/// (w, x, y, z) as 4 × u8 `q·128 + 128`. 32 bytes instead of 62 floats: no view-dependent
/// colour (SH degree > 0), a viewer's compact download. A non-finite value is an error.
pub fn write_splat(input: &Path, out: &Path, cancel: &Cancel) -> Result<EditSummary, EditError> {
    let ply = PlyStream::open(input)?;
    let o = ply.offsets.clone();
    let mut w = Out::create(out)?;
    let unit = |v: f32| (v * 255.0).round().clamp(0.0, 255.0) as u8;
    let mut rec_out = [0u8; SPLAT_RECORD];
    ply.for_each(cancel, |r| {
        let Record::Vertex(i, rec) = r else {
            return Ok(());
        };
        let bad =
            |what: &str| SceneError::malformed(input, format!("non-finite {what} of vertex {i}"));
        let p = o.position.map(|k| get_f32(rec, k));
        let s = o.scale.map(|k| get_f32(rec, k).exp());
        let q = o.rotation.map(|k| get_f32(rec, k));
        let opacity = get_f32(rec, o.opacity);
        let dc = [0, 1, 2].map(|c| get_f32(rec, o.sh[c]));
        if p.iter().any(|v| !v.is_finite()) {
            return Err(bad("position"));
        }
        if s.iter().any(|v| !v.is_finite()) {
            return Err(bad("scale"));
        }
        if !opacity.is_finite() || dc.iter().any(|v| !v.is_finite()) {
            return Err(bad("colour or opacity"));
        }
        let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        if !norm.is_finite() || norm == 0.0 {
            return Err(bad("rotation"));
        }
        for (k, v) in p.iter().chain(&s).enumerate() {
            rec_out[4 * k..4 * k + 4].copy_from_slice(&v.to_le_bytes());
        }
        for c in 0..3 {
            rec_out[24 + c] = unit(0.5 + SH_C0 * dc[c]);
        }
        rec_out[27] = unit(1.0 / (1.0 + (-opacity).exp()));
        for (k, v) in q.iter().enumerate() {
            rec_out[28 + k] = (v / norm * 128.0 + 128.0).round().clamp(0.0, 255.0) as u8;
        }
        w.write(&rec_out)
    })?;
    let bytes = w.finish()?;
    Ok(EditSummary {
        input: ply.count(),
        written: ply.count(),
        edited: 0,
        bytes,
    })
}
