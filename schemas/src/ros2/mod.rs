//! ROS 2 messages as rosbag2 and the ROS 2 middlewares carry them: CDR
//! (`shared/design/ros2.md`), decoded into the Foxglove message types the
//! rest of the project already validates, so a ROS 2 image and a Foxglove
//! image take the same path after this module.
//!
//! A CDR buffer starts with a 4-byte encapsulation header (`00 01 00 00`
//! for little-endian XCDR1); alignment is counted from the end of that
//! header. Plain XCDR1 in either byte order is decoded; parameter lists and
//! every XCDR2 variant are refused with the encapsulation id. Every length is checked against the
//! buffer before anything is allocated, and errors name the field and the
//! byte offset in the payload.

pub mod msgdef;
pub mod rmw;

use crate::msg::{CameraCalibration, CompressedImage, FrameTransform, FrameTransforms, Quaternion, RawImage, Vector3};
use prost::bytes::Bytes;
use thiserror::Error;

/// MCAP message encoding of ROS 2 channels.
pub const MCAP_CDR: &str = "cdr";
/// MCAP schema encoding of ROS 2 message definitions.
pub const SCHEMA_ROS2MSG: &str = "ros2msg";
/// MCAP header profile of rosbag2 files.
pub const PROFILE_ROS2: &str = "ros2";

/// The ROS 2 message types the project decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Ros2Type {
    /// `sensor_msgs/msg/Image`.
    Image,
    /// `sensor_msgs/msg/CompressedImage`.
    CompressedImage,
    /// `sensor_msgs/msg/CameraInfo`.
    CameraInfo,
    /// `tf2_msgs/msg/TFMessage`.
    TfMessage,
    /// `geometry_msgs/msg/Transform` (librealsense's `…/tf/0` extrinsics,
    /// once `rosbags-convert` has made a rosbag2 bag of its recording).
    Transform,
    /// `std_msgs/msg/Float32` (librealsense's option values, converted likewise).
    Float32,
}

impl Ros2Type {
    /// Every type, in a fixed order.
    pub const ALL: [Self; 6] =
        [Self::Image, Self::CompressedImage, Self::CameraInfo, Self::TfMessage, Self::Transform, Self::Float32];

    /// The type name as rosbag2 writes it in the schema (`sensor_msgs/msg/Image`).
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Image => "sensor_msgs/msg/Image",
            Self::CompressedImage => "sensor_msgs/msg/CompressedImage",
            Self::CameraInfo => "sensor_msgs/msg/CameraInfo",
            Self::TfMessage => "tf2_msgs/msg/TFMessage",
            Self::Transform => "geometry_msgs/msg/Transform",
            Self::Float32 => "std_msgs/msg/Float32",
        }
    }

    /// The type of a schema name (`pkg/msg/Type`, also the short `pkg/Type`).
    #[must_use]
    pub fn from_name(name: &str) -> Option<Self> {
        let full = match name.split('/').collect::<Vec<_>>().as_slice() {
            [pkg, ty] => format!("{pkg}/msg/{ty}"),
            _ => name.to_owned(),
        };
        Self::ALL.into_iter().find(|t| t.name() == full)
    }
}

/// A CDR payload that cannot be decoded.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum CdrError {
    /// Shorter than the encapsulation header.
    #[error("CDR payload of {len} bytes is shorter than its 4-byte encapsulation header")]
    NoHeader {
        /// Payload length.
        len: usize,
    },
    /// An encapsulation we do not decode.
    #[error("CDR encapsulation header {header:02x?} ({what}) is not decoded (expected plain XCDR1: 00 01 little-endian or 00 00 big-endian, what ROS 2 middlewares and rosbag2 write)")]
    Encapsulation {
        /// The first two bytes.
        header: [u8; 2],
        /// What they mean.
        what: &'static str,
    },
    /// A field runs past the end of the buffer.
    #[error("field `{field}`: {need} bytes needed at offset {offset}, but the payload ends at {len} (truncated, or not a {ty})")]
    Truncated {
        /// The message type.
        ty: &'static str,
        /// The field.
        field: &'static str,
        /// Byte offset in the payload.
        offset: usize,
        /// Bytes needed.
        need: usize,
        /// Payload length.
        len: usize,
    },
    /// A string that is not NUL-terminated UTF-8.
    #[error("field `{field}`: the string at offset {offset} is not NUL-terminated UTF-8")]
    BadString {
        /// The field.
        field: &'static str,
        /// Byte offset in the payload.
        offset: usize,
    },
    /// A decoded value that is impossible.
    #[error("field `{field}`: {reason}")]
    Invalid {
        /// The field.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// Bytes left over after the message (a different type).
    #[error("{extra} bytes left after the end of the {ty} at offset {offset} (is the channel's type right?)")]
    Trailing {
        /// The message type.
        ty: &'static str,
        /// Where the message ended.
        offset: usize,
        /// Bytes left.
        extra: usize,
    },
}

/// A cursor over one payload: CDR (alignment counted from the end of the
/// encapsulation header), or ROS 1's serialization (little-endian, no
/// alignment, strings without a NUL, a `seq` before each header's stamp),
/// which [`crate::ros1`] decodes through the same message layouts.
pub(crate) struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    origin: usize,
    big_endian: bool,
    max_align: usize,
    ros1: bool,
    ty: &'static str,
}

impl<'a> Reader<'a> {
    fn new(buf: &'a [u8], ty: Ros2Type) -> Result<Self, CdrError> {
        if buf.len() < 4 {
            return Err(CdrError::NoHeader { len: buf.len() });
        }
        let header = [buf[0], buf[1]];
        let (big_endian, max_align) = match header {
            [0, 0] => (true, 8),
            [0, 1] => (false, 8),
            // XCDR2 puts DHEADERs before sequences of structs (and before
            // appendable structs): refused rather than mis-read. Neither
            // rmw_zenoh nor rosbag2 writes it.
            [0, 6 | 7] => return Err(CdrError::Encapsulation { header, what: "XCDR2" }),
            [0, 2 | 3] => return Err(CdrError::Encapsulation { header, what: "parameter-list CDR" }),
            [0, 8 | 9] => return Err(CdrError::Encapsulation { header, what: "delimited XCDR2" }),
            [0, 10 | 11] => return Err(CdrError::Encapsulation { header, what: "parameter-list XCDR2" }),
            _ => return Err(CdrError::Encapsulation { header, what: "unknown" }),
        };
        Ok(Self { buf, pos: 4, origin: 4, big_endian, max_align, ros1: false, ty: ty.name() })
    }

    /// A ROS 1 payload of type `ty` (its ROS 1 name).
    pub(crate) fn ros1(buf: &'a [u8], ty: &'static str) -> Self {
        Self { buf, pos: 0, origin: 0, big_endian: false, max_align: 1, ros1: true, ty }
    }

    fn truncated(&self, field: &'static str, need: usize) -> CdrError {
        CdrError::Truncated { ty: self.ty, field, offset: self.pos, need, len: self.buf.len() }
    }

    fn align(&mut self, n: usize, field: &'static str) -> Result<(), CdrError> {
        let a = n.min(self.max_align);
        let pad = (a - (self.pos - self.origin) % a) % a;
        if self.pos + pad > self.buf.len() {
            return Err(self.truncated(field, pad));
        }
        self.pos += pad;
        Ok(())
    }

    fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], CdrError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len()).ok_or_else(|| self.truncated(field, n))?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn fixed<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], CdrError> {
        self.align(N, field)?;
        let mut b: [u8; N] = self.take(N, field)?.try_into().expect("N bytes");
        if self.big_endian {
            b.reverse();
        }
        Ok(b)
    }

    fn u8(&mut self, field: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(1, field)?[0])
    }
    pub(crate) fn f32(&mut self, field: &'static str) -> Result<f32, CdrError> {
        Ok(f32::from_le_bytes(self.fixed(field)?))
    }
    fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(self.fixed(field)?))
    }
    fn i32(&mut self, field: &'static str) -> Result<i32, CdrError> {
        Ok(i32::from_le_bytes(self.fixed(field)?))
    }
    fn f64(&mut self, field: &'static str) -> Result<f64, CdrError> {
        Ok(f64::from_le_bytes(self.fixed(field)?))
    }

    fn string(&mut self, field: &'static str) -> Result<String, CdrError> {
        let len = self.u32(field)? as usize;
        let at = self.pos;
        if len == 0 {
            return Ok(String::new());
        }
        let b = self.take(len, field)?;
        if self.ros1 {
            return std::str::from_utf8(b).map(str::to_owned).map_err(|_| CdrError::BadString { field, offset: at });
        }
        match b.split_last() {
            Some((0, s)) => {
                std::str::from_utf8(s).map(str::to_owned).map_err(|_| CdrError::BadString { field, offset: at })
            }
            _ => Err(CdrError::BadString { field, offset: at }),
        }
    }

    /// A sequence's element count, checked against what is left (each
    /// element takes at least `elem_size` bytes; primitive elements align to
    /// `align`).
    fn seq_len(&mut self, field: &'static str, elem_size: usize, align: usize) -> Result<usize, CdrError> {
        let n = self.u32(field)? as usize;
        if align > 1 && n > 0 {
            self.align(align, field)?;
        }
        let bytes = n.saturating_mul(elem_size);
        if bytes > self.buf.len() - self.pos {
            return Err(self.truncated(field, bytes));
        }
        Ok(n)
    }

    fn bytes(&mut self, field: &'static str) -> Result<&'a [u8], CdrError> {
        let n = self.seq_len(field, 1, 1)?;
        self.take(n, field)
    }

    fn f64s(&mut self, n: usize, field: &'static str) -> Result<Vec<f64>, CdrError> {
        (0..n).map(|_| self.f64(field)).collect()
    }

    fn stamp(&mut self) -> Result<crate::msg::Timestamp, CdrError> {
        // ROS 1's `time` is unsigned; ROS 2's `builtin_interfaces/Time` signed.
        let sec = if self.ros1 {
            self.u32("header.stamp.sec")?
        } else {
            let sec = self.i32("header.stamp.sec")?;
            u32::try_from(sec).map_err(|_| CdrError::Invalid {
                field: "header.stamp.sec",
                reason: format!("negative time {sec} s"),
            })?
        };
        let nsec = self.u32("header.stamp.nanosec")?;
        if nsec >= 1_000_000_000 {
            return Err(CdrError::Invalid {
                field: "header.stamp.nanosec",
                reason: format!("{nsec} ns is not below one second"),
            });
        }
        Ok(crate::msg::Timestamp::new(sec, nsec))
    }

    fn header(&mut self) -> Result<(crate::msg::Timestamp, String), CdrError> {
        if self.ros1 {
            let _seq = self.u32("header.seq")?;
        }
        let t = self.stamp()?;
        let frame_id = self.string("header.frame_id")?;
        Ok((t, frame_id))
    }

    /// A `geometry_msgs/Transform`: translation, then rotation (x, y, z, w).
    pub(crate) fn transform(&mut self) -> Result<(Vector3, Quaternion), CdrError> {
        let t = self.f64s(3, "transform.translation")?;
        let q = self.f64s(4, "transform.rotation")?;
        Ok((Vector3 { x: t[0], y: t[1], z: t[2] }, Quaternion { x: q[0], y: q[1], z: q[2], w: q[3] }))
    }

    /// The end: at most 3 bytes of padding may follow (none in ROS 1).
    pub(crate) fn finish(&self) -> Result<(), CdrError> {
        let extra = self.buf.len() - self.pos;
        if extra > if self.ros1 { 0 } else { 3 } {
            return Err(CdrError::Trailing { ty: self.ty, offset: self.pos, extra });
        }
        Ok(())
    }
}

/// Byte-swap the samples of big-endian pixel data of `bytes_per_sample`
/// (ROS's `is_bigendian` describes the pixel data, not the CDR buffer).
fn swap_samples(data: &[u8], bytes_per_sample: usize) -> Vec<u8> {
    let mut out = data.to_vec();
    if bytes_per_sample > 1 {
        for s in out.chunks_exact_mut(bytes_per_sample) {
            s.reverse();
        }
    }
    out
}

/// Decode a `sensor_msgs/msg/Image` into a `foxglove.RawImage` (the pixel
/// bytes are copied once; big-endian 16- and 32-bit samples become
/// little-endian). Width, height, step and length are validated later by
/// [`crate::image::RawImageView`], as for any raw image.
pub fn decode_image(buf: &[u8]) -> Result<RawImage, CdrError> {
    image_with(buf, |data| data.to_vec().into())
}

/// [`decode_image`] of a shared buffer: little-endian pixels are a slice of
/// `buf`, not a copy.
pub fn decode_image_shared(buf: &Bytes) -> Result<RawImage, CdrError> {
    image_with(buf, |data| buf.slice_ref(data))
}

fn image_with(buf: &[u8], pixels: impl FnOnce(&[u8]) -> Bytes) -> Result<RawImage, CdrError> {
    image_from(Reader::new(buf, Ros2Type::Image)?, pixels)
}

/// The `sensor_msgs/Image` layout, from either serialization.
pub(crate) fn image_from(mut r: Reader<'_>, pixels: impl FnOnce(&[u8]) -> Bytes) -> Result<RawImage, CdrError> {
    let (timestamp, frame_id) = r.header()?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let encoding = r.string("encoding")?;
    let is_bigendian = r.u8("is_bigendian")?;
    let step = r.u32("step")?;
    let data = r.bytes("data")?;
    r.finish()?;
    let sample = match encoding.as_str() {
        "16UC1" | "mono16" => 2,
        "32FC1" => 4,
        _ => 1,
    };
    let data = if is_bigendian != 0 && sample > 1 { swap_samples(data, sample).into() } else { pixels(data) };
    Ok(RawImage { timestamp: Some(timestamp), frame_id, width, height, encoding, step, data })
}

/// Decode a `sensor_msgs/msg/CompressedImage` into a `foxglove.CompressedImage`.
pub fn decode_compressed_image(buf: &[u8]) -> Result<CompressedImage, CdrError> {
    compressed_with(buf, |data| data.to_vec().into())
}

/// [`decode_compressed_image`] of a shared buffer: the compressed bytes
/// are a slice of `buf`, not a copy.
pub fn decode_compressed_image_shared(buf: &Bytes) -> Result<CompressedImage, CdrError> {
    compressed_with(buf, |data| buf.slice_ref(data))
}

fn compressed_with(buf: &[u8], bytes: impl FnOnce(&[u8]) -> Bytes) -> Result<CompressedImage, CdrError> {
    compressed_from(Reader::new(buf, Ros2Type::CompressedImage)?, bytes)
}

/// The `sensor_msgs/CompressedImage` layout, from either serialization.
pub(crate) fn compressed_from(
    mut r: Reader<'_>,
    bytes: impl FnOnce(&[u8]) -> Bytes,
) -> Result<CompressedImage, CdrError> {
    let (timestamp, frame_id) = r.header()?;
    let format = r.string("format")?;
    let data = bytes(r.bytes("data")?);
    r.finish()?;
    Ok(CompressedImage { timestamp: Some(timestamp), frame_id, format, data })
}

/// Decode a `sensor_msgs/msg/CameraInfo` into a `foxglove.CameraCalibration`
/// (`d`, `k`, `r`, `p` and the model name). Binning or a region of
/// interest other than the full image is refused: `k` would not describe
/// the image.
pub fn decode_camera_info(buf: &[u8]) -> Result<CameraCalibration, CdrError> {
    camera_info_from(Reader::new(buf, Ros2Type::CameraInfo)?)
}

/// The `sensor_msgs/CameraInfo` layout, from either serialization.
pub(crate) fn camera_info_from(mut r: Reader<'_>) -> Result<CameraCalibration, CdrError> {
    let (timestamp, frame_id) = r.header()?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let distortion_model = r.string("distortion_model")?;
    let nd = r.seq_len("d", 8, 8)?;
    let d = r.f64s(nd, "d")?;
    let k = r.f64s(9, "k")?;
    let rect = r.f64s(9, "r")?;
    let p = r.f64s(12, "p")?;
    let binning = [r.u32("binning_x")?, r.u32("binning_y")?];
    let roi = [r.u32("roi.x_offset")?, r.u32("roi.y_offset")?, r.u32("roi.height")?, r.u32("roi.width")?];
    let _do_rectify = r.u8("roi.do_rectify")?;
    r.finish()?;
    if binning.iter().any(|&b| b > 1) {
        return Err(CdrError::Invalid {
            field: "binning_x/binning_y",
            reason: format!("binning {}x{} is not supported (K describes the unbinned sensor)", binning[0], binning[1]),
        });
    }
    let full_roi = roi == [0, 0, 0, 0] || roi == [0, 0, height, width];
    if !full_roi {
        return Err(CdrError::Invalid {
            field: "roi",
            reason: format!(
                "a region of interest {}x{} at ({}, {}) is not supported (K describes the full image)",
                roi[3], roi[2], roi[0], roi[1]
            ),
        });
    }
    Ok(CameraCalibration { timestamp: Some(timestamp), frame_id, width, height, distortion_model, d, k, r: rect, p })
}

/// Decode a `tf2_msgs/msg/TFMessage` into `foxglove.FrameTransforms`
/// (`header.frame_id` is the parent, `child_frame_id` the child: the pose
/// of the child in the parent, as in Foxglove).
pub fn decode_tf(buf: &[u8]) -> Result<FrameTransforms, CdrError> {
    tf_from(Reader::new(buf, Ros2Type::TfMessage)?)
}

/// The `tf2_msgs/TFMessage` layout, from either serialization.
pub(crate) fn tf_from(mut r: Reader<'_>) -> Result<FrameTransforms, CdrError> {
    // Each TransformStamped is at least 4 + 4 + 4 + 4 + 56 bytes.
    let n = r.seq_len("transforms", 72, 1)?;
    let mut transforms = Vec::with_capacity(n);
    for _ in 0..n {
        let (timestamp, parent_frame_id) = r.header()?;
        let child_frame_id = r.string("transforms[].child_frame_id")?;
        let (translation, rotation) = r.transform()?;
        transforms.push(FrameTransform {
            timestamp: Some(timestamp),
            parent_frame_id,
            child_frame_id,
            translation: Some(translation),
            rotation: Some(rotation),
        });
    }
    r.finish()?;
    Ok(FrameTransforms { transforms })
}

/// Decode a bare `geometry_msgs/msg/Transform` as the pose it states (the
/// rotation normalised; a zero quaternion is an error).
pub fn decode_transform(buf: &[u8]) -> Result<crate::geom::Pose, CdrError> {
    transform_from(Reader::new(buf, Ros2Type::Transform)?)
}

/// The `geometry_msgs/Transform` layout as a pose, from either serialization.
pub(crate) fn transform_from(mut r: Reader<'_>) -> Result<crate::geom::Pose, CdrError> {
    let (t, q) = r.transform()?;
    r.finish()?;
    let n = (q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z).sqrt();
    if !(n.is_finite() && n > 1e-9 && [t.x, t.y, t.z].iter().all(|v| v.is_finite())) {
        return Err(CdrError::Invalid {
            field: "rotation",
            reason: format!(
                "({}, {}, {}, {}) with translation ({}, {}, {}) is not a rigid transform",
                q.x, q.y, q.z, q.w, t.x, t.y, t.z
            ),
        });
    }
    Ok(crate::geom::Pose {
        rotation: crate::geom::Quat { w: q.w / n, x: q.x / n, y: q.y / n, z: q.z / n },
        translation: [t.x, t.y, t.z],
    })
}

/// Decode a `std_msgs/msg/Float32`.
pub fn decode_float32(buf: &[u8]) -> Result<f32, CdrError> {
    float32_from(Reader::new(buf, Ros2Type::Float32)?)
}

/// The `std_msgs/Float32` layout, from either serialization.
pub(crate) fn float32_from(mut r: Reader<'_>) -> Result<f32, CdrError> {
    let v = r.f32("data")?;
    r.finish()?;
    Ok(v)
}

/// A little-endian XCDR1 writer (header `00 01 00 00`), for publishers and
/// test fixtures.
#[derive(Debug, Default)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    /// A buffer holding the encapsulation header.
    #[must_use]
    pub fn new() -> Self {
        Self { buf: vec![0, 1, 0, 0] }
    }
    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }
    /// A u8.
    pub fn u8(&mut self, v: u8) -> &mut Self {
        self.buf.push(v);
        self
    }
    /// A u32.
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// An i32.
    pub fn i32(&mut self, v: i32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// An f64.
    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// A string (length with the NUL, bytes, NUL).
    pub fn string(&mut self, s: &str) -> &mut Self {
        self.u32(u32::try_from(s.len() + 1).expect("string under 4 GiB"));
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        self
    }
    /// A `uint8[]`.
    pub fn bytes(&mut self, b: &[u8]) -> &mut Self {
        self.u32(u32::try_from(b.len()).expect("sequence under 4 GiB"));
        self.buf.extend_from_slice(b);
        self
    }
    /// A `std_msgs/Header`.
    pub fn header(&mut self, stamp_ns: u64, frame_id: &str) -> &mut Self {
        let sec = i32::try_from(stamp_ns / 1_000_000_000).unwrap_or(i32::MAX);
        self.i32(sec).u32((stamp_ns % 1_000_000_000) as u32).string(frame_id)
    }
    /// The payload.
    #[must_use]
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

fn ts_ns(t: Option<&crate::msg::Timestamp>) -> u64 {
    t.map_or(0, crate::msg::Timestamp::total_nanos)
}

/// Encode a `foxglove.RawImage` as a `sensor_msgs/msg/Image`.
#[must_use]
pub fn encode_image(m: &RawImage) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.header(ts_ns(m.timestamp.as_ref()), &m.frame_id).u32(m.height).u32(m.width).string(&m.encoding);
    w.u8(0).u32(m.step).bytes(&m.data);
    w.finish()
}

/// Encode a `foxglove.CompressedImage` as a `sensor_msgs/msg/CompressedImage`.
#[must_use]
pub fn encode_compressed_image(m: &CompressedImage) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.header(ts_ns(m.timestamp.as_ref()), &m.frame_id).string(&m.format).bytes(&m.data);
    w.finish()
}

/// Encode a `foxglove.CameraCalibration` as a `sensor_msgs/msg/CameraInfo`
/// (no binning, full-image region of interest).
#[must_use]
pub fn encode_camera_info(m: &CameraCalibration) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.header(ts_ns(m.timestamp.as_ref()), &m.frame_id).u32(m.height).u32(m.width).string(&m.distortion_model);
    w.u32(u32::try_from(m.d.len()).expect("few coefficients"));
    for &x in m.d.iter().chain(&m.k).chain(&m.r).chain(&m.p) {
        w.f64(x);
    }
    w.u32(0).u32(0).u32(0).u32(0).u32(0).u32(0).u8(0);
    w.finish()
}

/// Encode `foxglove.FrameTransforms` as a `tf2_msgs/msg/TFMessage`.
#[must_use]
pub fn encode_tf(m: &FrameTransforms) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.u32(u32::try_from(m.transforms.len()).expect("few transforms"));
    for t in &m.transforms {
        w.header(ts_ns(t.timestamp.as_ref()), &t.parent_frame_id).string(&t.child_frame_id);
        let v = t.translation.unwrap_or_default();
        let q = t.rotation.unwrap_or_default();
        for x in [v.x, v.y, v.z, q.x, q.y, q.z, q.w] {
            w.f64(x);
        }
    }
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect()
    }

    // Golden payloads serialized by the Python `rosbags` package (0.11.9,
    // ROS2_JAZZY type store), independently of this module.
    const IMAGE_LE: &str =
        "0001000000f1536515cd5b070400000063616d0001000000020000000500000072676238000000000600000006000000010203040506";
    const IMAGE_BE: &str =
        "000000006553f100075bcd150000000463616d0000000001000000020000000572676238000000000000000600000006010203040506";
    const COMPRESSED: &str = "000100000100000002000000020000006600000004000000706e67000400000089504e47";
    const CAMERA_INFO: &str = "0001000005000000060000000200000063000000e0010000800200000a000000706c756d625f626f6200000005000000000000009a9999999999b93f9a9999999999c9bffca9f1d24d62503ffca9f1d24d62603fb81e85eb51b89e3f0000000000407f400000000000000000000000000000744000000000000000000000000000507f400000000000006e4000000000000000000000000000000000000000000000f03f000000000000f03f000000000000000000000000000000000000000000000000000000000000f03f000000000000000000000000000000000000000000000000000000000000f03f0000000000407f4000000000000000000000000000007440000000000000000000000000000000000000000000507f400000000000006e40000000000000000000000000000000000000000000000000000000000000f03f000000000000000000000000000000000000000000000000000000000000000000";
    const TF: &str = "0001000001000000070000000800000006000000776f726c6400000005000000626173650000000000000000000000000000f03f00000000000000400000000000000840000000000000000000000000000000000000000000000000000000000000f03f";

    #[test]
    fn decodes_rosbags_payloads_in_both_byte_orders() {
        for g in [IMAGE_LE, IMAGE_BE] {
            let m = decode_image(&hex(g)).unwrap();
            assert_eq!((m.width, m.height, m.step, m.encoding.as_str(), m.frame_id.as_str()), (2, 1, 6, "rgb8", "cam"));
            assert_eq!(m.timestamp.unwrap().total_nanos(), 1_700_000_000_123_456_789);
            assert_eq!(&m.data[..], &[1, 2, 3, 4, 5, 6]);
        }
        let c = decode_compressed_image(&hex(COMPRESSED)).unwrap();
        assert_eq!((c.format.as_str(), &c.data[..]), ("png", &[137u8, 80, 78, 71][..]));
        let t = decode_tf(&hex(TF)).unwrap();
        assert_eq!(t.transforms.len(), 1);
        let x = &t.transforms[0];
        assert_eq!((x.parent_frame_id.as_str(), x.child_frame_id.as_str()), ("world", "base"));
        assert_eq!(x.translation.as_ref().unwrap().z, 3.0);
        assert_eq!(x.rotation.as_ref().unwrap().w, 1.0);
    }

    #[test]
    fn our_encoding_is_the_rosbags_encoding() {
        let m = decode_image(&hex(IMAGE_LE)).unwrap();
        assert_eq!(encode_image(&m), hex(IMAGE_LE));
        assert_eq!(encode_compressed_image(&decode_compressed_image(&hex(COMPRESSED)).unwrap()), hex(COMPRESSED));
        assert_eq!(encode_tf(&decode_tf(&hex(TF)).unwrap()), hex(TF));
        let k = crate::calib::Intrinsics::new(640, 480, 500.0, 501.0, 320.0, 240.0)
            .with_distortion(crate::calib::Distortion::PlumbBob([0.1, -0.2, 0.001, 0.002, 0.03]));
        let c = k.to_calibration("c", 5_000_000_006);
        assert_eq!(encode_camera_info(&c), hex(CAMERA_INFO));
        let back = decode_camera_info(&hex(CAMERA_INFO)).unwrap();
        assert_eq!(back, c);
        assert_eq!(crate::calib::Intrinsics::from_calibration(&back).unwrap(), k);
    }

    #[test]
    fn bad_payloads_name_the_field_and_offset() {
        let good = hex(IMAGE_LE);
        let e = decode_image(&good[..good.len() - 2]).unwrap_err();
        assert!(matches!(e, CdrError::Truncated { field: "data", .. }), "{e}");
        let e = decode_image(&good[..20]).unwrap_err();
        assert!(e.to_string().contains("field `"), "{e}");
        let mut pl = good.clone();
        pl[1] = 3;
        assert!(matches!(decode_image(&pl), Err(CdrError::Encapsulation { .. })));
        pl[1] = 7;
        assert!(matches!(decode_image(&pl), Err(CdrError::Encapsulation { what: "XCDR2", .. })));
        assert!(matches!(decode_image(&good[..3]), Err(CdrError::NoHeader { len: 3 })));
        // A lying sequence length allocates nothing and says so.
        let mut lie = good.clone();
        let at = good.len() - 10;
        lie[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        let e = decode_image(&lie).unwrap_err();
        assert!(matches!(e, CdrError::Truncated { field: "data", need, .. } if need == u32::MAX as usize), "{e}");
        // A TF message is not an image.
        assert!(decode_image(&hex(TF)).is_err());
        // Every prefix of every golden payload is an error, never a panic.
        for g in [IMAGE_LE, IMAGE_BE, COMPRESSED, CAMERA_INFO, TF] {
            let b = hex(g);
            for n in 0..b.len() - 1 {
                let _ = (decode_image(&b[..n]), decode_tf(&b[..n]), decode_compressed_image(&b[..n]));
                let _ = decode_camera_info(&b[..n]);
            }
        }
    }

    #[test]
    fn big_endian_depth_samples_become_little_endian() {
        let mut w = CdrWriter::new();
        w.header(1, "d").u32(1).u32(2).string("16UC1").u8(1).u32(4).bytes(&[0x01, 0x02, 0x03, 0x04]);
        let m = decode_image(&w.finish()).unwrap();
        assert_eq!(&m.data[..], &[0x02, 0x01, 0x04, 0x03]);
    }

    #[test]
    fn type_names() {
        assert_eq!(Ros2Type::from_name("sensor_msgs/msg/Image"), Some(Ros2Type::Image));
        assert_eq!(Ros2Type::from_name("tf2_msgs/TFMessage"), Some(Ros2Type::TfMessage));
        assert_eq!(Ros2Type::from_name("sensor_msgs/msg/PointCloud2"), None);
    }
}

#[cfg(test)]
#[allow(clippy::cast_possible_truncation, reason = "test generator indices")]
mod mutation_tests {
    use super::*;

    /// A tiny deterministic generator (xorshift64*), so the cases are the same on every run.
    struct Gen(u64);
    impl Gen {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
        }
        fn below(&mut self, n: usize) -> usize {
            (self.next() % n.max(1) as u64) as usize
        }
    }

    fn seeds() -> Vec<Vec<u8>> {
        let img = RawImage {
            timestamp: Some(crate::msg::Timestamp::new(5, 6)),
            frame_id: "cam".into(),
            width: 4,
            height: 3,
            encoding: "rgb8".into(),
            step: 12,
            data: vec![9u8; 36].into(),
        };
        let cal = crate::calib::Intrinsics::new(4, 3, 4.0, 4.0, 1.5, 1.0)
            .with_distortion(crate::calib::Distortion::PlumbBob([0.1, 0.0, 0.0, 0.0, 0.0]))
            .to_calibration("cam", 7);
        let t = crate::geom::Pose::IDENTITY.to_frame_transform("world", "base", 8);
        let c = CompressedImage {
            timestamp: Some(crate::msg::Timestamp::new(1, 2)),
            frame_id: "f".into(),
            format: "png".into(),
            data: vec![137, 80, 78, 71].into(),
        };
        vec![
            encode_image(&img),
            encode_camera_info(&cal),
            encode_tf(&FrameTransforms { transforms: vec![t.clone(), t] }),
            encode_compressed_image(&c),
        ]
    }

    /// Seeded mutations of real payloads (truncations, bit flips, zeroed
    /// runs, lying length fields): every decoder returns, and what it
    /// accepts is consistent with the buffer.
    #[test]
    fn mutated_payloads_never_panic_or_over_allocate() {
        let mut g = Gen(0x00d0_4b17_2026_1215);
        let mut accepted = 0;
        for case in 0..20_000 {
            let seeds = seeds();
            let mut b = seeds[case % seeds.len()].clone();
            match g.below(4) {
                0 => b.truncate(g.below(b.len())),
                1 => {
                    for _ in 0..=g.below(4) {
                        let i = g.below(b.len());
                        b[i] ^= 1 << g.below(8);
                    }
                }
                2 => {
                    let i = g.below(b.len());
                    let n = g.below(16).min(b.len() - i);
                    b[i..i + n].fill(0);
                }
                _ => {
                    // A length field (any aligned u32 after the header) that lies.
                    let i = 4 + 4 * g.below((b.len() - 4) / 4);
                    let v = [u32::MAX, u32::MAX / 2, 1 << 20, 0][g.below(4)];
                    if i + 4 <= b.len() {
                        b[i..i + 4].copy_from_slice(&v.to_le_bytes());
                    }
                }
            }
            if let Ok(m) = decode_image(&b) {
                assert!(m.data.len() < b.len());
                accepted += 1;
            }
            if let Ok(m) = decode_camera_info(&b) {
                assert_eq!((m.k.len(), m.r.len(), m.p.len()), (9, 9, 12));
                assert!(m.d.len() * 8 < b.len());
            }
            if let Ok(m) = decode_tf(&b) {
                assert!(m.transforms.len() * 72 <= b.len());
            }
            if let Ok(m) = decode_compressed_image(&b) {
                assert!(m.data.len() < b.len());
            }
        }
        assert!(accepted > 0, "some mutations (e.g. of pixel bytes) still decode");
    }
}
