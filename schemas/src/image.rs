//! Validated views of `foxglove.RawImage` and `foxglove.CompressedImage`.
//!
//! A view is only made from a message whose width, height, step, encoding
//! and data length agree; errors say which field is wrong.

use foxglove::messages::{CompressedImage, RawImage};
use thiserror::Error;

/// Pixel encodings of raw images that the cell produces and consumes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PixelEncoding {
    /// 8-bit R, G, B.
    Rgb8,
    /// 8-bit B, G, R.
    Bgr8,
    /// 8-bit R, G, B, A.
    Rgba8,
    /// 8-bit B, G, R, A.
    Bgra8,
    /// 8-bit gray.
    Mono8,
    /// Depth, little-endian u16 millimetres; 0 = no return (REP 118).
    Depth16UC1,
    /// Depth as librealsense records its Z16 stream: little-endian u16 in
    /// the device's depth units (millimetres unless the recording's `Depth
    /// Units` option or a setting says otherwise); 0 = no return.
    Mono16,
    /// Depth, little-endian f32 metres; NaN and non-finite = no return.
    Depth32FC1,
}

impl PixelEncoding {
    /// Parse the `encoding` field.
    #[must_use]
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "rgb8" => Self::Rgb8,
            "bgr8" => Self::Bgr8,
            "rgba8" => Self::Rgba8,
            "bgra8" => Self::Bgra8,
            "mono8" => Self::Mono8,
            "16UC1" => Self::Depth16UC1,
            "mono16" => Self::Mono16,
            "32FC1" => Self::Depth32FC1,
            _ => return None,
        })
    }
    /// The `encoding` string.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Rgb8 => "rgb8",
            Self::Bgr8 => "bgr8",
            Self::Rgba8 => "rgba8",
            Self::Bgra8 => "bgra8",
            Self::Mono8 => "mono8",
            Self::Depth16UC1 => "16UC1",
            Self::Mono16 => "mono16",
            Self::Depth32FC1 => "32FC1",
        }
    }
    /// Bytes per pixel.
    #[must_use]
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            Self::Mono8 => 1,
            Self::Depth16UC1 | Self::Mono16 => 2,
            Self::Rgb8 | Self::Bgr8 => 3,
            Self::Rgba8 | Self::Bgra8 | Self::Depth32FC1 => 4,
        }
    }
    /// The depth unit, for depth encodings.
    #[must_use]
    pub fn depth_unit(self) -> Option<DepthUnit> {
        match self {
            Self::Depth16UC1 | Self::Mono16 => Some(DepthUnit::Millimetres),
            Self::Depth32FC1 => Some(DepthUnit::Metres),
            _ => None,
        }
    }
    /// True for the color encodings (everything but depth).
    #[must_use]
    pub fn is_color(self) -> bool {
        self.depth_unit().is_none()
    }
}

/// The unit of a depth image, fixed by its encoding (REP 118).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum DepthUnit {
    /// `16UC1`: u16 millimetres.
    #[serde(rename = "mm")]
    Millimetres,
    /// `32FC1`: f32 metres.
    #[serde(rename = "m")]
    Metres,
}

impl DepthUnit {
    /// The name stored in dataset metadata (`mm` or `m`).
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Millimetres => "mm",
            Self::Metres => "m",
        }
    }
}

/// A raw image message that is not what it claims to be.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum ImageError {
    /// `encoding` is not one we know.
    #[error(
        "field `encoding`: unknown encoding `{encoding}` (expected rgb8, bgr8, rgba8, bgra8, mono8, 16UC1, mono16 or 32FC1)"
    )]
    UnknownEncoding {
        /// The encoding string.
        encoding: String,
    },
    /// Zero width or height.
    #[error("field `{field}`: image size {width}x{height} is empty")]
    Empty {
        /// `width` or `height`.
        field: &'static str,
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// `step` shorter than a row.
    #[error("field `step`: {step} bytes is less than width {width} x {bpp} bytes per pixel of {encoding}")]
    StepTooSmall {
        /// Row stride in bytes.
        step: u32,
        /// Width in pixels.
        width: u32,
        /// Bytes per pixel.
        bpp: usize,
        /// Encoding name.
        encoding: &'static str,
    },
    /// `data` length is not `step * height`.
    #[error("field `data`: {len} bytes, expected step {step} x height {height} = {expected}")]
    WrongLength {
        /// Actual length.
        len: usize,
        /// Row stride.
        step: u32,
        /// Height in pixels.
        height: u32,
        /// Expected length.
        expected: usize,
    },
    /// A depth image where a color image was needed, or the reverse.
    #[error("field `encoding`: `{encoding}` is not a {wanted} encoding")]
    WrongKind {
        /// The encoding string.
        encoding: &'static str,
        /// `color` or `depth`.
        wanted: &'static str,
    },
    /// `format` of a compressed image is not one we decode.
    #[error("field `format`: unsupported compressed format `{format}` (expected png or jpeg)")]
    UnknownFormat {
        /// The format string.
        format: String,
    },
}

/// A validated raw image: the borrowed pixels and their layout.
#[derive(Debug, Clone, Copy)]
pub struct RawImageView<'a> {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row stride in bytes.
    pub step: u32,
    /// Pixel encoding.
    pub encoding: PixelEncoding,
    /// `step * height` bytes.
    pub data: &'a [u8],
}

impl<'a> RawImageView<'a> {
    /// Validate a message.
    pub fn new(msg: &'a RawImage) -> Result<Self, ImageError> {
        Self::from_parts(msg.width, msg.height, msg.step, &msg.encoding, &msg.data)
    }

    /// Validate the fields of a raw image.
    pub fn from_parts(width: u32, height: u32, step: u32, encoding: &str, data: &'a [u8]) -> Result<Self, ImageError> {
        let enc = PixelEncoding::parse(encoding)
            .ok_or_else(|| ImageError::UnknownEncoding { encoding: encoding.to_owned() })?;
        if width == 0 || height == 0 {
            let field = if width == 0 { "width" } else { "height" };
            return Err(ImageError::Empty { field, width, height });
        }
        let bpp = enc.bytes_per_pixel();
        if (step as usize) < width as usize * bpp {
            return Err(ImageError::StepTooSmall { step, width, bpp, encoding: enc.as_str() });
        }
        let expected = step as usize * height as usize;
        if data.len() != expected {
            return Err(ImageError::WrongLength { len: data.len(), step, height, expected });
        }
        Ok(Self { width, height, step, encoding: enc, data })
    }

    /// Row `v` without padding (`width * bpp` bytes).
    #[must_use]
    pub fn row(&self, v: u32) -> &'a [u8] {
        let start = v as usize * self.step as usize;
        &self.data[start..start + self.width as usize * self.encoding.bytes_per_pixel()]
    }

    /// Packed rgb8 pixels (`width * height * 3` bytes) of a color image;
    /// mono8 is replicated to the three channels, alpha is dropped.
    ///
    /// # Panics
    /// On a depth encoding: check [`PixelEncoding::is_color`] first, or use
    /// [`RawImageView::require_color`].
    #[must_use]
    pub fn to_rgb8(&self) -> Vec<u8> {
        let (w, h) = (self.width as usize, self.height as usize);
        let mut out = Vec::with_capacity(w * h * 3);
        for v in 0..self.height {
            self.push_rgb8_row(v, &mut out);
        }
        out
    }

    /// [`to_rgb8`](Self::to_rgb8), borrowed where the message already is
    /// packed rgb8 (no row padding): no copy of the pixels.
    ///
    /// # Panics
    /// On a depth encoding, as `to_rgb8`.
    #[must_use]
    pub fn rgb8(&self) -> std::borrow::Cow<'a, [u8]> {
        if self.encoding == PixelEncoding::Rgb8 && self.step == self.width * 3 {
            std::borrow::Cow::Borrowed(self.data)
        } else {
            std::borrow::Cow::Owned(self.to_rgb8())
        }
    }

    /// Append row `v` as packed rgb8 to `out`.
    fn push_rgb8_row(&self, v: u32, out: &mut Vec<u8>) {
        let row = self.row(v);
        match self.encoding {
            PixelEncoding::Rgb8 => out.extend_from_slice(row),
            PixelEncoding::Bgr8 => row.chunks_exact(3).for_each(|p| out.extend_from_slice(&[p[2], p[1], p[0]])),
            PixelEncoding::Rgba8 => row.chunks_exact(4).for_each(|p| out.extend_from_slice(&p[..3])),
            PixelEncoding::Bgra8 => row.chunks_exact(4).for_each(|p| out.extend_from_slice(&[p[2], p[1], p[0]])),
            PixelEncoding::Mono8 => row.iter().for_each(|&g| out.extend_from_slice(&[g, g, g])),
            PixelEncoding::Depth16UC1 | PixelEncoding::Mono16 | PixelEncoding::Depth32FC1 => {
                panic!("to_rgb8 called on a {} image", self.encoding.as_str())
            }
        }
    }

    /// This view, if it is a color image.
    pub fn require_color(self) -> Result<Self, ImageError> {
        if self.encoding.is_color() {
            Ok(self)
        } else {
            Err(ImageError::WrongKind { encoding: self.encoding.as_str(), wanted: "color" })
        }
    }

    /// This view as a depth image.
    pub fn require_depth(self) -> Result<DepthView<'a>, ImageError> {
        let unit = self
            .encoding
            .depth_unit()
            .ok_or(ImageError::WrongKind { encoding: self.encoding.as_str(), wanted: "depth" })?;
        Ok(DepthView { img: self, unit })
    }
}

/// A validated depth image.
#[derive(Debug, Clone, Copy)]
pub struct DepthView<'a> {
    img: RawImageView<'a>,
    /// Unit fixed by the encoding.
    pub unit: DepthUnit,
}

impl<'a> DepthView<'a> {
    /// Width in pixels.
    #[must_use]
    pub fn width(&self) -> u32 {
        self.img.width
    }
    /// Height in pixels.
    #[must_use]
    pub fn height(&self) -> u32 {
        self.img.height
    }
    /// The underlying raw view.
    #[must_use]
    pub fn raw(&self) -> RawImageView<'_> {
        self.img
    }
    /// Depth in metres at integer pixel (u, v), `None` for no return
    /// (0, NaN, non-finite or negative).
    #[must_use]
    pub fn depth_m(&self, u: u32, v: u32) -> Option<f32> {
        let row = self.img.row(v);
        let z = match self.unit {
            DepthUnit::Millimetres => {
                let i = u as usize * 2;
                let mm = u16::from_le_bytes([row[i], row[i + 1]]);
                if mm == 0 {
                    return None;
                }
                f32::from(mm) / 1000.0
            }
            DepthUnit::Metres => {
                let i = u as usize * 4;
                f32::from_le_bytes([row[i], row[i + 1], row[i + 2], row[i + 3]])
            }
        };
        (z.is_finite() && z > 0.0).then_some(z)
    }
    /// The whole image in metres, row-major, NaN for no return.
    #[must_use]
    pub fn to_metres(&self) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.img.width as usize * self.img.height as usize);
        for v in 0..self.img.height {
            for u in 0..self.img.width {
                out.push(self.depth_m(u, v).unwrap_or(f32::NAN));
            }
        }
        out
    }
    /// Packed little-endian samples in the native type (`<u2` or `<f4`),
    /// without row padding: what `depth.npy` stores.
    #[must_use]
    pub fn packed_native(&self) -> Vec<u8> {
        let mut out = Vec::new();
        for v in 0..self.img.height {
            out.extend_from_slice(self.img.row(v));
        }
        out
    }

    /// [`packed_native`](Self::packed_native), borrowed where the message
    /// has no row padding: no copy of the samples.
    #[must_use]
    pub fn packed(&self) -> std::borrow::Cow<'a, [u8]> {
        if self.img.step as usize == self.img.width as usize * self.img.encoding.bytes_per_pixel() {
            std::borrow::Cow::Borrowed(self.img.data)
        } else {
            std::borrow::Cow::Owned(self.packed_native())
        }
    }
}

/// The content hash of a raw colour frame (dataset.md, "Frame hash"):
/// blake3 over `width` (u32 LE), `height` (u32 LE) and the pixels
/// normalised to packed rgb8. The same picture sent as bgr8 or with row
/// padding hashes the same. Depth images (not frames of the dataset, but
/// deduplicated by the recorder too) hash their encoding name and packed
/// native samples after the size.
#[must_use]
pub fn frame_hash_raw(view: &RawImageView<'_>) -> [u8; 32] {
    let mut h = blake3::Hasher::new();
    h.update(&view.width.to_le_bytes());
    h.update(&view.height.to_le_bytes());
    if view.encoding.is_color() {
        // The hash of the packed rgb8 bytes without a copy of the frame:
        // packed rgb8 in one update; anything else converted in bands of
        // rows. (Large updates let blake3 hash many chunks at once with
        // SIMD; row-sized ones would go one block at a time.)
        if view.encoding == PixelEncoding::Rgb8 && view.step == view.width * 3 {
            h.update(view.data);
        } else {
            let band = (256 * 1024 / (view.width as usize * 3)).max(1);
            let mut buf = Vec::with_capacity(band * view.width as usize * 3);
            for v in 0..view.height {
                view.push_rgb8_row(v, &mut buf);
                if buf.len() >= band * view.width as usize * 3 {
                    h.update(&buf);
                    buf.clear();
                }
            }
            h.update(&buf);
        }
    } else {
        h.update(view.encoding.as_str().as_bytes());
        for v in 0..view.height {
            h.update(view.row(v));
        }
    }
    *h.finalize().as_bytes()
}

/// The content hash of a compressed frame: blake3 over the compressed bytes
/// (decoders differ, bytes do not).
#[must_use]
pub fn frame_hash_compressed(data: &[u8]) -> [u8; 32] {
    *blake3::hash(data).as_bytes()
}

/// Compressed image formats we decode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CompressedFormat {
    /// PNG.
    Png,
    /// JPEG.
    Jpeg,
}

impl CompressedFormat {
    /// Parse the `format` field (`png`, `jpeg`, `jpg`, also `image/png`, and
    /// ROS image_transport's `rgb8; jpeg compressed bgr8`; its
    /// `compressedDepth` is not a colour image and is refused).
    pub fn parse(format: &str) -> Result<Self, ImageError> {
        let f = format.trim().to_ascii_lowercase();
        let f = f.strip_prefix("image/").unwrap_or(&f);
        match f {
            "png" => Ok(Self::Png),
            "jpeg" | "jpg" => Ok(Self::Jpeg),
            _ => {
                // image_transport: "<encoding>; <png|jpeg> compressed <encoding>".
                let words: Vec<&str> = f.split([';', ' ']).filter(|w| !w.is_empty()).collect();
                match words.as_slice() {
                    [_, "png", "compressed", ..] => Ok(Self::Png),
                    [_, "jpeg", "compressed", ..] => Ok(Self::Jpeg),
                    _ => Err(ImageError::UnknownFormat { format: format.to_owned() }),
                }
            }
        }
    }
    /// File extension used in shards (`png` or `jpg`).
    #[must_use]
    pub fn extension(self) -> &'static str {
        match self {
            Self::Png => "png",
            Self::Jpeg => "jpg",
        }
    }
}

/// Validate the format of a compressed image message.
pub fn compressed_format(msg: &CompressedImage) -> Result<CompressedFormat, ImageError> {
    CompressedFormat::parse(&msg.format)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(w: u32, h: u32, step: u32, enc: &str, len: usize) -> RawImage {
        RawImage { width: w, height: h, step, encoding: enc.into(), data: vec![0u8; len].into(), ..Default::default() }
    }

    #[test]
    fn step_and_length_are_checked() {
        assert!(RawImageView::new(&raw(4, 2, 12, "rgb8", 24)).is_ok());
        assert!(RawImageView::new(&raw(4, 2, 16, "rgb8", 32)).is_ok()); // padded rows
        assert_eq!(
            RawImageView::new(&raw(4, 2, 11, "rgb8", 22)).unwrap_err(),
            ImageError::StepTooSmall { step: 11, width: 4, bpp: 3, encoding: "rgb8" }
        );
        assert_eq!(
            RawImageView::new(&raw(4, 2, 12, "rgb8", 23)).unwrap_err(),
            ImageError::WrongLength { len: 23, step: 12, height: 2, expected: 24 }
        );
        assert!(matches!(RawImageView::new(&raw(4, 2, 8, "16UC1", 15)), Err(ImageError::WrongLength { .. })));
        assert!(matches!(RawImageView::new(&raw(0, 2, 8, "16UC1", 0)), Err(ImageError::Empty { field: "width", .. })));
        let e = RawImageView::new(&raw(4, 2, 8, "yuv9", 16)).unwrap_err();
        assert!(e.to_string().contains("field `encoding`"), "{e}");
        assert!(RawImageView::new(&raw(4, 2, 12, "rgb8", 24)).unwrap().require_depth().is_err());
    }

    #[test]
    fn color_conversions() {
        let bgra = RawImage {
            width: 2,
            height: 1,
            step: 8,
            encoding: "bgra8".into(),
            data: vec![1, 2, 3, 9, 4, 5, 6, 9].into(),
            ..Default::default()
        };
        assert_eq!(RawImageView::new(&bgra).unwrap().to_rgb8(), vec![3, 2, 1, 6, 5, 4]);
        let padded = RawImage {
            width: 1,
            height: 2,
            step: 4,
            encoding: "bgr8".into(),
            data: vec![1, 2, 3, 0, 4, 5, 6, 0].into(),
            ..Default::default()
        };
        assert_eq!(RawImageView::new(&padded).unwrap().to_rgb8(), vec![3, 2, 1, 6, 5, 4]);
        let mono = RawImage {
            width: 2,
            height: 1,
            step: 2,
            encoding: "mono8".into(),
            data: vec![7, 8].into(),
            ..Default::default()
        };
        assert_eq!(RawImageView::new(&mono).unwrap().to_rgb8(), vec![7, 7, 7, 8, 8, 8]);
    }

    #[test]
    fn depth_units() {
        // 1234 mm little-endian, then 0 = no return.
        let mm = RawImage {
            width: 2,
            height: 1,
            step: 4,
            encoding: "16UC1".into(),
            data: vec![0xd2, 0x04, 0, 0].into(),
            ..Default::default()
        };
        let d = RawImageView::new(&mm).unwrap().require_depth().unwrap();
        assert_eq!(d.unit, DepthUnit::Millimetres);
        assert_eq!(d.depth_m(0, 0), Some(1.234));
        assert_eq!(d.depth_m(1, 0), None);
        let mut bytes = 1.234f32.to_le_bytes().to_vec();
        bytes.extend_from_slice(&f32::NAN.to_le_bytes());
        let m = RawImage {
            width: 2,
            height: 1,
            step: 8,
            encoding: "32FC1".into(),
            data: bytes.into(),
            ..Default::default()
        };
        let d = RawImageView::new(&m).unwrap().require_depth().unwrap();
        assert_eq!(d.unit, DepthUnit::Metres);
        assert_eq!(d.depth_m(0, 0), Some(1.234));
        assert_eq!(d.depth_m(1, 0), None);
    }

    #[test]
    fn frame_hash_ignores_layout_but_not_pixels() {
        let rgb = RawImage {
            width: 1,
            height: 2,
            step: 3,
            encoding: "rgb8".into(),
            data: vec![1, 2, 3, 4, 5, 6].into(),
            ..Default::default()
        };
        let bgr_padded = RawImage {
            width: 1,
            height: 2,
            step: 4,
            encoding: "bgr8".into(),
            data: vec![3, 2, 1, 9, 6, 5, 4, 9].into(),
            ..Default::default()
        };
        let a = frame_hash_raw(&RawImageView::new(&rgb).unwrap());
        assert_eq!(a, frame_hash_raw(&RawImageView::new(&bgr_padded).unwrap()));
        let mut other = rgb.clone();
        other.data = vec![1, 2, 3, 4, 5, 7].into();
        assert_ne!(a, frame_hash_raw(&RawImageView::new(&other).unwrap()));
        // Same bytes, other shape: different frame.
        let mut wide = rgb.clone();
        (wide.width, wide.height, wide.step) = (2, 1, 6);
        assert_ne!(a, frame_hash_raw(&RawImageView::new(&wide).unwrap()));
    }

    #[test]
    fn frame_hash_of_large_frames_is_the_hash_of_their_packed_rgb8() {
        // Frames spanning several conversion bands, in every colour layout.
        let (w, h) = (300u32, 1000u32);
        for (enc, bpp, pad) in [("rgb8", 3, 0), ("rgb8", 3, 5), ("bgr8", 3, 0), ("rgba8", 4, 2), ("mono8", 1, 3)] {
            let step = w * bpp + pad;
            let data: Vec<u8> = (0..step * h).map(|i| (i.wrapping_mul(2_654_435_761) >> 13).to_le_bytes()[0]).collect();
            let img =
                RawImage { width: w, height: h, step, encoding: enc.into(), data: data.into(), ..Default::default() };
            let v = RawImageView::new(&img).unwrap();
            let mut want = blake3::Hasher::new();
            want.update(&w.to_le_bytes());
            want.update(&h.to_le_bytes());
            want.update(&v.to_rgb8());
            assert_eq!(frame_hash_raw(&v), *want.finalize().as_bytes(), "{enc} padded by {pad}");
            assert_eq!(*v.rgb8(), v.to_rgb8()[..], "{enc} padded by {pad}");
        }
    }

    #[test]
    fn compressed_formats() {
        assert_eq!(CompressedFormat::parse("jpeg").unwrap(), CompressedFormat::Jpeg);
        assert_eq!(CompressedFormat::parse("image/png").unwrap(), CompressedFormat::Png);
        assert!(CompressedFormat::parse("h264").is_err());
        assert_eq!(CompressedFormat::parse("rgb8; jpeg compressed bgr8").unwrap(), CompressedFormat::Jpeg);
        assert_eq!(CompressedFormat::parse("bgr8; png compressed bgr8").unwrap(), CompressedFormat::Png);
        assert!(CompressedFormat::parse("16UC1; compressedDepth png").is_err());
    }
}
