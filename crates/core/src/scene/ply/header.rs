//! PLY header → byte layout of the `vertex` record, with every property the 3DGS reader needs
//! located by name.

use std::io::{BufRead, Read};
use std::path::Path;

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{DefaultElement, ElementDef, Encoding, PropertyType, ScalarType};

use crate::scene::SceneError;

/// Headers are a few KiB; the cap keeps a binary file without `end_header` from being slurped.
const MAX_HEADER_BYTES: u64 = 1 << 20;

/// One scalar property of the vertex record.
#[derive(Debug, Clone)]
pub(super) struct Field {
    pub name: String,
    pub offset: usize,
    pub ty: ScalarType,
}

impl Field {
    /// Whether the property is a little-endian f32 (what 3DGS writes; edits need it).
    pub fn is_f32(&self) -> bool {
        matches!(self.ty, ScalarType::Float)
    }

    /// Little-endian decode, converted to f32. `None` only if the record is too short, which the
    /// layout computation rules out.
    pub fn decode(&self, rec: &[u8]) -> Option<f32> {
        let n = scalar_size(&self.ty);
        let b = rec.get(self.offset..self.offset.checked_add(n)?)?;
        Some(match self.ty {
            ScalarType::Char => i8::from_le_bytes(b.try_into().ok()?) as f32,
            ScalarType::UChar => u8::from_le_bytes(b.try_into().ok()?) as f32,
            ScalarType::Short => i16::from_le_bytes(b.try_into().ok()?) as f32,
            ScalarType::UShort => u16::from_le_bytes(b.try_into().ok()?) as f32,
            ScalarType::Int => i32::from_le_bytes(b.try_into().ok()?) as f32,
            ScalarType::UInt => u32::from_le_bytes(b.try_into().ok()?) as f32,
            ScalarType::Float => f32::from_le_bytes(b.try_into().ok()?),
            // Out-of-range doubles become ±inf and are then rejected as non-finite.
            ScalarType::Double => f64::from_le_bytes(b.try_into().ok()?) as f32,
        })
    }
}

/// Where everything is in the body.
#[derive(Debug)]
pub(super) struct VertexLayout {
    pub count: usize,
    pub record_size: usize,
    /// Bytes of other elements between the header and the vertex data.
    pub body_skip: u64,
    pub sh_degree: u8,
    pub position: [Field; 3],
    pub scale: [Field; 3],
    pub rotation: [Field; 4],
    pub opacity: Field,
    /// In `Gaussians::sh` order: `[coeff j][channel c]`, j = 0 being `f_dc_c`.
    pub sh_fields: Vec<Field>,
    /// The header as it is in the file, up to and including `end_header\n`.
    pub header: Vec<u8>,
    /// Whether other elements follow the vertices.
    pub after_vertex: bool,
}

pub(super) fn scalar_size(t: &ScalarType) -> usize {
    match t {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

/// Reads the header from `reader` (leaving it at the first body byte) and checks the file length
/// against what the header promises.
pub(super) fn read_layout(
    path: &Path,
    reader: &mut impl BufRead,
    file_len: u64,
) -> Result<VertexLayout, SceneError> {
    let (bytes, line_counts) = read_header_bytes(path, reader)?;
    let header = Parser::<DefaultElement>::new()
        .read_header(&mut Reader::new(bytes.as_slice()))
        .map_err(|e| SceneError::malformed(path, format!("invalid PLY header: {e}")))?;
    match header.encoding {
        Encoding::BinaryLittleEndian => {}
        other => {
            return Err(SceneError::malformed(
                path,
                format!("unsupported PLY format {other}: only binary_little_endian is supported"),
            ))
        }
    }
    // ply-rs-bw keys elements and properties by name, so duplicates silently collapse; that
    // would shift every offset after them. Compare with the raw line counts instead.
    let parsed: Vec<(String, usize)> = header
        .elements
        .values()
        .map(|e| (e.name.clone(), e.properties.len()))
        .collect();
    if parsed != line_counts {
        return Err(SceneError::malformed(
            path,
            "duplicate element or property name in header",
        ));
    }

    let mut body_skip = 0u64;
    let mut vertex: Option<&ElementDef> = None;
    let mut after_vertex = false;
    for e in header.elements.values() {
        if vertex.is_some() {
            after_vertex = true;
            break;
        }
        if e.name == "vertex" {
            vertex = Some(e);
            continue;
        }
        let rs = record_size(path, e)? as u64;
        body_skip = (e.count as u64)
            .checked_mul(rs)
            .and_then(|b| b.checked_add(body_skip))
            .ok_or_else(|| SceneError::malformed(path, format!("element {} too large", e.name)))?;
    }
    let vertex =
        vertex.ok_or_else(|| SceneError::malformed(path, "no `vertex` element in header"))?;
    let record_size = record_size(path, vertex)?;
    let mut layout = locate_fields(path, vertex, record_size, body_skip)?;
    layout.after_vertex = after_vertex;

    let have = file_len.saturating_sub(bytes.len() as u64);
    let need = (vertex.count as u64)
        .checked_mul(record_size as u64)
        .and_then(|b| b.checked_add(body_skip))
        .ok_or_else(|| SceneError::malformed(path, "vertex count overflows"))?;
    if have < need {
        return Err(SceneError::malformed(
            path,
            format!(
                "truncated: header promises {} vertices ({need} bytes of {record_size}-byte \
                 records after the header) but only {have} bytes follow the header",
                vertex.count
            ),
        ));
    }
    // With further elements (e.g. faces) after the vertices, their size may be unknowable.
    if have > need && !after_vertex {
        return Err(SceneError::malformed(
            path,
            format!(
                "{} unexpected trailing bytes after the {} vertices the header promises",
                have - need,
                vertex.count
            ),
        ));
    }
    layout.header = bytes;
    Ok(layout)
}

/// (element name, number of `property` lines) in header order.
type LineCounts = Vec<(String, usize)>;

/// Header bytes up to and including `end_header\n`, plus the element/property counts taken
/// straight from the text.
fn read_header_bytes(
    path: &Path,
    reader: &mut impl BufRead,
) -> Result<(Vec<u8>, LineCounts), SceneError> {
    let mut bytes = Vec::new();
    let mut counts: LineCounts = Vec::new();
    let mut first = true;
    loop {
        let budget = MAX_HEADER_BYTES.saturating_sub(bytes.len() as u64);
        let start = bytes.len();
        let n = reader
            .by_ref()
            .take(budget)
            .read_until(b'\n', &mut bytes)
            .map_err(|e| SceneError::io(path, e))?;
        let line = bytes.get(start..).unwrap_or_default();
        let text = std::str::from_utf8(line).unwrap_or("").trim_end();
        if first {
            if text != "ply" {
                return Err(SceneError::malformed(
                    path,
                    "not a PLY file (bad magic: missing 'ply')",
                ));
            }
            first = false;
        }
        if n == 0 || !line.ends_with(b"\n") {
            return Err(SceneError::malformed(
                path,
                format!(
                    "PLY header has no end_header line within the first {} bytes (truncated?)",
                    bytes.len()
                ),
            ));
        }
        let mut words = text.split_whitespace();
        match words.next() {
            Some("end_header") => return Ok((bytes, counts)),
            Some("element") => counts.push((words.next().unwrap_or("").to_string(), 0)),
            Some("property") => {
                if let Some(last) = counts.last_mut() {
                    last.1 += 1;
                }
            }
            _ => {}
        }
    }
}

fn record_size(path: &Path, e: &ElementDef) -> Result<usize, SceneError> {
    let mut size = 0usize;
    for p in e.properties.values() {
        match &p.data_type {
            PropertyType::Scalar(t) => size += scalar_size(t),
            PropertyType::List(..) => {
                return Err(SceneError::malformed(
                    path,
                    format!(
                        "list property `{}` in element `{}` is not supported \
                         (3DGS vertices have scalar properties only)",
                        p.name, e.name
                    ),
                ))
            }
        }
    }
    Ok(size)
}

fn locate_fields(
    path: &Path,
    vertex: &ElementDef,
    record_size: usize,
    body_skip: u64,
) -> Result<VertexLayout, SceneError> {
    let mut offsets = std::collections::HashMap::new();
    let mut off = 0usize;
    for p in vertex.properties.values() {
        if let PropertyType::Scalar(t) = &p.data_type {
            offsets.insert(p.name.as_str(), (off, t.clone()));
            off += scalar_size(t);
        }
    }
    let get = |name: &str| -> Result<Field, SceneError> {
        let (offset, ty) = offsets.get(name).cloned().ok_or_else(|| {
            SceneError::malformed(path, format!("missing vertex property `{name}`"))
        })?;
        Ok(Field {
            name: name.to_string(),
            offset,
            ty,
        })
    };

    let n_rest = offsets.keys().filter(|k| k.starts_with("f_rest_")).count();
    let sh_degree: u8 = match n_rest {
        0 => 0,
        9 => 1,
        24 => 2,
        45 => 3,
        k => {
            return Err(SceneError::malformed(
                path,
                format!("{k} f_rest_* properties; expected 0, 9, 24 or 45 (SH degree 0..3)"),
            ))
        }
    };
    let k = n_rest / 3;
    let dc = [get("f_dc_0")?, get("f_dc_1")?, get("f_dc_2")?];
    let mut rest = Vec::with_capacity(n_rest);
    for i in 0..n_rest {
        rest.push(get(&format!("f_rest_{i}"))?);
    }
    // Channel-major on disk (f_rest_{c*K + j-1}); coefficient-major in memory.
    let mut sh_fields = dc.to_vec();
    for j in 1..=k {
        for c in 0..3 {
            let f = rest.get(c * k + j - 1).cloned().ok_or_else(|| {
                SceneError::malformed(path, "internal SH layout error".to_string())
            })?;
            sh_fields.push(f);
        }
    }

    Ok(VertexLayout {
        count: vertex.count,
        record_size,
        body_skip,
        sh_degree,
        position: [get("x")?, get("y")?, get("z")?],
        scale: [get("scale_0")?, get("scale_1")?, get("scale_2")?],
        rotation: [get("rot_0")?, get("rot_1")?, get("rot_2")?, get("rot_3")?],
        opacity: get("opacity")?,
        sh_fields,
        header: Vec::new(),
        after_vertex: false,
    })
}
