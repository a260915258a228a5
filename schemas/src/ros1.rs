//! ROS 1 messages as ROS 1 bags carry them (`shared/design/sensors.md`):
//! little-endian, no alignment, strings and variable arrays prefixed by a
//! `u32` count, a `seq` before each header's stamp, and unsigned `time`.
//! They are decoded into the same Foxglove types as ROS 2's CDR (through
//! the same message layouts as [`crate::ros2`]), so a ROS 1 image takes the
//! path of any other image after this module. Every length is checked
//! against the payload before anything is allocated; errors name the field
//! and the byte offset, and a payload must end exactly where its message
//! does.
//!
//! Besides the messages of ROS 2 bags, librealsense's own recordings carry
//! their streams' extrinsics as bare `geometry_msgs/Transform` and their
//! depth unit as `std_msgs/Float32` ([`decode_transform`],
//! [`decode_float32`]).

use crate::geom::Pose;
use crate::msg::{CameraCalibration, CompressedImage, FrameTransforms, RawImage};
use crate::ros2::{camera_info_from, compressed_from, image_from, tf_from, Reader};
use prost::bytes::Bytes;

pub use crate::ros2::CdrError as Ros1Error;

/// MCAP message encoding of ROS 1 channels (the MCAP well-known name).
pub const MCAP_ROS1: &str = "ros1";

/// The ROS 1 message types the project decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Ros1Type {
    /// `sensor_msgs/Image`.
    Image,
    /// `sensor_msgs/CompressedImage`.
    CompressedImage,
    /// `sensor_msgs/CameraInfo`.
    CameraInfo,
    /// `tf2_msgs/TFMessage` (`/tf`, `/tf_static`).
    TfMessage,
    /// `geometry_msgs/Transform` (librealsense's `…/tf/0` extrinsics).
    Transform,
    /// `std_msgs/Float32` (librealsense's option values, e.g. the depth unit).
    Float32,
}

impl Ros1Type {
    /// Every type, in a fixed order.
    pub const ALL: [Self; 6] =
        [Self::Image, Self::CompressedImage, Self::CameraInfo, Self::TfMessage, Self::Transform, Self::Float32];

    /// The type name as a ROS 1 bag's connection record gives it.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Image => "sensor_msgs/Image",
            Self::CompressedImage => "sensor_msgs/CompressedImage",
            Self::CameraInfo => "sensor_msgs/CameraInfo",
            Self::TfMessage => "tf2_msgs/TFMessage",
            Self::Transform => "geometry_msgs/Transform",
            Self::Float32 => "std_msgs/Float32",
        }
    }

    /// The type of a connection's type name (`tf/tfMessage`, ROS 1's older
    /// name for the same layout, included).
    #[must_use]
    pub fn from_name(name: &str) -> Option<Self> {
        if name == "tf/tfMessage" {
            return Some(Self::TfMessage);
        }
        Self::ALL.into_iter().find(|t| t.name() == name)
    }
}

/// Decode a `sensor_msgs/Image` into a `foxglove.RawImage` (pixels copied
/// once; big-endian 16- and 32-bit samples become little-endian).
pub fn decode_image(buf: &[u8]) -> Result<RawImage, Ros1Error> {
    image_from(Reader::ros1(buf, Ros1Type::Image.name()), |d| d.to_vec().into())
}

/// [`decode_image`] of a shared buffer: little-endian pixels are a slice of
/// `buf`, not a copy.
pub fn decode_image_shared(buf: &Bytes) -> Result<RawImage, Ros1Error> {
    image_from(Reader::ros1(buf, Ros1Type::Image.name()), |d| buf.slice_ref(d))
}

/// Decode a `sensor_msgs/CompressedImage` into a `foxglove.CompressedImage`.
pub fn decode_compressed_image(buf: &[u8]) -> Result<CompressedImage, Ros1Error> {
    compressed_from(Reader::ros1(buf, Ros1Type::CompressedImage.name()), |d| d.to_vec().into())
}

/// [`decode_compressed_image`] of a shared buffer (no copy).
pub fn decode_compressed_image_shared(buf: &Bytes) -> Result<CompressedImage, Ros1Error> {
    compressed_from(Reader::ros1(buf, Ros1Type::CompressedImage.name()), |d| buf.slice_ref(d))
}

/// Decode a `sensor_msgs/CameraInfo` (`D`, `K`, `R`, `P`, the model name;
/// binning or a partial region of interest refused) into a
/// `foxglove.CameraCalibration`.
pub fn decode_camera_info(buf: &[u8]) -> Result<CameraCalibration, Ros1Error> {
    camera_info_from(Reader::ros1(buf, Ros1Type::CameraInfo.name()))
}

/// Decode a `tf2_msgs/TFMessage` into `foxglove.FrameTransforms`.
pub fn decode_tf(buf: &[u8]) -> Result<FrameTransforms, Ros1Error> {
    tf_from(Reader::ros1(buf, Ros1Type::TfMessage.name()))
}

/// Decode a bare `geometry_msgs/Transform` as the pose it states (the
/// rotation normalised; a zero quaternion is an error).
pub fn decode_transform(buf: &[u8]) -> Result<Pose, Ros1Error> {
    crate::ros2::transform_from(Reader::ros1(buf, Ros1Type::Transform.name()))
}

/// Decode a `std_msgs/Float32`.
pub fn decode_float32(buf: &[u8]) -> Result<f32, Ros1Error> {
    crate::ros2::float32_from(Reader::ros1(buf, Ros1Type::Float32.name()))
}

/// A ROS 1 serializer (little-endian, no alignment), for test fixtures and
/// the simulated cell's bags.
#[derive(Debug, Default)]
pub struct Ros1Writer {
    buf: Vec<u8>,
}

impl Ros1Writer {
    /// An empty payload.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// A `u8`.
    pub fn u8(&mut self, v: u8) -> &mut Self {
        self.buf.push(v);
        self
    }

    /// A `u32`.
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// An `f32`.
    pub fn f32(&mut self, v: f32) -> &mut Self {
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// An `f64`.
    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A string: its byte count, then its bytes (no NUL).
    pub fn string(&mut self, s: &str) -> &mut Self {
        self.bytes(s.as_bytes())
    }

    /// A `uint8[]`: its count, then the bytes.
    pub fn bytes(&mut self, b: &[u8]) -> &mut Self {
        let n = u32::try_from(b.len()).expect("a ROS 1 array of fewer than 2^32 elements");
        self.u32(n);
        self.buf.extend_from_slice(b);
        self
    }

    /// A `std_msgs/Header`: `seq`, the stamp, `frame_id`.
    pub fn header(&mut self, seq: u32, stamp_ns: u64, frame_id: &str) -> &mut Self {
        let sec = u32::try_from(stamp_ns / 1_000_000_000).expect("a ROS 1 time before 2106");
        let nsec = u32::try_from(stamp_ns % 1_000_000_000).expect("below one second");
        self.u32(seq).u32(sec).u32(nsec).string(frame_id)
    }

    /// The payload.
    #[must_use]
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(encoding: &str, big_endian: bool, data: &[u8]) -> Vec<u8> {
        let mut w = Ros1Writer::new();
        w.header(7, 12_000_000_345, "0").u32(1).u32(2).string(encoding).u8(u8::from(big_endian)).u32(4).bytes(data);
        w.finish()
    }

    #[test]
    fn image_has_seq_before_the_stamp_and_strings_without_nul() {
        let m = decode_image(&image("mono16", false, &[1, 0, 2, 0])).unwrap();
        assert_eq!((m.width, m.height, m.step, m.encoding.as_str(), m.frame_id.as_str()), (2, 1, 4, "mono16", "0"));
        assert_eq!(crate::stamp_ns(m.timestamp.as_ref()), Some(12_000_000_345));
        assert_eq!(&m.data[..], &[1, 0, 2, 0]);
        // Big-endian samples are swapped to little-endian.
        let m = decode_image(&image("mono16", true, &[0, 1, 0, 2])).unwrap();
        assert_eq!(&m.data[..], &[1, 0, 2, 0]);
    }

    #[test]
    fn camera_info_and_tf() {
        let mut w = Ros1Writer::new();
        w.header(0, 5, "0").u32(480).u32(640).string("Brown Conrady").u32(5);
        for d in [0.1, -0.2, 0.0, 0.0, 0.05] {
            w.f64(d);
        }
        for v in [613.0, 0.0, 320.5, 0.0, 612.0, 240.5, 0.0, 0.0, 1.0] {
            w.f64(v);
        }
        for _ in 0..21 {
            w.f64(0.0); // R and P all zero, as librealsense writes them
        }
        w.u32(0).u32(0).u32(0).u32(0).u32(0).u32(0).u8(0);
        let c = decode_camera_info(&w.finish()).unwrap();
        assert_eq!((c.width, c.height, c.distortion_model.as_str()), (640, 480, "Brown Conrady"));
        assert_eq!(c.d, [0.1, -0.2, 0.0, 0.0, 0.05]);
        assert_eq!(c.k[0], 613.0);

        let mut w = Ros1Writer::new();
        w.u32(1).header(3, 2_000_000_000, "world").string("flange");
        for v in [0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0] {
            w.f64(v);
        }
        let tf = decode_tf(&w.finish()).unwrap();
        assert_eq!(tf.transforms.len(), 1);
        assert_eq!(
            (tf.transforms[0].parent_frame_id.as_str(), tf.transforms[0].child_frame_id.as_str()),
            ("world", "flange")
        );
    }

    #[test]
    fn transform_and_float32() {
        let mut w = Ros1Writer::new();
        for v in [0.014, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0] {
            w.f64(v);
        }
        let p = decode_transform(&w.finish()).unwrap();
        assert_eq!(p.translation, [0.014, 0.0, 0.0]);
        assert_eq!(p.rotation.w, 1.0);
        let mut w = Ros1Writer::new();
        w.f32(0.001);
        assert_eq!(decode_float32(&w.finish()).unwrap(), 0.001);
        let zero = [0u8; 56];
        assert!(decode_transform(&zero).unwrap_err().to_string().contains("not a rigid transform"));
    }

    #[test]
    fn bad_payloads_name_the_field_and_offset_and_trailing_bytes_are_refused() {
        let good = image("rgb8", false, &[1, 2, 3, 4]);
        let e = decode_image(&good[..good.len() - 2]).unwrap_err().to_string();
        assert!(e.contains("field `data`") && e.contains("sensor_msgs/Image"), "{e}");
        let mut long = good.clone();
        long.push(0);
        let e = decode_image(&long).unwrap_err().to_string();
        assert!(e.contains("1 bytes left after the end of the sensor_msgs/Image"), "{e}");
        assert!(decode_float32(&[0, 0, 128]).is_err());
        assert_eq!(Ros1Type::from_name("tf/tfMessage"), Some(Ros1Type::TfMessage));
        assert_eq!(Ros1Type::from_name("sensor_msgs/Image"), Some(Ros1Type::Image));
        assert_eq!(Ros1Type::from_name("sensor_msgs/msg/Image"), None);
    }

    #[test]
    fn mutated_payloads_never_panic() {
        let seeds = [image("rgb8", false, &[1, 2, 3, 4]), image("32FC1", true, &[0, 0, 128, 63])];
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        for seed in &seeds {
            for _ in 0..4000 {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                let mut b = seed.clone();
                let i = usize::try_from(x % b.len() as u64).unwrap();
                b[i] = (x >> 32).to_le_bytes()[0];
                if x & 1 == 0 {
                    b.truncate(i);
                }
                let _ = decode_image(&b);
                let _ = decode_camera_info(&b);
                let _ = decode_tf(&b);
                let _ = decode_transform(&b);
                let _ = decode_compressed_image(&b);
            }
        }
    }
}
