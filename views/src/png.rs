//! PNG encoding of rgb8 images, fast: the exact bytes of the `png` crate's
//! fastest compression with the Sub filter (what
//! [`crate::render::encode_view_png`] has always written: the frames'
//! `rgb.png` and the rendered views), at a fraction of its cost.
//!
//! The `png` crate compresses with `fdeflate`'s Huffman-only encoder: one
//! dynamic block whose code (tuned for filtered image data) is fixed, each
//! filtered row written as literals, with runs of zero bytes found eight
//! bytes at a time coded as matches at distance 1. This module writes the
//! same bit stream with less work per byte: the Sub filter, the Adler-32 and
//! the Huffman coding run over one row in cache, the codes of two bytes
//! come from one table lookup, the ends of zero runs are found without
//! branches on the data, each row's bits are stored eight bytes at a time
//! into a row-sized scratch and appended to the file's buffer (no
//! `io::Write` call per eight bytes, no whole compressed stream copied into
//! the file afterwards), and the CRC is computed over the finished chunk.
//!
//! Nothing of `fdeflate`'s code table is copied: the encoder reads it, once
//! per process, out of the block header that `fdeflate` itself writes, and
//! checks the shape this encoder relies on (a distance code of one bit for
//! distance 1); were that ever different, [`encode_rgb8_sub`] falls back to
//! the `png` crate. The tests hold the two to the same bytes on every kind of
//! row (zero runs at every alignment, widths that leave remainders, noise
//! that falls back to stored blocks).

#![allow(
    clippy::inline_always,
    reason = "the bit writer's steps must inline into the row loop, where its state stays in registers (measured)"
)]
use std::sync::OnceLock;

/// The Sub filter's row tag.
const FILTER_SUB: u8 = 1;
/// Bytes per pixel (rgb8).
const BPP: usize = 3;

/// A Huffman code, bits in emission order (LSB first), and its length.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Bits {
    bits: u32,
    len: u32,
}

/// The code `fdeflate` writes, read from its block header.
#[derive(Debug)]
struct Code {
    /// The zlib header and the block header, whole bytes.
    head: Vec<u8>,
    /// The header's last bits (not a whole byte).
    head_tail: Bits,
    /// Literal codes, one per byte value.
    lit: [Bits; 256],
    /// Packed codes of two literals, indexed by the bytes as a
    /// little-endian `u16` (the first byte's code first; literals are at
    /// most 12 bits).
    pair: Vec<u32>,
    /// Packed codes of a run of `r` zero bytes, `r` in 0..=258 (0: nothing).
    runs: Vec<u32>,
    /// End of block.
    eob: Bits,
    /// The length symbol 285 (258 bytes) followed by the distance code.
    len258: Bits,
    /// Per match length 3..=258 (index `len - 3`): the length symbol's
    /// code, then its extra bits, then the distance code.
    lengths: Vec<Bits>,
}

impl Code {
    /// The process's code (`None` if `fdeflate`'s header is not of the
    /// shape this encoder reproduces; callers then use the `png` crate).
    fn get() -> Option<&'static Self> {
        static CODE: OnceLock<Option<Code>> = OnceLock::new();
        CODE.get_or_init(Self::read).as_ref()
    }

    fn read() -> Option<Self> {
        // An empty stream: zlib header, dynamic block header, end of block,
        // padding, Adler-32.
        let empty = fdeflate::Compressor::new(Vec::new()).ok()?.finish().ok()?;
        let mut r = BitReader { data: &empty, pos: 0 };
        if r.take(8)? != 0x78 || r.take(8)? != 0x01 {
            return None;
        }
        let (lit_lens, dist_lens) = read_dynamic_header(&mut r)?;
        let head_bits = r.pos;
        let codes = canonical(&lit_lens)?;
        let dist = canonical(&dist_lens)?;
        // The runs are matches at distance 1: its code must be one bit,
        // 0 (what `fdeflate` writes), and code 0 the only distance used.
        if dist_lens.first() != Some(&1) || dist[0].bits != 0 {
            return None;
        }
        let sym = |s: usize| codes.get(s).copied().filter(|c| c.len > 0);
        let mut lit = [Bits::default(); 256];
        for (b, l) in lit.iter_mut().enumerate() {
            *l = sym(b)?;
        }
        // The bit writer takes four literals between flushes (≤ 48 bits
        // beside the ≤ 7 pending).
        if lit.iter().any(|c| c.len > 12) {
            return None;
        }
        let d = dist[0];
        let join = |a: Bits, b: Bits| Bits { bits: a.bits | (b.bits << a.len), len: a.len + b.len };
        let len258 = join(sym(285)?, d);
        let mut lengths = Vec::with_capacity(256);
        for len in 3..=258u32 {
            let (s, base, extra) = length_symbol(len);
            let c = join(sym(s)?, Bits { bits: len - base, len: extra });
            lengths.push(join(c, d));
        }
        let head = empty[..head_bits / 8].to_vec();
        let tail_len = (head_bits % 8) as u32;
        let head_tail = Bits { bits: u32::from(empty[head_bits / 8]) & ((1 << tail_len) - 1), len: tail_len };
        let pack = |c: Bits| c.bits | (c.len << 24);
        let pair = (0..=u16::MAX)
            .map(|i| {
                let [a, b] = i.to_le_bytes().map(|x| lit[usize::from(x)]);
                pack(join(a, b))
            })
            .collect();
        // A run: a literal 0, then (for 258 zero bytes at most) one match
        // for the rest if more than 4 bytes are left, else that many zeros.
        let mut runs = vec![0];
        for r in 1..=258u32 {
            let left = r - 1;
            let c = if left > 4 {
                join(lit[0], lengths[left as usize - 3])
            } else {
                (0..left).fold(lit[0], |c, _| join(c, lit[0]))
            };
            if c.len > 24 {
                return None;
            }
            runs.push(pack(c));
        }
        Some(Self { head, head_tail, lit, pair, runs, eob: sym(256)?, len258, lengths })
    }
}

/// RFC 1951 3.2.5: the length symbol of a match length (3..=258), its base
/// length and its number of extra bits.
fn length_symbol(len: u32) -> (usize, u32, u32) {
    if len == 258 {
        return (285, 258, 0);
    }
    let mut base = 3;
    for s in 257..285 {
        let extra = if s < 265 { 0 } else { (s - 261) / 4 };
        if len < base + (1 << extra) {
            return (s as usize, base, extra);
        }
        base += 1 << extra;
    }
    unreachable!("length {len} is within 3..=258")
}

struct BitReader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl BitReader<'_> {
    fn take(&mut self, n: u32) -> Option<u32> {
        let mut v = 0;
        for i in 0..n {
            let byte = *self.data.get(self.pos / 8)?;
            v |= u32::from((byte >> (self.pos % 8)) & 1) << i;
            self.pos += 1;
        }
        Some(v)
    }

    /// One symbol of a canonical code given by its lengths (bit by bit: the
    /// header is read once per process).
    fn symbol(&mut self, codes: &[Bits]) -> Option<usize> {
        let (mut v, mut len) = (0u32, 0u32);
        while len < 16 {
            v |= self.take(1)? << len;
            len += 1;
            if let Some(s) = codes.iter().position(|c| c.len == len && c.bits == v) {
                return Some(s);
            }
        }
        None
    }
}

/// RFC 1951 3.2.7: the order of the code length code lengths.
const CODE_LENGTH_ORDER: [usize; 19] = [16, 17, 18, 0, 8, 7, 9, 6, 10, 5, 11, 4, 12, 3, 13, 2, 14, 1, 15];

/// RFC 1951 3.2.7: a dynamic block's header → the code lengths of the
/// literal/length and the distance alphabets.
fn read_dynamic_header(r: &mut BitReader<'_>) -> Option<(Vec<u8>, Vec<u8>)> {
    let _final_block = r.take(1)?;
    if r.take(2)? != 2 {
        return None;
    }
    let hlit = r.take(5)? as usize + 257;
    let hdist = r.take(5)? as usize + 1;
    let hclen = r.take(4)? as usize + 4;
    let mut cl_lens = [0u8; 19];
    for &i in &CODE_LENGTH_ORDER[..hclen] {
        cl_lens[i] = r.take(3)? as u8;
    }
    let cl_codes = canonical(&cl_lens)?;
    let mut lens: Vec<u8> = Vec::with_capacity(hlit + hdist);
    while lens.len() < hlit + hdist {
        match r.symbol(&cl_codes)? {
            s @ 0..=15 => lens.push(s as u8),
            16 => {
                let prev = *lens.last()?;
                let n = 3 + r.take(2)?;
                lens.extend(std::iter::repeat_n(prev, n as usize));
            }
            17 => {
                let n = 3 + r.take(3)?;
                lens.extend(std::iter::repeat_n(0, n as usize));
            }
            _ => {
                let n = 11 + r.take(7)?;
                lens.extend(std::iter::repeat_n(0, n as usize));
            }
        }
    }
    if lens.len() != hlit + hdist {
        return None;
    }
    let dist = lens.split_off(hlit);
    Some((lens, dist))
}

/// RFC 1951 3.2.2: the canonical codes of a list of code lengths, bit
/// order reversed for LSB-first emission. `None` for an oversubscribed list.
fn canonical(lens: &[u8]) -> Option<Vec<Bits>> {
    let mut count = [0u32; 16];
    for &l in lens {
        *count.get_mut(usize::from(l))? += 1;
    }
    count[0] = 0;
    let mut next = [0u32; 16];
    let mut code = 0u32;
    for bits in 1..16 {
        code = (code + count[bits - 1]) << 1;
        next[bits] = code;
        if code + count[bits] > 1 << bits {
            return None;
        }
    }
    Some(
        lens.iter()
            .map(|&l| {
                if l == 0 {
                    return Bits::default();
                }
                let c = next[usize::from(l)];
                next[usize::from(l)] += 1;
                Bits { bits: c.reverse_bits() >> (32 - u32::from(l)), len: u32::from(l) }
            })
            .collect(),
    )
}

/// The bit stream, LSB first, into a row's scratch (its whole bytes move
/// to the file after each row). At most 56 bits are put between two
/// [`Out::flush`]es (four literals of at most 12 bits, a run's codes of at
/// most 23); a flush stores eight bytes, so the scratch has 8 to spare.
struct Out<'a> {
    buf: &'a mut [u8],
    pos: usize,
    acc: u64,
    n: u32,
}

impl Out<'_> {
    #[inline(always)]
    fn put(&mut self, c: Bits) {
        self.acc |= u64::from(c.bits).wrapping_shl(self.n);
        self.n = self.n.wrapping_add(c.len);
    }

    /// A packed code (bits in the low 24 bits, the length in the high 8).
    #[inline(always)]
    fn put_packed(&mut self, c: u32) {
        self.acc |= u64::from(c & 0x00ff_ffff).wrapping_shl(self.n);
        self.n = self.n.wrapping_add(c >> 24);
    }

    /// The whole bytes of the accumulator into the scratch.
    #[inline(always)]
    fn flush(&mut self) {
        self.buf[self.pos..self.pos + 8].copy_from_slice(&self.acc.to_le_bytes());
        self.pos = self.pos.wrapping_add((self.n / 8) as usize);
        self.acc = self.acc.wrapping_shr(self.n & !7);
        self.n &= 7;
    }
}

/// `fdeflate`'s `write_data` on one filtered row, bit for bit: eight bytes
/// at a time, a chunk of zeros extends the run, a run ends at the first
/// non-zero byte of a chunk (its zero bytes before it join the run), the
/// zero bytes that end a chunk start a run (within a row only), and the
/// row's last `len % 8` bytes are literals after any pending run.
///
/// Without branches on the data but for the chunk of zeros and the run
/// longer than 258 bytes: half of the chunks of a filtered camera frame end
/// or start a run, so "does it?" is a coin toss for the branch predictor.
#[inline(always)]
fn encode_row(code: &Code, row: &[u8], o: &mut Out<'_>) {
    let len0 = code.lit[0].len;
    let mut run = 0u32;
    let mut chunks = row.chunks_exact(8);
    for chunk in &mut chunks {
        let word = u64::from_le_bytes(chunk.try_into().expect("chunks of 8"));
        if word == 0 {
            run = run.wrapping_add(8);
            continue;
        }
        // The chunk's first zero bytes end a pending run (none: 0 bytes).
        // (Masks, not branches: `x & 0u32.wrapping_sub(c)` is `x` or 0.)
        let lo = (word.trailing_zeros() / 8) & 0u32.wrapping_sub(u32::from(run > 0));
        let ended = run.wrapping_add(lo);
        if ended > 258 {
            write_run(code, ended, o);
        } else {
            o.put_packed(code.runs[ended as usize]);
            o.flush();
        }
        // Its last zero bytes start the next run; the bytes between are
        // literals. With the ended run's bytes shifted out, the top `z`
        // bytes of `v` are zeros (the next run's, and those the shift
        // brought in), so all eight are coded two at a time, one lookup per
        // pair, and each half's codes of those zeros are cut off its end
        // (a length and a mask instead of a mask per pair and a second
        // lookup for a lone byte: 10 % of the encoder's time).
        run = word.leading_zeros() / 8;
        let v = word >> (8 * lo);
        let z = run + lo;
        for half in 0..2u32 {
            let mut bits = 0u64;
            let mut len = 0u32;
            for j in 0..2u32 {
                let i = 2 * half + j; // the pair of bytes 2i, 2i + 1
                let c = code.pair[((v >> (16 * i)) & 0xffff) as usize];
                bits |= u64::from(c & 0x00ff_ffff).wrapping_shl(len);
                len = len.wrapping_add(c >> 24);
            }
            let zeros = if half == 1 { z.min(4) } else { z.saturating_sub(4) };
            len = len.wrapping_sub(zeros * len0);
            bits &= 1u64.wrapping_shl(len).wrapping_sub(1);
            o.acc |= bits.wrapping_shl(o.n);
            o.n = o.n.wrapping_add(len);
            o.flush();
        }
    }
    if run > 0 {
        write_run(code, run, o);
    }
    for &b in chunks.remainder() {
        o.put(code.lit[usize::from(b)]);
        o.flush();
    }
}

/// A run of `run` zero bytes: a literal 0, then matches of distance 1 —
/// 258 bytes at a time, then one match for the rest if more than 4 bytes
/// are left, else that many literal zeros.
fn write_run(code: &Code, run: u32, o: &mut Out<'_>) {
    o.put(code.lit[0]);
    let mut left = run.wrapping_sub(1);
    while left >= 258 {
        o.put(code.len258);
        o.flush();
        left = left.wrapping_sub(258);
    }
    if left > 4 {
        o.put(code.lengths[left as usize - 3]);
    } else {
        for _ in 0..left {
            o.put(code.lit[0]);
        }
    }
    o.flush();
}

/// Start a chunk: its length (patched later) and type.
fn begin_chunk(out: &mut Vec<u8>, kind: [u8; 4]) -> usize {
    let at = out.len();
    out.extend_from_slice(&[0; 4]);
    out.extend_from_slice(&kind);
    at
}

/// End the chunk begun at `at`: its length and CRC (type and data).
fn end_chunk(out: &mut Vec<u8>, at: usize) {
    let len = u32::try_from(out.len() - at - 8).expect("a PNG chunk below 2 GiB");
    out[at..at + 4].copy_from_slice(&len.to_be_bytes());
    let crc = crc32fast::hash(&out[at + 4..]);
    out.extend_from_slice(&crc.to_be_bytes());
}

/// A PNG of packed rgb8 (`width × height × 3` bytes): 8-bit RGB, the Sub
/// filter on every row, `fdeflate`'s Huffman-only compression, falling back
/// to stored blocks where those are smaller — the bytes of the `png` crate
/// (`Compression::Fast`, `Filter::Sub`), appended to `out` (whose spare
/// capacity is then given back).
///
/// # Panics
/// If `rgb8` is not `width × height × 3` bytes.
pub fn encode_rgb8_sub(width: u32, height: u32, rgb8: &[u8], out: &mut Vec<u8>) {
    let row_len = width as usize * BPP;
    assert_eq!(rgb8.len(), row_len * height as usize, "rgb8 of {width}×{height} pixels");
    let Some(code) = Code::get().filter(|_| width > 0 && height > 0) else {
        return encode_with_png_crate(width, height, rgb8, out);
    };
    let start = out.len();
    out.extend_from_slice(b"\x89PNG\r\n\x1a\n");
    let at = begin_chunk(out, *b"IHDR");
    out.extend_from_slice(&width.to_be_bytes());
    out.extend_from_slice(&height.to_be_bytes());
    out.extend_from_slice(&[8, 2, 0, 0, 0]); // 8 bits, RGB, deflate, filter method 0, no interlace
    end_chunk(out, at);
    let idat = begin_chunk(out, *b"IDAT");
    let zlib_start = out.len();
    // Worst case: 12-bit literals; reserved once, so the rows' appends
    // never reallocate.
    out.reserve(code.head.len() + (row_len + 1) * height as usize * 3 / 2 + 64);
    out.extend_from_slice(&code.head);
    let mut adler = simd_adler32::Adler32::new();
    let mut filtered = vec![0u8; row_len + 1];
    filtered[0] = FILTER_SUB;
    // A row's worst case (12-bit literals), the flush's 8 spare bytes and
    // the last row's end of block.
    let mut scratch = vec![0u8; (row_len + 1) * 3 / 2 + 32];
    let mut o = Out { buf: &mut scratch, pos: 0, acc: 0, n: 0 };
    o.put(code.head_tail);
    for row in rgb8.chunks_exact(row_len) {
        sub_filter(row, &mut filtered[1..]);
        adler.write(&filtered);
        encode_row(code, &filtered, &mut o);
        out.extend_from_slice(&o.buf[..o.pos]);
        o.pos = 0;
    }
    o.put(code.eob);
    o.flush();
    out.extend_from_slice(&o.buf[..o.pos]);
    if o.n > 0 {
        out.push(o.acc as u8);
    }
    out.extend_from_slice(&adler.finish().to_be_bytes());
    let stored = fdeflate::StoredOnlyCompressor::<()>::compressed_size((row_len + 1) * height as usize);
    if out.len() - zlib_start > stored {
        // Larger than stored blocks: the `png` crate then writes those.
        out.truncate(start);
        return encode_with_png_crate(width, height, rgb8, out);
    }
    end_chunk(out, idat);
    let iend = begin_chunk(out, *b"IEND");
    end_chunk(out, iend);
    // Give back the worst-case reserve: a frame's PNG is kept in its batch
    // (0.3–0.5 MB used of 1.4 MB reserved at 640×480).
    out.shrink_to_fit();
}

/// The Sub filter of one rgb8 row: each byte minus the byte one pixel to its left.
#[inline(always)]
fn sub_filter(row: &[u8], out: &mut [u8]) {
    let n = row.len().min(out.len());
    let (row, out) = (&row[..n], &mut out[..n]);
    out[..BPP.min(n)].copy_from_slice(&row[..BPP.min(n)]);
    for ((o, &x), &left) in out[BPP.min(n)..].iter_mut().zip(&row[BPP.min(n)..]).zip(row) {
        *o = x.wrapping_sub(left);
    }
}

/// The reference: the `png` crate through `image` (`Fast`, Sub).
pub fn encode_with_png_crate(width: u32, height: u32, rgb8: &[u8], out: &mut Vec<u8>) {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    PngEncoder::new_with_quality(&mut *out, CompressionType::Fast, FilterType::Sub)
        .write_image(rgb8, width, height, image::ExtendedColorType::Rgb8)
        .expect("PNG encoding into memory of a consistent buffer");
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_chacha::rand_core::{RngCore, SeedableRng};

    fn both(width: u32, height: u32, rgb8: &[u8]) -> (Vec<u8>, Vec<u8>) {
        let mut ours = Vec::new();
        encode_rgb8_sub(width, height, rgb8, &mut ours);
        let mut theirs = Vec::new();
        encode_with_png_crate(width, height, rgb8, &mut theirs);
        (ours, theirs)
    }

    #[test]
    fn reads_fdeflates_code() {
        let code = Code::get().expect("fdeflate's header has the expected shape");
        // A complete prefix code over the literals (Kraft sum 1 with the
        // lengths and the end of block).
        assert!(code.lit.iter().all(|c| (1..=15).contains(&c.len)));
        assert_eq!(code.lengths.len(), 256);
        assert_eq!(length_symbol(3), (257, 3, 0));
        assert_eq!(length_symbol(10), (264, 10, 0));
        assert_eq!(length_symbol(11), (265, 11, 1));
        assert_eq!(length_symbol(12), (265, 11, 1));
        assert_eq!(length_symbol(227), (284, 227, 5));
        assert_eq!(length_symbol(257), (284, 227, 5));
        assert_eq!(length_symbol(258), (285, 258, 0));
    }

    /// Rows made of runs: zeros and non-zeros of random lengths, so runs
    /// start and end at every offset within the eight-byte chunks, span
    /// chunks and rows, and exceed 258 bytes.
    fn runs(rng: &mut rand_chacha::ChaCha8Rng, len: usize, max_run: u32) -> Vec<u8> {
        let mut v = Vec::with_capacity(len);
        while v.len() < len {
            let n = (rng.next_u32() % max_run + 1) as usize;
            let zero = rng.next_u32().is_multiple_of(2);
            for _ in 0..n.min(len - v.len()) {
                // Sub-filtered zeros come from runs of one colour: repeat a
                // pixel, or write true zeros.
                v.push(if zero { 0 } else { (rng.next_u32() % 7) as u8 * 37 });
            }
        }
        v
    }

    #[test]
    fn the_png_crates_bytes_on_runs_at_every_alignment() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(16);
        for &(w, h) in &[(1u32, 1u32), (2, 3), (3, 5), (5, 7), (11, 4), (64, 9), (333, 6), (640, 12)] {
            for max_run in [3, 9, 40, 700] {
                let img = runs(&mut rng, (w * h * 3) as usize, max_run);
                let (ours, theirs) = both(w, h, &img);
                assert_eq!(ours, theirs, "{w}x{h}, runs up to {max_run}");
            }
        }
    }

    #[test]
    fn the_png_crates_bytes_on_images() {
        // A smooth gradient with flat areas and a black border, as a view
        // with its invalid fill, and all zeros.
        let (w, h) = (640u32, 480u32);
        let mut img = vec![0u8; (w * h * 3) as usize];
        for y in 40..440usize {
            for x in 50..(600 - y / 8) {
                let i = (y * w as usize + x) * 3;
                img[i] = (x / 3) as u8;
                img[i + 1] = if x % 97 < 40 { 200 } else { (y / 2) as u8 };
                img[i + 2] = ((x ^ y) & 31) as u8;
            }
        }
        let (ours, theirs) = both(w, h, &img);
        assert_eq!(ours, theirs, "textured view");
        assert!(ours.len() < img.len() / 2, "compressed: {} bytes", ours.len());
        let zeros = vec![0u8; img.len()];
        let (ours, theirs) = both(w, h, &zeros);
        assert_eq!(ours, theirs, "all zeros");
    }

    #[test]
    fn noise_falls_back_to_stored_blocks_as_the_png_crate_does() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (w, h) = (97u32, 31u32);
        let mut img = vec![0u8; (w * h * 3) as usize];
        rng.fill_bytes(&mut img);
        let (ours, theirs) = both(w, h, &img);
        assert_eq!(ours, theirs);
        // Stored: larger than the pixels.
        assert!(ours.len() > img.len());
    }

    #[test]
    fn decodes_to_the_pixels_and_appends() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (w, h) = (123u32, 45u32);
        let img = runs(&mut rng, (w * h * 3) as usize, 30);
        let mut out = b"prefix".to_vec();
        encode_rgb8_sub(w, h, &img, &mut out);
        assert_eq!(&out[..6], b"prefix");
        let back = image::load_from_memory(&out[6..]).expect("a valid PNG").to_rgb8();
        assert_eq!(back.into_raw(), img);
    }
}
