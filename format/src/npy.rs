//! NumPy `.npy` and `.npz`: what `numpy.load(..., allow_pickle=False)`
//! reads and `numpy.save`/`numpy.savez` write.
//!
//! - `.npy` format 1.0 is written (2.0 when a header outgrows 64 KiB);
//!   1.x, 2.x and 3.x are read. Little-endian (or byte-order-free), C-order
//!   arrays of plain dtypes: `|b1`, `|u1`, `|i1`, `<u2`, `<i2`, `<u4`, `<i4`,
//!   `<u8`, `<i8`, `<f2`, `<f4`, `<f8`. No object arrays, no Fortran order.
//! - `.npz` is a zip of `<name>.npy` members, stored (no compression), with
//!   a fixed timestamp (1980-01-01 00:00), in the order given: identical
//!   arrays give identical bytes. Zip64 records are written only where a
//!   size or offset does not fit 32 bits (so files under 4 GiB are classic
//!   zip), and read wherever they appear (numpy writes them for large
//!   members).
//!
//! Readers never trust a header: every length is checked against the bytes
//! that are there before anything is sized from it, and errors give the
//! byte offset in the file.

use thiserror::Error;

/// Element types.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Dtype {
    /// `|b1`.
    Bool,
    /// `|u1`.
    U8,
    /// `|i1`.
    I8,
    /// `<u2`.
    U16,
    /// `<i2`.
    I16,
    /// `<u4`.
    U32,
    /// `<i4`.
    I32,
    /// `<u8`.
    U64,
    /// `<i8`.
    I64,
    /// `<f2` (IEEE half).
    F16,
    /// `<f4`.
    F32,
    /// `<f8`.
    F64,
}

impl Dtype {
    /// Every dtype, in descr order.
    pub const ALL: [Self; 12] = [
        Self::Bool,
        Self::U8,
        Self::I8,
        Self::U16,
        Self::I16,
        Self::U32,
        Self::I32,
        Self::U64,
        Self::I64,
        Self::F16,
        Self::F32,
        Self::F64,
    ];

    /// The numpy descr string.
    #[must_use]
    pub fn descr(self) -> &'static str {
        match self {
            Self::Bool => "|b1",
            Self::U8 => "|u1",
            Self::I8 => "|i1",
            Self::U16 => "<u2",
            Self::I16 => "<i2",
            Self::U32 => "<u4",
            Self::I32 => "<i4",
            Self::U64 => "<u8",
            Self::I64 => "<i8",
            Self::F16 => "<f2",
            Self::F32 => "<f4",
            Self::F64 => "<f8",
        }
    }

    /// Bytes per element.
    #[must_use]
    pub fn size(self) -> usize {
        match self {
            Self::Bool | Self::U8 | Self::I8 => 1,
            Self::U16 | Self::I16 | Self::F16 => 2,
            Self::U32 | Self::I32 | Self::F32 => 4,
            Self::U64 | Self::I64 | Self::F64 => 8,
        }
    }

    /// Parse a descr; one-byte types may carry any byte-order mark.
    #[must_use]
    pub fn parse(s: &str) -> Option<Self> {
        let one_byte = |t: &str| ["|", "<", ">", "="].iter().any(|o| s == format!("{o}{t}"));
        if one_byte("b1") {
            return Some(Self::Bool);
        }
        if one_byte("u1") {
            return Some(Self::U8);
        }
        if one_byte("i1") {
            return Some(Self::I8);
        }
        Some(match s {
            "<u2" => Self::U16,
            "<i2" => Self::I16,
            "<u4" => Self::U32,
            "<i4" => Self::I32,
            "<u8" => Self::U64,
            "<i8" => Self::I64,
            "<f2" => Self::F16,
            "<f4" => Self::F32,
            "<f8" => Self::F64,
            _ => return None,
        })
    }
}

/// A `.npy` or `.npz` that cannot be read or written.
#[derive(Debug, Clone, Error, PartialEq, Eq)]
#[error("byte {offset}: {reason}")]
pub struct NpyError {
    /// Byte offset in the file (for an `.npz` member: in the `.npz`).
    pub offset: u64,
    /// What is wrong.
    pub reason: String,
}

impl NpyError {
    fn at(offset: usize, reason: impl Into<String>) -> Self {
        Self { offset: offset as u64, reason: reason.into() }
    }
}

/// An array: dtype, shape, little-endian bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct Array {
    /// Element type.
    pub dtype: Dtype,
    /// Shape (C order).
    pub shape: Vec<usize>,
    /// Raw little-endian data.
    pub data: Vec<u8>,
}

/// IEEE half to single precision, exactly (every half is a float).
#[must_use]
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = u32::from(h >> 15) << 31;
    let exp = u32::from((h >> 10) & 0x1f);
    let man = u32::from(h & 0x3ff);
    let bits = match (exp, man) {
        (0, 0) => sign,
        (0, m) => {
            // Subnormal: normalise.
            let shift = m.leading_zeros() - 21;
            let m = (m << shift) & 0x3ff;
            sign | ((127 - 15 + 1 - shift) << 23) | (m << 13)
        }
        (0x1f, 0) => sign | 0x7f80_0000,
        (0x1f, m) => sign | 0x7fc0_0000 | (m << 13),
        (e, m) => sign | ((e + 127 - 15) << 23) | (m << 13),
    };
    f32::from_bits(bits)
}

/// Element count of `shape`, or None on overflow.
fn elements(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d))
}

macro_rules! constructor {
    ($name:ident, $t:ty, $dtype:expr) => {
        #[doc = concat!("From `", stringify!($t), "` values.")]
        #[must_use]
        pub fn $name(shape: &[usize], v: &[$t]) -> Self {
            Self { dtype: $dtype, shape: shape.to_vec(), data: v.iter().flat_map(|x| x.to_le_bytes()).collect() }
        }
    };
}

macro_rules! accessor {
    ($name:ident, $t:ty, $dtype:expr, $n:literal) => {
        #[doc = concat!("The values as `", stringify!($t), "`, if that is the dtype.")]
        #[must_use]
        pub fn $name(&self) -> Option<Vec<$t>> {
            (self.dtype == $dtype).then(|| {
                self.data
                    .chunks_exact($n)
                    .map(|c| {
                        let mut b = [0u8; $n];
                        b.copy_from_slice(c);
                        <$t>::from_le_bytes(b)
                    })
                    .collect()
            })
        }
    };
}

impl Array {
    constructor!(f32, f32, Dtype::F32);
    constructor!(f64, f64, Dtype::F64);
    constructor!(i32, i32, Dtype::I32);
    constructor!(i64, i64, Dtype::I64);
    constructor!(u16, u16, Dtype::U16);
    constructor!(u32, u32, Dtype::U32);

    accessor!(as_f32, f32, Dtype::F32, 4);
    accessor!(as_f64, f64, Dtype::F64, 8);
    accessor!(as_i32, i32, Dtype::I32, 4);
    accessor!(as_i64, i64, Dtype::I64, 8);
    accessor!(as_u16, u16, Dtype::U16, 2);
    accessor!(as_u32, u32, Dtype::U32, 4);

    /// From bools.
    #[must_use]
    pub fn bool(shape: &[usize], v: &[bool]) -> Self {
        Self { dtype: Dtype::Bool, shape: shape.to_vec(), data: v.iter().map(|&b| u8::from(b)).collect() }
    }

    /// From raw little-endian bytes.
    #[must_use]
    pub fn raw(dtype: Dtype, shape: &[usize], data: Vec<u8>) -> Self {
        Self { dtype, shape: shape.to_vec(), data }
    }

    /// The values as bools (any nonzero byte is true), if that is the dtype.
    #[must_use]
    pub fn as_bool(&self) -> Option<Vec<bool>> {
        (self.dtype == Dtype::Bool).then(|| self.data.iter().map(|&b| b != 0).collect())
    }

    /// Number of elements.
    #[must_use]
    pub fn len(&self) -> usize {
        elements(&self.shape).unwrap_or(usize::MAX)
    }

    /// True for an empty array.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Values as f64 (any dtype; integers above 2⁵³ round).
    #[must_use]
    #[allow(clippy::cast_precision_loss, reason = "documented: 64-bit integers above 2^53 round")]
    pub fn to_f64(&self) -> Vec<f64> {
        let d = &self.data;
        let w = |c: &[u8]| -> [u8; 8] {
            let mut b = [0u8; 8];
            b[..c.len()].copy_from_slice(c);
            b
        };
        match self.dtype {
            Dtype::Bool | Dtype::U8 => d.iter().map(|&b| f64::from(b)).collect(),
            Dtype::I8 => d.iter().map(|&b| f64::from(i8::from_le_bytes([b]))).collect(),
            Dtype::U16 => d.chunks_exact(2).map(|c| f64::from(u16::from_le_bytes([c[0], c[1]]))).collect(),
            Dtype::I16 => d.chunks_exact(2).map(|c| f64::from(i16::from_le_bytes([c[0], c[1]]))).collect(),
            Dtype::F16 => d.chunks_exact(2).map(|c| f64::from(f16_to_f32(u16::from_le_bytes([c[0], c[1]])))).collect(),
            Dtype::U32 => d.chunks_exact(4).map(|c| f64::from(u32::from_le_bytes([c[0], c[1], c[2], c[3]]))).collect(),
            Dtype::I32 => d.chunks_exact(4).map(|c| f64::from(i32::from_le_bytes([c[0], c[1], c[2], c[3]]))).collect(),
            Dtype::F32 => d.chunks_exact(4).map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]]))).collect(),
            Dtype::U64 => d.chunks_exact(8).map(|c| u64::from_le_bytes(w(c)) as f64).collect(),
            Dtype::I64 => d.chunks_exact(8).map(|c| i64::from_le_bytes(w(c)) as f64).collect(),
            Dtype::F64 => d.chunks_exact(8).map(|c| f64::from_le_bytes(w(c))).collect(),
        }
    }

    /// Values as f32, for float arrays (`<f2` widens exactly, `<f8` rounds).
    #[must_use]
    #[allow(clippy::cast_possible_truncation, reason = "documented: <f8 rounds to f32")]
    pub fn to_f32(&self) -> Option<Vec<f32>> {
        match self.dtype {
            Dtype::F16 => {
                Some(self.data.chunks_exact(2).map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]]))).collect())
            }
            Dtype::F32 => self.as_f32(),
            Dtype::F64 => self.as_f64().map(|v| v.into_iter().map(|x| x as f32).collect()),
            _ => None,
        }
    }

    /// The `.npy` header dict, padded so that the data starts on a
    /// 64-byte boundary, with its magic and length prefix.
    fn npy_header(&self) -> Vec<u8> {
        npy_header(self.dtype, &self.shape)
    }

    /// The array as an [`ArrayRef`] over its bytes (for [`write_npz`]).
    #[must_use]
    pub fn view(&self) -> ArrayRef<'_> {
        ArrayRef { dtype: self.dtype, shape: self.shape.clone(), values: Values::Raw(&self.data) }
    }

    /// The `.npy` bytes.
    #[must_use]
    pub fn to_npy(&self) -> Vec<u8> {
        let mut out = self.npy_header();
        out.extend_from_slice(&self.data);
        out
    }
}

/// The `.npy` header of an array of `dtype` and `shape`: the dict, padded
/// so that the data starts on a 64-byte boundary, with its magic and
/// length prefix. A `.npy` is this followed by the little-endian values.
#[must_use]
pub fn npy_header(dtype: Dtype, shape: &[usize]) -> Vec<u8> {
    let shape = match shape.len() {
        1 => format!("({},)", shape[0]),
        _ => format!("({})", shape.iter().map(ToString::to_string).collect::<Vec<_>>().join(", ")),
    };
    let dict = format!("{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}", dtype.descr());
    // Version 1: magic (6) + version (2) + u16 length; version 2: u32 length.
    for (version, prefix) in [(1u8, 10usize), (2, 12)] {
        let total = prefix + dict.len() + 1;
        let padded = dict.len() + (64 - total % 64) % 64 + 1;
        let mut out = Vec::with_capacity(prefix + padded);
        out.extend_from_slice(b"\x93NUMPY");
        out.extend_from_slice(&[version, 0]);
        if version == 1 {
            let Ok(n) = u16::try_from(padded) else { continue };
            out.extend_from_slice(&n.to_le_bytes());
        } else {
            let n = u32::try_from(padded).unwrap_or(u32::MAX);
            out.extend_from_slice(&n.to_le_bytes());
        }
        out.extend_from_slice(dict.as_bytes());
        out.resize(prefix + padded - 1, b' ');
        out.push(b'\n');
        return out;
    }
    unreachable!("version 2 takes any header length")
}

/// Values borrowed for writing: raw little-endian bytes, or typed values
/// that [`write_npz`] converts to little-endian in blocks (no copy of the
/// whole array).
#[derive(Debug, Clone, Copy)]
pub enum Values<'a> {
    /// Little-endian bytes as they go to disk.
    Raw(&'a [u8]),
    /// `<f4`.
    F32(&'a [f32]),
    /// `<f8`.
    F64(&'a [f64]),
    /// `<i4`.
    I32(&'a [i32]),
    /// `|b1`, one byte per value.
    Bool(&'a [bool]),
}

/// Bytes per block when typed values are converted for writing.
const BLOCK_BYTES: usize = 64 << 10;

impl Values<'_> {
    /// Bytes on disk.
    #[must_use]
    pub fn byte_len(&self) -> usize {
        match self {
            Self::Raw(b) => b.len(),
            Self::F32(v) => v.len() * 4,
            Self::F64(v) => v.len() * 8,
            Self::I32(v) => v.len() * 4,
            Self::Bool(v) => v.len(),
        }
    }

    /// The on-disk bytes, in order, in blocks of at most 64 KiB (raw bytes in one).
    fn for_each_block<E>(&self, mut f: impl FnMut(&[u8]) -> Result<(), E>) -> Result<(), E> {
        macro_rules! blocks {
            ($v:expr, $n:literal, $to:expr) => {{
                let mut buf = vec![0u8; BLOCK_BYTES.min($v.len() * $n)];
                for c in $v.chunks(BLOCK_BYTES / $n) {
                    let block = &mut buf[..c.len() * $n];
                    for (dst, x) in block.chunks_exact_mut($n).zip(c) {
                        dst.copy_from_slice(&$to(x));
                    }
                    f(block)?;
                }
                Ok(())
            }};
        }
        match self {
            Self::Raw(b) => f(b),
            Self::F32(v) => blocks!(v, 4, |x: &f32| x.to_le_bytes()),
            Self::F64(v) => blocks!(v, 8, |x: &f64| x.to_le_bytes()),
            Self::I32(v) => blocks!(v, 4, |x: &i32| x.to_le_bytes()),
            Self::Bool(v) => blocks!(v, 1, |x: &bool| [u8::from(*x)]),
        }
    }
}

/// An array to write, its values borrowed: what [`write_npz`] streams.
#[derive(Debug, Clone)]
pub struct ArrayRef<'a> {
    /// Element type.
    pub dtype: Dtype,
    /// Shape (C order).
    pub shape: Vec<usize>,
    /// The values.
    pub values: Values<'a>,
}

impl<'a> ArrayRef<'a> {
    /// `<f4` values.
    #[must_use]
    pub fn f32(shape: &[usize], v: &'a [f32]) -> Self {
        Self { dtype: Dtype::F32, shape: shape.to_vec(), values: Values::F32(v) }
    }

    /// `<f8` values.
    #[must_use]
    pub fn f64(shape: &[usize], v: &'a [f64]) -> Self {
        Self { dtype: Dtype::F64, shape: shape.to_vec(), values: Values::F64(v) }
    }

    /// `<i4` values.
    #[must_use]
    pub fn i32(shape: &[usize], v: &'a [i32]) -> Self {
        Self { dtype: Dtype::I32, shape: shape.to_vec(), values: Values::I32(v) }
    }

    /// `|b1` values.
    #[must_use]
    pub fn bool(shape: &[usize], v: &'a [bool]) -> Self {
        Self { dtype: Dtype::Bool, shape: shape.to_vec(), values: Values::Bool(v) }
    }

    /// Raw little-endian bytes of `dtype`.
    #[must_use]
    pub fn raw(dtype: Dtype, shape: &[usize], data: &'a [u8]) -> Self {
        Self { dtype, shape: shape.to_vec(), values: Values::Raw(data) }
    }

    /// The `.npy` bytes (those of [`Array::to_npy`]), converted once into
    /// one buffer.
    #[must_use]
    pub fn to_npy(&self) -> Vec<u8> {
        let mut out = npy_header(self.dtype, &self.shape);
        out.reserve_exact(self.values.byte_len());
        self.values
            .for_each_block(|b| {
                out.extend_from_slice(b);
                Ok::<(), std::convert::Infallible>(())
            })
            .unwrap_or_else(|e| match e {});
        out
    }
}

/// What a `.npy` header says: the dtype, the shape and where the data
/// starts (the header's length).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NpyHeader {
    /// Element type.
    pub dtype: Dtype,
    /// Shape (C order).
    pub shape: Vec<usize>,
    /// Offset of the first data byte.
    pub data_start: usize,
    /// Data bytes the shape needs.
    pub data_len: usize,
}

/// Parse `.npy` bytes. `base` is the offset of `b` in its file (for
/// errors of `.npz` members; 0 for a `.npy` file).
pub fn parse_npy_at(b: &[u8], base: usize) -> Result<Array, NpyError> {
    let h = parse_npy_header(b, base)?;
    let data = &b[h.data_start..];
    if data.len() != h.data_len {
        return Err(NpyError::at(
            base + h.data_start,
            format!("{} data bytes, but shape {:?} of {} needs {}", data.len(), h.shape, h.dtype.descr(), h.data_len),
        ));
    }
    Ok(Array { dtype: h.dtype, shape: h.shape, data: data.to_vec() })
}

/// Parse the header of `.npy` bytes (`b` holds at least the header; the
/// data may follow or not). `base` as for [`parse_npy_at`].
pub fn parse_npy_header(b: &[u8], base: usize) -> Result<NpyHeader, NpyError> {
    let err = |at: usize, r: String| NpyError::at(base + at, r);
    if b.len() < 10 || &b[..6] != b"\x93NUMPY" {
        return Err(err(0, "not a .npy array (no \\x93NUMPY magic)".into()));
    }
    let (hlen, start): (usize, usize) = match b[6] {
        1 => (usize::from(u16::from_le_bytes([b[8], b[9]])), 10),
        2 | 3 => {
            let x = b.get(8..12).ok_or_else(|| err(8, "truncated header length".into()))?;
            let n = u32::from_le_bytes([x[0], x[1], x[2], x[3]]);
            (usize::try_from(n).map_err(|_| err(8, "header length does not fit memory".into()))?, 12)
        }
        v => return Err(err(6, format!("unsupported .npy version {v}"))),
    };
    let end = start.checked_add(hlen).filter(|&e| e <= b.len()).ok_or_else(|| {
        err(start, format!("header of {hlen} bytes but {} bytes follow", b.len().saturating_sub(start)))
    })?;
    let header = std::str::from_utf8(&b[start..end]).map_err(|_| err(start, "the header is not text".into()))?;
    let field = |name: &str| -> Option<&str> {
        let i = header.find(&format!("'{name}'"))? + name.len() + 2;
        let rest = header.get(i..)?.trim_start().strip_prefix(':')?.trim_start();
        Some(rest)
    };
    let descr = field("descr")
        .and_then(|r| r.strip_prefix('\''))
        .and_then(|r| r.split('\'').next())
        .ok_or_else(|| err(start, "no descr in the header".into()))?;
    let dtype = Dtype::parse(descr).ok_or_else(|| {
        err(
            start,
            format!(
                "dtype `{descr}` is not a little-endian plain type (|b1 |u1 |i1 <u2 <i2 <u4 <i4 <u8 <i8 <f2 <f4 <f8)"
            ),
        )
    })?;
    match field("fortran_order") {
        Some(r) if r.starts_with("False") => {}
        Some(r) if r.starts_with("True") => return Err(err(start, "Fortran-order array (C order only)".into())),
        _ => return Err(err(start, "no fortran_order in the header".into())),
    }
    let shape_s = field("shape")
        .and_then(|r| r.strip_prefix('('))
        .and_then(|r| r.split(')').next())
        .ok_or_else(|| err(start, "no shape in the header".into()))?;
    let shape: Vec<usize> = shape_s
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().map_err(|_| err(start, format!("shape ({shape_s}) is not a tuple of sizes"))))
        .collect::<Result<_, _>>()?;
    let want = elements(&shape)
        .and_then(|n| n.checked_mul(dtype.size()))
        .ok_or_else(|| err(start, format!("shape {shape:?} overflows")))?;
    Ok(NpyHeader { dtype, shape, data_start: end, data_len: want })
}

/// Parse a `.npy` file's bytes.
pub fn parse_npy(b: &[u8]) -> Result<Array, NpyError> {
    parse_npy_at(b, 0)
}

const LOCAL: u32 = 0x0403_4b50;
const CENTRAL: u32 = 0x0201_4b50;
const EOCD: u32 = 0x0605_4b50;
const EOCD64: u32 = 0x0606_4b50;
const LOCATOR64: u32 = 0x0706_4b50;
const DOS_TIME: u16 = 0;
const DOS_DATE: u16 = (1 << 5) | 1; // 1980-01-01

fn put16(v: &mut Vec<u8>, x: u16) {
    v.extend_from_slice(&x.to_le_bytes());
}
fn put32(v: &mut Vec<u8>, x: u32) {
    v.extend_from_slice(&x.to_le_bytes());
}
fn put64(v: &mut Vec<u8>, x: u64) {
    v.extend_from_slice(&x.to_le_bytes());
}

/// The 32-bit field for `x`, or the zip64 marker.
fn field32(x: u64, force: bool) -> (u32, bool) {
    match u32::try_from(x) {
        Ok(v) if !force && v != u32::MAX => (v, false),
        _ => (u32::MAX, true),
    }
}

/// A `.npz` of `arrays` in order: stored, fixed timestamps, byte-identical
/// for identical arrays. Zip64 where (and only where) a size, an offset or
/// the member count does not fit the classic fields.
#[must_use]
pub fn to_npz(arrays: &[(&str, &Array)]) -> Vec<u8> {
    npz(arrays, false)
}

/// As [`to_npz`], but with zip64 records for every member and the end of
/// the directory whatever the sizes: what a file above 4 GiB looks like,
/// at any size (for tests and for readers that want to check their zip64
/// path).
#[must_use]
pub fn to_npz_zip64(arrays: &[(&str, &Array)]) -> Vec<u8> {
    npz(arrays, true)
}

#[allow(clippy::cast_possible_truncation, reason = "member names are short ASCII (< 64 KiB), checked by the caller")]
fn npz(arrays: &[(&str, &Array)], force: bool) -> Vec<u8> {
    let views: Vec<(&str, ArrayRef<'_>)> = arrays.iter().map(|(n, a)| (*n, a.view())).collect();
    let mut out = Vec::new();
    npz_into(&mut out, &views, force).expect("writing to a Vec does not fail");
    out
}

/// Stream a `.npz` of `arrays` into `w`: the bytes of [`to_npz`], without
/// a copy of any array (a member's CRC is computed in a first pass over its
/// values, which are then written in blocks). Returns the bytes written.
pub fn write_npz<W: std::io::Write>(w: &mut W, arrays: &[(&str, ArrayRef<'_>)]) -> std::io::Result<u64> {
    npz_into(w, arrays, false)
}

#[allow(clippy::cast_possible_truncation, reason = "member names are short ASCII (< 64 KiB), checked by the caller")]
fn npz_into<W: std::io::Write>(w: &mut W, arrays: &[(&str, ArrayRef<'_>)], force: bool) -> std::io::Result<u64> {
    // Bytes written so far (member offsets and the directory's).
    let mut pos = 0u64;
    let mut central = Vec::new();
    for (name, a) in arrays {
        let mut out = Vec::new();
        let fname = format!("{name}.npy");
        let header = npy_header(a.dtype, &a.shape);
        let mut crc = crc32fast::Hasher::new();
        crc.update(&header);
        a.values
            .for_each_block(|b| {
                crc.update(b);
                Ok::<(), std::convert::Infallible>(())
            })
            .unwrap_or_else(|e| match e {});
        let crc = crc.finalize();
        let size = (header.len() + a.values.byte_len()) as u64;
        let offset = pos;
        let (size32, size64) = field32(size, force);
        let (off32, off64) = field32(offset, force);
        let version = if size64 || off64 { 45 } else { 20 };
        // Local file header; zip64 local extra carries both sizes.
        put32(&mut out, LOCAL);
        put16(&mut out, version);
        put16(&mut out, 0);
        put16(&mut out, 0);
        put16(&mut out, DOS_TIME);
        put16(&mut out, DOS_DATE);
        put32(&mut out, crc);
        put32(&mut out, size32);
        put32(&mut out, size32);
        put16(&mut out, fname.len() as u16);
        put16(&mut out, if size64 { 20 } else { 0 });
        out.extend_from_slice(fname.as_bytes());
        if size64 {
            put16(&mut out, 1);
            put16(&mut out, 16);
            put64(&mut out, size);
            put64(&mut out, size);
        }
        out.extend_from_slice(&header);
        w.write_all(&out)?;
        a.values.for_each_block(|b| w.write_all(b))?;
        pos += out.len() as u64 + a.values.byte_len() as u64;
        // Central directory entry; its zip64 extra holds the marked fields in order.
        let mut extra = Vec::new();
        if size64 {
            put64(&mut extra, size);
            put64(&mut extra, size);
        }
        if off64 {
            put64(&mut extra, offset);
        }
        put32(&mut central, CENTRAL);
        put16(&mut central, version);
        put16(&mut central, version);
        put16(&mut central, 0);
        put16(&mut central, 0);
        put16(&mut central, DOS_TIME);
        put16(&mut central, DOS_DATE);
        put32(&mut central, crc);
        put32(&mut central, size32);
        put32(&mut central, size32);
        put16(&mut central, fname.len() as u16);
        put16(&mut central, if extra.is_empty() { 0 } else { extra.len() as u16 + 4 });
        put16(&mut central, 0);
        put16(&mut central, 0);
        put16(&mut central, 0);
        put32(&mut central, 0);
        put32(&mut central, off32);
        central.extend_from_slice(fname.as_bytes());
        if !extra.is_empty() {
            put16(&mut central, 1);
            put16(&mut central, extra.len() as u16);
            central.extend_from_slice(&extra);
        }
    }
    let cd_offset = pos;
    let cd_len = central.len() as u64;
    let entries = arrays.len() as u64;
    let mut out = central;
    let (cd_off32, a) = field32(cd_offset, force);
    let (cd_len32, b) = field32(cd_len, force);
    let entries16 = u16::try_from(entries).ok().filter(|&e| !force && e != u16::MAX);
    if a || b || entries16.is_none() {
        let eocd64 = cd_offset + out.len() as u64;
        put32(&mut out, EOCD64);
        put64(&mut out, 44);
        put16(&mut out, 45);
        put16(&mut out, 45);
        put32(&mut out, 0);
        put32(&mut out, 0);
        put64(&mut out, entries);
        put64(&mut out, entries);
        put64(&mut out, cd_len);
        put64(&mut out, cd_offset);
        put32(&mut out, LOCATOR64);
        put32(&mut out, 0);
        put64(&mut out, eocd64);
        put32(&mut out, 1);
    }
    put32(&mut out, EOCD);
    put32(&mut out, 0);
    put16(&mut out, entries16.unwrap_or(u16::MAX));
    put16(&mut out, entries16.unwrap_or(u16::MAX));
    put32(&mut out, cd_len32);
    put32(&mut out, cd_off32);
    put16(&mut out, 0);
    w.write_all(&out)?;
    Ok(cd_offset + out.len() as u64)
}

/// Bounds-checked little-endian reads of a byte buffer.
struct Bytes<'a>(&'a [u8]);

impl Bytes<'_> {
    fn slice(&self, at: u64, n: u64, what: &str) -> Result<&[u8], NpyError> {
        let s = usize::try_from(at).ok();
        let e = s.and_then(|s| s.checked_add(usize::try_from(n).ok()?));
        match (s, e) {
            (Some(s), Some(e)) if e <= self.0.len() => Ok(&self.0[s..e]),
            _ => Err(NpyError {
                offset: at,
                reason: format!("{what}: {n} bytes at {at} run past the end of the file ({} bytes)", self.0.len()),
            }),
        }
    }
    fn u16(&self, at: u64, what: &str) -> Result<u16, NpyError> {
        let b = self.slice(at, 2, what)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&self, at: u64, what: &str) -> Result<u32, NpyError> {
        let b = self.slice(at, 4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&self, at: u64, what: &str) -> Result<u64, NpyError> {
        let b = self.slice(at, 8, what)?;
        let mut x = [0u8; 8];
        x.copy_from_slice(b);
        Ok(u64::from_le_bytes(x))
    }
}

/// Read the members of a stored `.npz` (as written by [`to_npz`] or by
/// `numpy.savez`, whose entries carry their sizes in a data descriptor
/// and, for large members, in zip64 extra fields), in central-directory
/// order, names without `.npy`.
pub fn parse_npz(b: &[u8]) -> Result<Vec<(String, Array)>, NpyError> {
    let r = Bytes(b);
    let len = b.len() as u64;
    // End of central directory: the last signature within the final 64 KiB + 22 bytes.
    let lo = b.len().saturating_sub(22 + 65_535);
    let eocd = (lo..b.len().saturating_sub(21))
        .rev()
        .find(|&i| b[i..i + 4] == EOCD.to_le_bytes())
        .ok_or_else(|| NpyError::at(b.len(), "not a zip archive (no end of central directory record)"))?
        as u64;
    let mut entries = u64::from(r.u16(eocd + 10, "end of central directory")?);
    let mut cd_len = u64::from(r.u32(eocd + 12, "end of central directory")?);
    let mut cd = u64::from(r.u32(eocd + 16, "end of central directory")?);
    if cd == u64::from(u32::MAX) || cd_len == u64::from(u32::MAX) || entries == u64::from(u16::MAX) {
        // Zip64 end of central directory, found through its locator just before the EOCD.
        let loc = eocd
            .checked_sub(20)
            .filter(|&l| r.u32(l, "zip64 locator").ok() == Some(LOCATOR64))
            .ok_or_else(|| NpyError { offset: eocd, reason: "zip64 fields but no zip64 locator".into() })?;
        let z = r.u64(loc + 8, "zip64 locator")?;
        if r.u32(z, "zip64 end of central directory")? != EOCD64 {
            return Err(NpyError { offset: z, reason: "no zip64 end of central directory record".into() });
        }
        entries = r.u64(z + 32, "zip64 end of central directory")?;
        cd_len = r.u64(z + 40, "zip64 end of central directory")?;
        cd = r.u64(z + 48, "zip64 end of central directory")?;
    }
    // Every directory entry takes at least 46 bytes of the directory.
    r.slice(cd, cd_len, "central directory")?;
    if entries.checked_mul(46).is_none_or(|n| n > cd_len) {
        return Err(NpyError {
            offset: eocd,
            reason: format!("{entries} members cannot fit a {cd_len}-byte directory"),
        });
    }
    let mut out = Vec::new();
    let mut i = cd;
    // Members lie in order and do not overlap (as zip writers and numpy lay
    // them out), so the arrays copied never add up to more than the file.
    let mut members_end = 0u64;
    for _ in 0..entries {
        if r.u32(i, "central directory entry")? != CENTRAL {
            return Err(NpyError { offset: i, reason: "central directory entry: bad signature".into() });
        }
        let method = r.u16(i + 10, "central directory entry")?;
        let mut csize = u64::from(r.u32(i + 20, "central directory entry")?);
        let mut usize_ = u64::from(r.u32(i + 24, "central directory entry")?);
        let nlen = u64::from(r.u16(i + 28, "central directory entry")?);
        let xlen = u64::from(r.u16(i + 30, "central directory entry")?);
        let clen = u64::from(r.u16(i + 32, "central directory entry")?);
        let mut local = u64::from(r.u32(i + 42, "central directory entry")?);
        let name = String::from_utf8_lossy(r.slice(i + 46, nlen, "member name")?).into_owned();
        // Zip64 extra field: the fields marked 0xFFFFFFFF follow in order
        // (uncompressed size, compressed size, local header offset).
        let mut x = i + 46 + nlen;
        let end = x + xlen;
        r.slice(x, xlen, "extra fields")?;
        while x + 4 <= end {
            let id = r.u16(x, "extra field")?;
            let flen = u64::from(r.u16(x + 2, "extra field")?);
            if id == 1 {
                let mut f = x + 4;
                let fend = (x + 4 + flen).min(end);
                let mut next = |what: &str| -> Result<u64, NpyError> {
                    if f + 8 > fend {
                        return Err(NpyError { offset: f, reason: format!("member {name}: zip64 {what} missing") });
                    }
                    let v = r.u64(f, "zip64 extra field")?;
                    f += 8;
                    Ok(v)
                };
                if usize_ == u64::from(u32::MAX) {
                    usize_ = next("size")?;
                }
                if csize == u64::from(u32::MAX) {
                    csize = next("compressed size")?;
                }
                if local == u64::from(u32::MAX) {
                    local = next("offset")?;
                }
            }
            x += 4 + flen;
        }
        if method != 0 {
            return Err(NpyError {
                offset: i,
                reason: format!("member {name}: compressed (method {method}); only stored .npz (numpy.savez) is read"),
            });
        }
        if csize != usize_ {
            return Err(NpyError {
                offset: i,
                reason: format!("member {name}: stored sizes disagree ({csize} and {usize_})"),
            });
        }
        if local < members_end {
            return Err(NpyError {
                offset: i,
                reason: format!("member {name} overlaps the previous member (local header at {local})"),
            });
        }
        if r.u32(local, "local header")? != LOCAL {
            return Err(NpyError { offset: local, reason: format!("member {name}: no local header") });
        }
        let start =
            local + 30 + u64::from(r.u16(local + 26, "local header")?) + u64::from(r.u16(local + 28, "local header")?);
        let body = r.slice(start, csize, &format!("member {name}"))?;
        members_end = start + csize;
        let want_crc = r.u32(i + 16, "central directory entry")?;
        if crc32fast::hash(body) != want_crc {
            return Err(NpyError { offset: start, reason: format!("member {name}: CRC-32 does not match its bytes") });
        }
        let short = name.strip_suffix(".npy").unwrap_or(&name).to_owned();
        let base = usize::try_from(start).map_err(|_| NpyError { offset: start, reason: "offset too large".into() })?;
        let a = parse_npy_at(body, base)
            .map_err(|e| NpyError { offset: e.offset, reason: format!("member {short}: {}", e.reason) })?;
        out.push((short, a));
        i += 46 + nlen + xlen + clen;
        if i > len {
            return Err(NpyError { offset: i, reason: "central directory runs past the end of the file".into() });
        }
    }
    Ok(out)
}

/// The members of an `.npz` by name, with typed getters that say which
/// array is missing or of the wrong dtype or shape.
#[derive(Debug, Clone)]
pub struct Npz {
    /// Members in file order.
    pub members: Vec<(String, Array)>,
}

impl Npz {
    /// Parse `.npz` bytes.
    pub fn parse(b: &[u8]) -> Result<Self, NpyError> {
        Ok(Self { members: parse_npz(b)? })
    }

    /// A member by name.
    #[must_use]
    pub fn get(&self, name: &str) -> Option<&Array> {
        self.members.iter().find(|(n, _)| n == name).map(|(_, a)| a)
    }

    /// A member that must exist with this dtype.
    pub fn require(&self, name: &str, dtype: Dtype) -> Result<&Array, NpyError> {
        let a = self.get(name).ok_or_else(|| NpyError::at(0, format!("no array `{name}`")))?;
        if a.dtype != dtype {
            return Err(NpyError::at(0, format!("`{name}` is {}, want {}", a.dtype.descr(), dtype.descr())));
        }
        Ok(a)
    }

    /// A member that must exist with this dtype and shape.
    pub fn require_shape(&self, name: &str, dtype: Dtype, shape: &[usize]) -> Result<&Array, NpyError> {
        let a = self.require(name, dtype)?;
        if a.shape != shape {
            return Err(NpyError::at(0, format!("`{name}` has shape {:?}, want {shape:?}", a.shape)));
        }
        Ok(a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_golden_header() {
        let a = Array::f32(&[2, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let b = a.to_npy();
        assert_eq!(b.len() % 64, 24, "header padded to 64: data follows at 64");
        assert_eq!(&b[..10], b"\x93NUMPY\x01\x00\x76\x00");
        let header = std::str::from_utf8(&b[10..128]).unwrap();
        assert!(header.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }"));
        assert!(header.ends_with('\n'));
        assert_eq!(parse_npy(&b).unwrap(), a);
        let one = Array::i32(&[3], &[1, 2, 3]).to_npy();
        assert!(std::str::from_utf8(&one[10..74]).unwrap().contains("'shape': (3,)"));
        let scalar = Array::f64(&[], &[2.5]).to_npy();
        assert!(std::str::from_utf8(&scalar[10..74]).unwrap().contains("'shape': ()"));
        assert_eq!(parse_npy(&scalar).unwrap().to_f64(), [2.5]);
    }

    #[test]
    fn every_dtype_round_trips() {
        for dtype in Dtype::ALL {
            let a = Array::raw(dtype, &[2, 1], vec![1; 2 * dtype.size()]);
            assert_eq!(parse_npy(&a.to_npy()).unwrap(), a, "{dtype:?}");
            assert_eq!(Dtype::parse(dtype.descr()), Some(dtype));
        }
        assert_eq!(Dtype::parse(">f4"), None, "big-endian is refused");
        assert_eq!(Dtype::parse("<u1"), Some(Dtype::U8));
    }

    #[test]
    fn half_floats_convert_exactly() {
        for (h, f) in [
            (0x3c00u16, 1.0f32),
            (0xc000, -2.0),
            (0x3800, 0.5),
            (0x7bff, 65504.0),
            (0x0001, 5.960_464_5e-8),
            (0x0400, 6.103_515_6e-5),
            (0x8000, -0.0),
            (0x7c00, f32::INFINITY),
        ] {
            assert_eq!(f16_to_f32(h).to_bits(), f.to_bits(), "{h:#06x}");
        }
        assert!(f16_to_f32(0x7e00).is_nan());
    }

    #[test]
    fn damaged_headers_are_errors_with_offsets() {
        let good = Array::u16(&[4], &[1, 2, 3, 4]).to_npy();
        let mut lying = good.clone();
        lying[8] = 0xff; // header length beyond the file
        let e = parse_npy(&lying).unwrap_err();
        assert!(e.reason.contains("header of"), "{e}");
        let e = parse_npy(&good[..good.len() - 1]).unwrap_err();
        assert_eq!(e.offset, 128, "{e}");
        let huge = String::from_utf8(good[10..64].to_vec()).unwrap().replace("(4,)", "(99999999999999999999,)");
        let mut b = good[..10].to_vec();
        b.extend_from_slice(huge.as_bytes());
        assert!(parse_npy(&b).is_err());
        let over = Array::raw(Dtype::F64, &[usize::MAX / 2, 4], vec![]).npy_header();
        assert!(parse_npy(&over).unwrap_err().reason.contains("overflows"));
    }

    #[test]
    fn npz_roundtrip_and_determinism() {
        let a = Array::f64(&[2], &[1.5, -2.0]);
        let m = Array::bool(&[1, 2], &[true, false]);
        let z = to_npz(&[("a", &a), ("mask", &m)]);
        assert_eq!(z, to_npz(&[("a", &a), ("mask", &m)]));
        let back = parse_npz(&z).unwrap();
        assert_eq!(back[0], ("a".to_string(), a.clone()));
        assert_eq!(back[1].1, m);
        // The zip64 form reads back the same.
        let z64 = to_npz_zip64(&[("a", &a), ("mask", &m)]);
        assert_ne!(z64, z);
        assert_eq!(parse_npz(&z64).unwrap(), back);
    }

    #[test]
    fn streamed_npz_is_the_bytes_of_to_npz() {
        // Larger than a conversion block (64 KiB), and every typed kind.
        let f: Vec<f32> = (0..40_000u16).map(|i| f32::from(i) * 0.25 - 7.0).collect();
        let d: Vec<f64> = (0..9_000).map(|i| f64::from(i).sin()).collect();
        let n: Vec<i32> = (0..20_001).map(|i| i * 7 - 3).collect();
        let b: Vec<bool> = (0..70_000).map(|i| i % 3 == 0).collect();
        let raw = vec![5u8, 6, 7];
        let owned = to_npz(&[
            ("f", &Array::f32(&[200, 200], &f)),
            ("d", &Array::f64(&[9_000], &d)),
            ("n", &Array::i32(&[20_001], &n)),
            ("b", &Array::bool(&[70_000], &b)),
            ("r", &Array::raw(Dtype::U8, &[3], raw.clone())),
        ]);
        let mut streamed = Vec::new();
        let written = write_npz(
            &mut streamed,
            &[
                ("f", ArrayRef::f32(&[200, 200], &f)),
                ("d", ArrayRef::f64(&[9_000], &d)),
                ("n", ArrayRef::i32(&[20_001], &n)),
                ("b", ArrayRef::bool(&[70_000], &b)),
                ("r", ArrayRef::raw(Dtype::U8, &[3], &raw)),
            ],
        )
        .unwrap();
        assert_eq!(ArrayRef::f32(&[200, 200], &f).to_npy(), Array::f32(&[200, 200], &f).to_npy());
        assert_eq!(ArrayRef::f64(&[9_000], &d).to_npy(), Array::f64(&[9_000], &d).to_npy());
        assert_eq!(written, streamed.len() as u64);
        assert!(streamed == owned, "streamed and in-memory .npz differ");
        assert_eq!(parse_npz(&streamed).unwrap()[0].1.as_f32().unwrap(), f);
    }

    #[test]
    fn npz_damage_is_an_error() {
        let z = to_npz(&[("a", &Array::f32(&[3], &[1.0, 2.0, 3.0]))]);
        for cut in 0..z.len() {
            assert!(parse_npz(&z[..cut]).is_err(), "prefix of {cut} bytes");
        }
        let mut flipped = z.clone();
        flipped[100] ^= 1; // inside the array data: the CRC catches it
        assert!(parse_npz(&flipped).unwrap_err().reason.contains("CRC"));
    }

    #[test]
    fn reads_numpy_savez_output() {
        // Made by tests/python/make_npz_fixture.py (numpy.savez: data descriptors).
        let z = parse_npz(include_bytes!("../../tests/fixtures/numpy_savez.npz")).unwrap();
        let names: Vec<&str> = z.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["frame_a", "uv", "valid"]);
        assert_eq!(z[0].1, Array::i32(&[3], &[0, 1, 2]));
        assert_eq!(z[1].1.shape, [2, 3, 2]);
        assert_eq!(z[1].1.to_f64()[11], 11.0);
        assert_eq!(z[2].1, Array::bool(&[1, 3], &[true, false, true]));
    }
}
