//! The one `.npy` reader and writer. Reading is bounded: the header is size-checked before
//! `npyz` parses it, and the data length is checked against the file before anything is
//! allocated, so a hostile header cannot make us allocate. Every `.npy` the project reads (mask
//! maps, feature tables, query embeddings, ground truth) goes through [`read_info`].

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::Path;

use npyz::{DType, NpyFile, NpyHeader, Order, TypeChar, WriterBuilder};

use crate::scene::SceneError;

/// numpy writes headers of ~128 bytes; anything past this is corruption.
const MAX_HEADER_BYTES: usize = 1 << 20;

/// The element type of a plain numeric array.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scalar {
    F32,
    F64,
    I16,
    I32,
    I64,
}

impl Scalar {
    fn size(self) -> u64 {
        match self {
            Scalar::I16 => 2,
            Scalar::F32 | Scalar::I32 => 4,
            Scalar::F64 | Scalar::I64 => 8,
        }
    }
}

/// What the header says, already validated: C order, a plain numeric dtype, and a file length
/// that matches the shape exactly.
#[derive(Clone)]
pub struct NpyInfo {
    pub shape: Vec<u64>,
    /// numpy's type string, e.g. `<f4`.
    pub descr: String,
    pub scalar: Scalar,
    /// Product of `shape`.
    pub len: u64,
    header: NpyHeader,
    data_offset: u64,
}

impl std::fmt::Debug for NpyInfo {
    // `NpyHeader` has no Debug; its content is shape and dtype, shown here.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NpyInfo")
            .field("shape", &self.shape)
            .field("descr", &self.descr)
            .field("data_offset", &self.data_offset)
            .finish()
    }
}

/// Reads and validates the header only (cheap: a few hundred bytes).
pub fn read_info(path: &Path) -> Result<NpyInfo, SceneError> {
    let mut f = File::open(path).map_err(|e| SceneError::io(path, e))?;
    let file_len = f.metadata().map_err(|e| SceneError::io(path, e))?.len();
    read_info_from_reader(path, &mut f, file_len)
}

/// [`read_info`] on an open reader at the start of an array whose total length is `file_len`;
/// leaves it at the first data byte. `path` only names the input in errors.
pub fn read_info_from_reader(
    path: &Path,
    f: &mut impl Read,
    file_len: u64,
) -> Result<NpyInfo, SceneError> {
    let bad = |m: String| SceneError::malformed(path, m);

    let mut pre = [0u8; 8];
    f.read_exact(&mut pre)
        .map_err(|_| bad("not a .npy file (shorter than its magic)".into()))?;
    let [m0, m1, m2, m3, m4, m5, major, _minor] = pre;
    if [m0, m1, m2, m3, m4, m5] != *b"\x93NUMPY" {
        return Err(bad("not a .npy file (bad magic)".into()));
    }
    // Version 1 stores the header length as u16, versions 2 and 3 as u32 (both little endian).
    let len_bytes = match major {
        1 => 2usize,
        2 | 3 => 4,
        v => return Err(bad(format!("unsupported .npy version {v}"))),
    };
    let mut len_buf = [0u8; 4];
    f.read_exact(len_buf.get_mut(..len_bytes).unwrap_or_default())
        .map_err(|_| bad("truncated .npy header".into()))?;
    let header_len = u32::from_le_bytes(len_buf) as usize;
    let prefix_len = 8 + len_bytes;
    if header_len > MAX_HEADER_BYTES || (prefix_len + header_len) as u64 > file_len {
        return Err(bad(format!(
            "truncated or corrupt .npy header (claims {header_len} bytes, file has {file_len})"
        )));
    }
    let mut bytes = Vec::with_capacity(prefix_len + header_len);
    bytes.extend_from_slice(&pre);
    bytes.extend_from_slice(len_buf.get(..len_bytes).unwrap_or_default());
    bytes.resize(prefix_len + header_len, 0);
    f.read_exact(bytes.get_mut(prefix_len..).unwrap_or_default())
        .map_err(|_| bad("truncated .npy header".into()))?;

    // npyz multiplies the dimensions without overflow checks; refuse absurd shapes first.
    let text = String::from_utf8_lossy(bytes.get(prefix_len..).unwrap_or_default()).into_owned();
    check_shape_product(&text).map_err(&bad)?;

    let header = NpyHeader::from_reader(bytes.as_slice())
        .map_err(|e| bad(format!("invalid .npy header: {e}")))?;
    if header.order() != Order::C {
        return Err(bad(
            "fortran_order arrays are not supported; expected C order".into(),
        ));
    }
    let DType::Plain(ts) = header.dtype() else {
        return Err(bad(format!(
            "expected a plain numeric dtype, found {:?}",
            header.dtype()
        )));
    };
    let scalar = match (ts.type_char(), ts.size_field()) {
        (TypeChar::Float, 4) => Scalar::F32,
        (TypeChar::Float, 8) => Scalar::F64,
        (TypeChar::Int, 2) => Scalar::I16,
        (TypeChar::Int, 4) => Scalar::I32,
        (TypeChar::Int, 8) => Scalar::I64,
        _ => return Err(bad(format!("unsupported dtype {ts}"))),
    };
    let shape = header.shape().to_vec();
    let len = shape
        .iter()
        .try_fold(1u64, |a, &d| a.checked_mul(d))
        .ok_or_else(|| bad(format!("shape {shape:?} overflows")))?;
    let data_offset = (prefix_len + header_len) as u64;
    let need = len
        .checked_mul(scalar.size())
        .and_then(|b| b.checked_add(data_offset))
        .ok_or_else(|| bad(format!("shape {shape:?} overflows")))?;
    if file_len < need {
        return Err(bad(format!(
            "truncated: shape {shape:?} of {ts} needs {need} bytes, file has {file_len}"
        )));
    }
    if file_len > need {
        return Err(bad(format!(
            "{} unexpected trailing bytes after the {shape:?} array",
            file_len - need
        )));
    }
    Ok(NpyInfo {
        shape,
        descr: ts.to_string(),
        scalar,
        len,
        header,
        data_offset,
    })
}

/// Finds `'shape': (a, b, ...)` in the header text and checks the product fits in u64.
fn check_shape_product(text: &str) -> Result<(), String> {
    let Some(after) = text.split_once("'shape'").map(|(_, r)| r) else {
        return Ok(()); // npyz reports the missing key
    };
    let Some(inner) = after
        .split_once('(')
        .and_then(|(_, r)| r.split_once(')'))
        .map(|(i, _)| i)
    else {
        return Ok(());
    };
    let mut product = 1u64;
    for tok in inner.split(',').map(str::trim).filter(|t| !t.is_empty()) {
        let d: u64 = tok
            .parse()
            .map_err(|_| format!("shape dimension {tok:?} not understood"))?;
        product = product
            .checked_mul(d)
            .ok_or_else(|| format!("shape ({inner}) overflows"))?;
    }
    Ok(())
}

/// Reads the whole array as `T` (the caller picked `T` from `info.scalar`). The allocation is
/// bounded by the file size, which `read_info` matched against the shape.
pub fn read_data<T: npyz::Deserialize>(path: &Path, info: &NpyInfo) -> Result<Vec<T>, SceneError> {
    let mut f = File::open(path).map_err(|e| SceneError::io(path, e))?;
    f.seek(SeekFrom::Start(info.data_offset))
        .map_err(|e| SceneError::io(path, e))?;
    read_data_from_reader(path, BufReader::new(f), info)
}

/// [`read_data`] from a reader at the first data byte (where [`read_info_from_reader`] left it).
pub fn read_data_from_reader<T: npyz::Deserialize>(
    path: &Path,
    reader: impl Read,
    info: &NpyInfo,
) -> Result<Vec<T>, SceneError> {
    NpyFile::with_header(info.header.clone(), reader)
        .into_vec::<T>()
        .map_err(|e| SceneError::malformed(path, format!("reading {} data: {e}", info.descr)))
}

/// An element type [`for_each`] decodes itself from little-endian bytes.
pub trait Element: npyz::Deserialize + Copy {
    const SIZE: usize;
    fn from_le(bytes: &[u8]) -> Self;
}

macro_rules! element {
    ($($t:ty),*) => {$(
        impl Element for $t {
            const SIZE: usize = std::mem::size_of::<$t>();
            #[inline(always)]
            fn from_le(bytes: &[u8]) -> Self {
                let mut b = [0u8; std::mem::size_of::<$t>()];
                b.copy_from_slice(bytes);
                <$t>::from_le_bytes(b)
            }
        }
    )*};
}
element!(f32, f64, i16, i32, i64);

/// Calls `visit` with every element's index and value, in file order, without holding the
/// array: a `(4, 3000, 4000)` float64 mask map is 384 MB whole, a read buffer this way.
/// Little-endian data (numpy's default, `<`) is decoded here in blocks; other byte orders go
/// through `npyz` one element at a time.
pub fn for_each<T: Element>(
    path: &Path,
    info: &NpyInfo,
    mut visit: impl FnMut(u64, T) -> Result<(), SceneError>,
) -> Result<(), SceneError> {
    let mut f = File::open(path).map_err(|e| SceneError::io(path, e))?;
    f.seek(SeekFrom::Start(info.data_offset))
        .map_err(|e| SceneError::io(path, e))?;
    let reading = |e: &dyn std::fmt::Display| {
        SceneError::malformed(path, format!("reading {} data: {e}", info.descr))
    };
    if info.descr.starts_with('<') && info.scalar.size() == T::SIZE as u64 {
        const BLOCK: usize = 1 << 16;
        let mut buf = vec![0u8; BLOCK - BLOCK % T::SIZE];
        let mut left = info.len;
        let mut i = 0u64;
        while left > 0 {
            // `read_info` matched the file's length to the shape: short reads are a file that
            // changed underneath, reported as truncated.
            let n = (left.min((buf.len() / T::SIZE) as u64)) as usize;
            let block = buf.get_mut(..n * T::SIZE).unwrap_or_default();
            f.read_exact(block).map_err(|e| reading(&e))?;
            for bytes in block.chunks_exact(T::SIZE) {
                visit(i, T::from_le(bytes))?;
                i += 1;
            }
            left -= n as u64;
        }
        return Ok(());
    }
    let data = NpyFile::with_header(info.header.clone(), BufReader::with_capacity(1 << 16, f))
        .data::<T>()
        .map_err(|e| reading(&e))?;
    for (i, v) in (0u64..).zip(data) {
        visit(i, v.map_err(|e| reading(&e))?)?;
    }
    Ok(())
}

/// Opens `path` for one of the `*_from_reader` readers: the file and its length.
fn open(path: &Path) -> Result<(BufReader<File>, u64), SceneError> {
    let f = File::open(path).map_err(|e| SceneError::io(path, e))?;
    let len = f.metadata().map_err(|e| SceneError::io(path, e))?.len();
    Ok((BufReader::new(f), len))
}

/// Reads a whole array of any float dtype (`<f4`, `<f8`) as `f32`, with its shape.
pub fn read_f32(path: &Path) -> Result<(Vec<u64>, Vec<f32>), SceneError> {
    let (mut f, len) = open(path)?;
    read_f32_from_reader(path, &mut f, len)
}

/// [`read_f32`] from an open reader at the start of an array whose total length is `len`;
/// `path` only names the input in errors.
pub fn read_f32_from_reader(
    path: &Path,
    reader: &mut impl Read,
    len: u64,
) -> Result<(Vec<u64>, Vec<f32>), SceneError> {
    let info = read_info_from_reader(path, reader, len)?;
    let data = match info.scalar {
        Scalar::F32 => read_data_from_reader::<f32>(path, reader, &info)?,
        Scalar::F64 => read_data_from_reader::<f64>(path, reader, &info)?
            .into_iter()
            .map(|v| v as f32)
            .collect(),
        _ => {
            return Err(SceneError::malformed(
                path,
                format!("dtype {}, expected float32 or float64", info.descr),
            ))
        }
    };
    Ok((info.shape, data))
}

/// Reads a whole array of any integer dtype (`<i2`, `<i4`, `<i8`) as `i32`, with its shape.
pub fn read_i32(path: &Path) -> Result<(Vec<u64>, Vec<i32>), SceneError> {
    let (mut f, len) = open(path)?;
    read_i32_from_reader(path, &mut f, len)
}

/// [`read_i32`] from an open reader at the start of an array whose total length is `len`;
/// `path` only names the input in errors.
pub fn read_i32_from_reader(
    path: &Path,
    reader: &mut impl Read,
    len: u64,
) -> Result<(Vec<u64>, Vec<i32>), SceneError> {
    let info = read_info_from_reader(path, reader, len)?;
    let data = match info.scalar {
        Scalar::I16 => read_data_from_reader::<i16>(path, reader, &info)?
            .into_iter()
            .map(i32::from)
            .collect(),
        Scalar::I32 => read_data_from_reader::<i32>(path, reader, &info)?,
        Scalar::I64 => read_data_from_reader::<i64>(path, reader, &info)?
            .into_iter()
            .map(|v| {
                i32::try_from(v).map_err(|_| {
                    SceneError::malformed(path, format!("value {v} does not fit in int32"))
                })
            })
            .collect::<Result<_, _>>()?,
        _ => {
            return Err(SceneError::malformed(
                path,
                format!("dtype {}, expected an integer dtype", info.descr),
            ))
        }
    };
    Ok((info.shape, data))
}

/// Writes a C-order array of `shape` (dtype from `T`: `<i4`, `<f4`, ...).
pub fn write<T: npyz::Serialize + npyz::AutoSerialize + Copy>(
    path: &Path,
    shape: &[u64],
    data: &[T],
) -> Result<(), SceneError> {
    let io = |e| SceneError::io(path, e);
    let mut file = BufWriter::new(File::create(path).map_err(io)?);
    let mut w = npyz::WriteOptions::<T>::new()
        .default_dtype()
        .shape(shape)
        .writer(&mut file)
        .begin_nd()
        .map_err(io)?;
    w.extend(data.iter().copied()).map_err(io)?;
    w.finish().map_err(io)?;
    // Flush explicitly: BufWriter's drop would swallow a write error.
    file.flush().map_err(io)
}
