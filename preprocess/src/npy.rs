//! NumPy `.npy` (format 1.0) and `.npz` (stored zip, fixed timestamps)
//! encoding and decoding: what `numpy.load(..., allow_pickle=False)` reads.
//! Only little-endian, C-order arrays of plain dtypes; no object arrays.

use thiserror::Error;

/// Element types we write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    /// `<f4`.
    F32,
    /// `<f8`.
    F64,
    /// `<u2`.
    U16,
    /// `<i4`.
    I32,
    /// `|b1`.
    Bool,
    /// `|u1`.
    U8,
}

impl Dtype {
    /// The numpy descr string.
    #[must_use]
    pub fn descr(self) -> &'static str {
        match self {
            Self::F32 => "<f4",
            Self::F64 => "<f8",
            Self::U16 => "<u2",
            Self::I32 => "<i4",
            Self::Bool => "|b1",
            Self::U8 => "|u1",
        }
    }
    /// Bytes per element.
    #[must_use]
    pub fn size(self) -> usize {
        match self {
            Self::Bool | Self::U8 => 1,
            Self::U16 => 2,
            Self::F32 | Self::I32 => 4,
            Self::F64 => 8,
        }
    }
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "<f4" => Self::F32,
            "<f8" => Self::F64,
            "<u2" => Self::U16,
            "<i4" => Self::I32,
            "|b1" => Self::Bool,
            "|u1" => Self::U8,
            _ => return None,
        })
    }
}

/// An encoded array: dtype, shape, little-endian bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct Array {
    /// Element type.
    pub dtype: Dtype,
    /// Shape (C order).
    pub shape: Vec<usize>,
    /// Raw little-endian data.
    pub data: Vec<u8>,
}

impl Array {
    /// From f32 values.
    #[must_use]
    pub fn f32(shape: &[usize], v: &[f32]) -> Self {
        Self { dtype: Dtype::F32, shape: shape.to_vec(), data: v.iter().flat_map(|x| x.to_le_bytes()).collect() }
    }
    /// From f64 values.
    #[must_use]
    pub fn f64(shape: &[usize], v: &[f64]) -> Self {
        Self { dtype: Dtype::F64, shape: shape.to_vec(), data: v.iter().flat_map(|x| x.to_le_bytes()).collect() }
    }
    /// From i32 values.
    #[must_use]
    pub fn i32(shape: &[usize], v: &[i32]) -> Self {
        Self { dtype: Dtype::I32, shape: shape.to_vec(), data: v.iter().flat_map(|x| x.to_le_bytes()).collect() }
    }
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
    /// Number of elements.
    #[must_use]
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }
    /// True for an empty array.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Values as f64 (any numeric dtype).
    #[must_use]
    pub fn to_f64(&self) -> Vec<f64> {
        let d = &self.data;
        match self.dtype {
            Dtype::F32 => d.chunks_exact(4).map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]]))).collect(),
            Dtype::F64 => d.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes"))).collect(),
            Dtype::U16 => d.chunks_exact(2).map(|c| f64::from(u16::from_le_bytes([c[0], c[1]]))).collect(),
            Dtype::I32 => d.chunks_exact(4).map(|c| f64::from(i32::from_le_bytes([c[0], c[1], c[2], c[3]]))).collect(),
            Dtype::Bool | Dtype::U8 => d.iter().map(|&b| f64::from(b)).collect(),
        }
    }

    /// The `.npy` bytes.
    #[must_use]
    pub fn to_npy(&self) -> Vec<u8> {
        let shape = match self.shape.len() {
            1 => format!("({},)", self.shape[0]),
            _ => format!("({})", self.shape.iter().map(ToString::to_string).collect::<Vec<_>>().join(", ")),
        };
        let mut header = format!("{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}", self.dtype.descr());
        // Magic (6) + version (2) + length (2) + header + '\n', padded to 64.
        let total = 10 + header.len() + 1;
        header.push_str(&" ".repeat((64 - total % 64) % 64));
        header.push('\n');
        let mut out = Vec::with_capacity(10 + header.len() + self.data.len());
        out.extend_from_slice(b"\x93NUMPY\x01\x00");
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(&self.data);
        out
    }
}

/// A `.npy` that we cannot read.
#[derive(Debug, Error, PartialEq, Eq)]
#[error("npy: {reason}")]
pub struct NpyError {
    /// What is wrong.
    pub reason: String,
}

/// Parse `.npy` bytes (format 1.x/2.x, little-endian C-order plain dtypes).
pub fn parse_npy(b: &[u8]) -> Result<Array, NpyError> {
    let err = |r: &str| NpyError { reason: r.to_owned() };
    if b.len() < 10 || &b[..6] != b"\x93NUMPY" {
        return Err(err("no NUMPY magic"));
    }
    let (hlen, start) = match b[6] {
        1 => (u16::from_le_bytes([b[8], b[9]]) as usize, 10),
        2 | 3 => {
            if b.len() < 12 {
                return Err(err("truncated header"));
            }
            (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize, 12)
        }
        v => return Err(err(&format!("unsupported version {v}"))),
    };
    let header = std::str::from_utf8(b.get(start..start + hlen).ok_or_else(|| err("truncated header"))?)
        .map_err(|_| err("header is not text"))?;
    let field = |name: &str| -> Option<&str> {
        let i = header.find(&format!("'{name}'"))? + name.len() + 2;
        let rest = header[i..].trim_start().strip_prefix(':')?.trim_start();
        Some(rest)
    };
    let descr = field("descr")
        .and_then(|r| r.strip_prefix('\''))
        .and_then(|r| r.split('\'').next())
        .ok_or_else(|| err("no descr"))?;
    let dtype = Dtype::parse(descr).ok_or_else(|| err(&format!("unsupported dtype {descr}")))?;
    if field("fortran_order").is_some_and(|r| r.starts_with("True")) {
        return Err(err("fortran order"));
    }
    let shape_s = field("shape")
        .and_then(|r| r.strip_prefix('('))
        .and_then(|r| r.split(')').next())
        .ok_or_else(|| err("no shape"))?;
    let shape: Vec<usize> = shape_s
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().map_err(|_| err(&format!("bad shape {shape_s}"))))
        .collect::<Result<_, _>>()?;
    let data = &b[start + hlen..];
    let want = shape.iter().product::<usize>() * dtype.size();
    if data.len() != want {
        return Err(err(&format!("{} data bytes, shape {shape:?} of {descr} needs {want}", data.len())));
    }
    Ok(Array { dtype, shape, data: data.to_vec() })
}

/// A `.npz`: a zip of `<name>.npy` members, stored (no compression), with a
/// fixed timestamp (1980-01-01 00:00), in the given order: byte-identical
/// for identical arrays.
#[must_use]
pub fn to_npz(arrays: &[(&str, &Array)]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut central = Vec::new();
    let (time, date) = (0u16, (1 << 5) | 1u16); // 1980-01-01 00:00:00
    for (name, a) in arrays {
        let fname = format!("{name}.npy");
        let body = a.to_npy();
        let crc = crc32fast::hash(&body);
        let offset = out.len() as u32;
        let put16 = |v: &mut Vec<u8>, x: u16| v.extend_from_slice(&x.to_le_bytes());
        let put32 = |v: &mut Vec<u8>, x: u32| v.extend_from_slice(&x.to_le_bytes());
        // Local file header.
        put32(&mut out, 0x0403_4b50);
        put16(&mut out, 20);
        put16(&mut out, 0);
        put16(&mut out, 0);
        put16(&mut out, time);
        put16(&mut out, date);
        put32(&mut out, crc);
        put32(&mut out, body.len() as u32);
        put32(&mut out, body.len() as u32);
        put16(&mut out, fname.len() as u16);
        put16(&mut out, 0);
        out.extend_from_slice(fname.as_bytes());
        out.extend_from_slice(&body);
        // Central directory entry.
        put32(&mut central, 0x0201_4b50);
        put16(&mut central, 20);
        put16(&mut central, 20);
        put16(&mut central, 0);
        put16(&mut central, 0);
        put16(&mut central, time);
        put16(&mut central, date);
        put32(&mut central, crc);
        put32(&mut central, body.len() as u32);
        put32(&mut central, body.len() as u32);
        put16(&mut central, fname.len() as u16);
        put16(&mut central, 0);
        put16(&mut central, 0);
        put16(&mut central, 0);
        put16(&mut central, 0);
        put32(&mut central, 0);
        put32(&mut central, offset);
        central.extend_from_slice(fname.as_bytes());
    }
    let cd_offset = out.len() as u32;
    let cd_len = central.len() as u32;
    out.extend_from_slice(&central);
    out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
    out.extend_from_slice(&[0, 0, 0, 0]);
    out.extend_from_slice(&(arrays.len() as u16).to_le_bytes());
    out.extend_from_slice(&(arrays.len() as u16).to_le_bytes());
    out.extend_from_slice(&cd_len.to_le_bytes());
    out.extend_from_slice(&cd_offset.to_le_bytes());
    out.extend_from_slice(&[0, 0]);
    out
}

/// Read the members of a stored `.npz` (as written by [`to_npz`] or by
/// `numpy.savez`, whose entries carry their sizes in a data descriptor and,
/// for large arrays, in zip64 extra fields), in central-directory order.
pub fn parse_npz(b: &[u8]) -> Result<Vec<(String, Array)>, NpyError> {
    let err = |r: String| NpyError { reason: r };
    let u16_at = |i: usize| b.get(i..i + 2).map(|x| u16::from_le_bytes([x[0], x[1]]));
    let u32_at = |i: usize| b.get(i..i + 4).map(|x| u32::from_le_bytes([x[0], x[1], x[2], x[3]]));
    let u64_at = |i: usize| b.get(i..i + 8).map(|x| u64::from_le_bytes(x.try_into().expect("8 bytes")));
    // End of central directory: the last signature within the final 64 KiB + 22 bytes.
    let lo = b.len().saturating_sub(22 + 65_535);
    let eocd = (lo..b.len().saturating_sub(21))
        .rev()
        .find(|&i| b[i..i + 4] == [0x50, 0x4b, 0x05, 0x06])
        .ok_or_else(|| err("not a zip archive (no end of central directory)".into()))?;
    let mut entries = u64::from(u16_at(eocd + 10).expect("in range"));
    let mut cd = u64::from(u32_at(eocd + 16).expect("in range"));
    if cd == 0xFFFF_FFFF || entries == 0xFFFF {
        // Zip64 end of central directory, located by its locator just before the EOCD.
        let loc = eocd.checked_sub(20).filter(|&l| b[l..l + 4] == [0x50, 0x4b, 0x06, 0x07]);
        let z = loc.and_then(|l| u64_at(l + 8)).ok_or_else(|| err("zip64 locator missing".into()))? as usize;
        entries = u64_at(z + 32).ok_or_else(|| err("zip64 directory truncated".into()))?;
        cd = u64_at(z + 48).ok_or_else(|| err("zip64 directory truncated".into()))?;
    }
    let mut out = Vec::new();
    let mut i = cd as usize;
    for _ in 0..entries {
        if u32_at(i) != Some(0x0201_4b50) {
            return Err(err(format!("central directory entry at {i}: bad signature")));
        }
        let method = u16_at(i + 10).expect("in range");
        let mut size = u64::from(u32_at(i + 20).ok_or_else(|| err(format!("directory entry at {i}: truncated")))?);
        let nlen = usize::from(u16_at(i + 28).expect("in range"));
        let xlen = usize::from(u16_at(i + 30).expect("in range"));
        let clen = usize::from(u16_at(i + 32).expect("in range"));
        let mut local = u64::from(u32_at(i + 42).expect("in range"));
        let name = String::from_utf8_lossy(b.get(i + 46..i + 46 + nlen).ok_or_else(|| err("name truncated".into()))?)
            .into_owned();
        // Zip64 extra field: the 0xFFFFFFFF values follow in order (uncompressed, compressed, offset).
        let mut x = i + 46 + nlen;
        let end = x + xlen;
        while x + 4 <= end {
            let (id, len) = (u16_at(x).expect("in range"), usize::from(u16_at(x + 2).expect("in range")));
            if id == 1 {
                let mut f = x + 4;
                let mut next = || {
                    let v = u64_at(f);
                    f += 8;
                    v
                };
                let usize_ = if u32_at(i + 24) == Some(0xFFFF_FFFF) { next() } else { None };
                if size == 0xFFFF_FFFF {
                    size = next().or(usize_).ok_or_else(|| err(format!("member {name}: zip64 size missing")))?;
                }
                if local == 0xFFFF_FFFF {
                    local = next().ok_or_else(|| err(format!("member {name}: zip64 offset missing")))?;
                }
            }
            x += 4 + len;
        }
        if method != 0 {
            return Err(err(format!("member {name}: compressed (method {method}); only stored npz is read")));
        }
        let l = local as usize;
        if u32_at(l) != Some(0x0403_4b50) {
            return Err(err(format!("member {name}: no local header at {l}")));
        }
        let start =
            l + 30 + usize::from(u16_at(l + 26).expect("in range")) + usize::from(u16_at(l + 28).expect("in range"));
        let body = b.get(start..start + size as usize).ok_or_else(|| err(format!("member {name}: truncated")))?;
        let short = name.strip_suffix(".npy").unwrap_or(&name).to_owned();
        let a = parse_npy(body).map_err(|e| err(format!("member {short}: {}", e.reason)))?;
        out.push((short, a));
        i += 46 + nlen + xlen + clen;
    }
    Ok(out)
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
    }

    #[test]
    fn npz_roundtrip_and_determinism() {
        let a = Array::f64(&[2], &[1.5, -2.0]);
        let m = Array::bool(&[1, 2], &[true, false]);
        let z = to_npz(&[("a", &a), ("mask", &m)]);
        assert_eq!(z, to_npz(&[("a", &a), ("mask", &m)]));
        let back = parse_npz(&z).unwrap();
        assert_eq!(back[0], ("a".to_string(), a));
        assert_eq!(back[1].1, m);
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
