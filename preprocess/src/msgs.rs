//! The three payload families a recording may hold, behind one decoder:
//! Foxglove well-known messages in protobuf (our conventions), ROS 2
//! messages in CDR (rosbag2 bags, rmw_zenoh and bridge recordings) and ROS 1
//! messages (ROS 1 bags, librealsense's recordings). All decode into the
//! Foxglove types, so validation and everything after it is shared.

use crate::mcapread::ChannelInfo;
use bytes::Bytes;
use donkit_schemas::msg::{self, MessageKind};
use donkit_schemas::ros1::{self, Ros1Type};
use donkit_schemas::ros2::{self, Ros2Type};

/// How a channel's payloads are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Codec {
    /// `protobuf` with a `foxglove.*` schema.
    Foxglove(MessageKind),
    /// `cdr` with a ROS 2 schema (`sensor_msgs/msg/Image`, …).
    Ros2(Ros2Type),
    /// `ros1` with a ROS 1 type (`sensor_msgs/Image`, …).
    Ros1(Ros1Type),
}

impl Codec {
    /// The codec of a channel, if we decode it.
    #[must_use]
    pub fn of(ch: &ChannelInfo) -> Option<Self> {
        match ch.message_encoding.as_str() {
            msg::MCAP_PROTOBUF => MessageKind::from_schema_name(&ch.schema).map(Self::Foxglove),
            ros2::MCAP_CDR => Ros2Type::from_name(&ch.schema).map(Self::Ros2),
            ros1::MCAP_ROS1 => Ros1Type::from_name(&ch.schema).map(Self::Ros1),
            _ => None,
        }
    }
}

/// How a channel is described in errors: `encoding` `schema`.
#[must_use]
pub fn describe(ch: &ChannelInfo) -> String {
    let schema = if ch.schema.is_empty() { "(no schema)" } else { ch.schema.as_str() };
    format!("`{}` `{schema}`", ch.message_encoding)
}

/// A payload that does not decode.
#[derive(Debug, thiserror::Error)]
pub enum MsgError {
    /// Protobuf that is not the channel's Foxglove message.
    #[error(transparent)]
    Protobuf(#[from] msg::DecodeError),
    /// CDR that is not the channel's ROS 2 message, or a ROS 1 payload
    /// that is not the channel's ROS 1 message (one error type for both).
    #[error(transparent)]
    Cdr(#[from] ros2::CdrError),
    /// A channel of another message type than the role needs.
    #[error("{codec:?} is not {wanted}")]
    Kind {
        /// The channel's codec.
        codec: Codec,
        /// What the role needs.
        wanted: &'static str,
    },
}

/// A raw image (colour or depth); its pixels are a slice of `data`, not a
/// copy (big-endian ROS samples excepted: they are swapped into a copy).
pub fn raw_image(codec: Codec, data: &Bytes) -> Result<msg::RawImage, MsgError> {
    match codec {
        Codec::Foxglove(MessageKind::RawImage) => Ok(msg::decode_shared(MessageKind::RawImage, data)?),
        Codec::Ros2(Ros2Type::Image) => Ok(ros2::decode_image_shared(data)?),
        Codec::Ros1(Ros1Type::Image) => Ok(ros1::decode_image_shared(data)?),
        codec => Err(MsgError::Kind { codec, wanted: "a raw image" }),
    }
}

/// A compressed image; its bytes are a slice of `data`, not a copy.
pub fn compressed_image(codec: Codec, data: &Bytes) -> Result<msg::CompressedImage, MsgError> {
    match codec {
        Codec::Foxglove(MessageKind::CompressedImage) => Ok(msg::decode_shared(MessageKind::CompressedImage, data)?),
        Codec::Ros2(Ros2Type::CompressedImage) => Ok(ros2::decode_compressed_image_shared(data)?),
        Codec::Ros1(Ros1Type::CompressedImage) => Ok(ros1::decode_compressed_image_shared(data)?),
        codec => Err(MsgError::Kind { codec, wanted: "a compressed image" }),
    }
}

/// True for the codecs of raw images.
#[must_use]
pub fn is_raw_image(codec: Codec) -> bool {
    matches!(
        codec,
        Codec::Foxglove(MessageKind::RawImage) | Codec::Ros2(Ros2Type::Image) | Codec::Ros1(Ros1Type::Image)
    )
}

/// True for the codecs of compressed images.
#[must_use]
pub fn is_compressed_image(codec: Codec) -> bool {
    matches!(
        codec,
        Codec::Foxglove(MessageKind::CompressedImage)
            | Codec::Ros2(Ros2Type::CompressedImage)
            | Codec::Ros1(Ros1Type::CompressedImage)
    )
}

/// A calibration, if the codec is one.
#[must_use]
pub fn calibration(codec: Codec, data: &[u8]) -> Option<Result<msg::CameraCalibration, MsgError>> {
    match codec {
        Codec::Foxglove(MessageKind::CameraCalibration) => {
            Some(msg::decode(MessageKind::CameraCalibration, data).map_err(MsgError::from))
        }
        Codec::Ros2(Ros2Type::CameraInfo) => Some(ros2::decode_camera_info(data).map_err(MsgError::from)),
        Codec::Ros1(Ros1Type::CameraInfo) => Some(ros1::decode_camera_info(data).map_err(MsgError::from)),
        _ => None,
    }
}

/// The transforms of a message, if the codec carries transforms.
#[must_use]
pub fn transforms(codec: Codec, data: &[u8]) -> Option<Result<Vec<msg::FrameTransform>, MsgError>> {
    match codec {
        Codec::Foxglove(MessageKind::FrameTransforms) => Some(
            msg::decode::<msg::FrameTransforms>(MessageKind::FrameTransforms, data)
                .map(|t| t.transforms)
                .map_err(MsgError::from),
        ),
        Codec::Foxglove(MessageKind::FrameTransform) => Some(
            msg::decode::<msg::FrameTransform>(MessageKind::FrameTransform, data)
                .map(|t| vec![t])
                .map_err(MsgError::from),
        ),
        Codec::Ros2(Ros2Type::TfMessage) => Some(ros2::decode_tf(data).map(|t| t.transforms).map_err(MsgError::from)),
        Codec::Ros1(Ros1Type::TfMessage) => Some(ros1::decode_tf(data).map(|t| t.transforms).map_err(MsgError::from)),
        _ => None,
    }
}

/// A bare rigid transform (librealsense's `…/tf/0` extrinsic), if the codec is one.
#[must_use]
pub fn extrinsic(codec: Codec, data: &[u8]) -> Option<Result<donkit_schemas::geom::Pose, MsgError>> {
    match codec {
        Codec::Ros2(Ros2Type::Transform) => Some(ros2::decode_transform(data).map_err(MsgError::from)),
        Codec::Ros1(Ros1Type::Transform) => Some(ros1::decode_transform(data).map_err(MsgError::from)),
        _ => None,
    }
}

/// A `std_msgs/Float32` value (librealsense's options), if the codec is one.
#[must_use]
pub fn float32(codec: Codec, data: &[u8]) -> Option<Result<f32, MsgError>> {
    match codec {
        Codec::Ros2(Ros2Type::Float32) => Some(ros2::decode_float32(data).map_err(MsgError::from)),
        Codec::Ros1(Ros1Type::Float32) => Some(ros1::decode_float32(data).map_err(MsgError::from)),
        _ => None,
    }
}
