//! The Foxglove well-known message types of the cell, their schemas and
//! their encodings on the Zenoh side.
//!
//! On Zenoh a payload is the protobuf encoding of a Foxglove message with
//! the encoding `application/protobuf;<schema name>`; in MCAP it is the same
//! bytes on a channel with message encoding `protobuf` and the schema's
//! FileDescriptorSet. Bytes pass through the recorder untouched.

use foxglove::Encode;
use thiserror::Error;

pub use foxglove::messages::{
    CameraCalibration, CompressedImage, FrameTransform, FrameTransforms, ImageAnnotations, Quaternion, RawImage,
    Timestamp, Vector3,
};

/// Zenoh encoding prefix of protobuf payloads (the schema name follows the `;`).
pub const ZENOH_PROTOBUF: &str = "application/protobuf";
/// Zenoh encoding of JSON payloads.
pub const ZENOH_JSON: &str = "application/json";
/// MCAP message encoding of protobuf channels.
pub const MCAP_PROTOBUF: &str = "protobuf";
/// MCAP message encoding of JSON channels.
pub const MCAP_JSON: &str = "json";

/// The Foxglove message types this project reads or writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum MessageKind {
    /// `foxglove.RawImage`.
    RawImage,
    /// `foxglove.CompressedImage`.
    CompressedImage,
    /// `foxglove.CameraCalibration`.
    CameraCalibration,
    /// `foxglove.FrameTransform`.
    FrameTransform,
    /// `foxglove.FrameTransforms`.
    FrameTransforms,
    /// `foxglove.ImageAnnotations` (inspection output).
    ImageAnnotations,
}

/// A schema as MCAP stores it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SchemaDef {
    /// Schema name, e.g. `foxglove.RawImage`.
    pub name: &'static str,
    /// Schema encoding: `protobuf`.
    pub encoding: &'static str,
    /// The serialized `google.protobuf.FileDescriptorSet`.
    pub data: std::borrow::Cow<'static, [u8]>,
}

impl MessageKind {
    /// Every kind, in a fixed order.
    pub const ALL: [Self; 6] = [
        Self::RawImage,
        Self::CompressedImage,
        Self::CameraCalibration,
        Self::FrameTransform,
        Self::FrameTransforms,
        Self::ImageAnnotations,
    ];

    /// The schema name (`foxglove.RawImage`, …).
    #[must_use]
    pub fn schema_name(self) -> &'static str {
        match self {
            Self::RawImage => "foxglove.RawImage",
            Self::CompressedImage => "foxglove.CompressedImage",
            Self::CameraCalibration => "foxglove.CameraCalibration",
            Self::FrameTransform => "foxglove.FrameTransform",
            Self::FrameTransforms => "foxglove.FrameTransforms",
            Self::ImageAnnotations => "foxglove.ImageAnnotations",
        }
    }

    /// The kind of a schema name, if it is one of ours.
    #[must_use]
    pub fn from_schema_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.schema_name() == name)
    }

    /// The schema with its FileDescriptorSet, as Foxglove and
    /// `mcap-protobuf-support` expect it.
    #[must_use]
    pub fn schema(self) -> SchemaDef {
        let s = match self {
            Self::RawImage => RawImage::get_schema(),
            Self::CompressedImage => CompressedImage::get_schema(),
            Self::CameraCalibration => CameraCalibration::get_schema(),
            Self::FrameTransform => FrameTransform::get_schema(),
            Self::FrameTransforms => FrameTransforms::get_schema(),
            Self::ImageAnnotations => ImageAnnotations::get_schema(),
        }
        .expect("foxglove well-known types always have a schema");
        debug_assert_eq!(s.name, self.schema_name());
        SchemaDef { name: self.schema_name(), encoding: "protobuf", data: s.data }
    }

    /// The Zenoh encoding string, `application/protobuf;foxglove.RawImage`.
    #[must_use]
    pub fn zenoh_encoding(self) -> String {
        format!("{ZENOH_PROTOBUF};{}", self.schema_name())
    }
}

/// What a Zenoh encoding string says about how to record a payload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PayloadEncoding {
    /// Protobuf with a schema name (any, not only ours).
    Protobuf {
        /// Schema name after the `;`.
        schema: String,
    },
    /// JSON, recorded as MCAP `json` without a schema.
    Json,
    /// Anything else: raw bytes, with the encoding string as the MCAP
    /// message encoding.
    Other {
        /// The Zenoh encoding string as received.
        encoding: String,
    },
}

impl PayloadEncoding {
    /// Parse a Zenoh encoding string (`Encoding::to_string()` form).
    #[must_use]
    pub fn parse(encoding: &str) -> Self {
        if let Some(rest) = encoding.strip_prefix(ZENOH_PROTOBUF) {
            if let Some(schema) = rest.strip_prefix(';') {
                if !schema.is_empty() {
                    return Self::Protobuf { schema: schema.to_owned() };
                }
            }
        }
        if encoding == ZENOH_JSON || encoding.starts_with("application/json;") {
            return Self::Json;
        }
        Self::Other { encoding: encoding.to_owned() }
    }
}

/// Per-stream sequence numbers travel as the Zenoh attachment of each
/// sample: 8 bytes, little-endian u64, counting from 0 per publisher. A
/// recorder that sees a jump knows how many samples were lost upstream.
#[must_use]
pub fn seq_attachment(seq: u64) -> [u8; 8] {
    seq.to_le_bytes()
}

/// The sequence number of an attachment, if it is one.
#[must_use]
pub fn parse_seq_attachment(bytes: &[u8]) -> Option<u64> {
    <[u8; 8]>::try_from(bytes).ok().map(u64::from_le_bytes)
}

/// A payload that does not decode as the message it claims to be.
#[derive(Debug, Error)]
#[error("payload of {len} bytes does not decode as {schema}: {source}")]
pub struct DecodeError {
    /// The schema it was decoded as.
    pub schema: &'static str,
    /// The payload length.
    pub len: usize,
    /// The protobuf error.
    #[source]
    pub source: prost::DecodeError,
}

/// Decode a protobuf payload as a Foxglove message.
pub fn decode<M: prost::Message + Default>(kind: MessageKind, payload: &[u8]) -> Result<M, DecodeError> {
    M::decode(payload).map_err(|source| DecodeError { schema: kind.schema_name(), len: payload.len(), source })
}

/// [`decode`] of a shared buffer: the message's `bytes` fields (an image's
/// pixels) are slices of `payload`, not copies.
pub fn decode_shared<M: prost::Message + Default>(
    kind: MessageKind,
    payload: &prost::bytes::Bytes,
) -> Result<M, DecodeError> {
    M::decode(payload.clone()).map_err(|source| DecodeError { schema: kind.schema_name(), len: payload.len(), source })
}

/// Encode a Foxglove message to protobuf bytes.
#[must_use]
pub fn encode<M: prost::Message>(msg: &M) -> Vec<u8> {
    msg.encode_to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encodings_parse() {
        assert_eq!(
            PayloadEncoding::parse("application/protobuf;foxglove.RawImage"),
            PayloadEncoding::Protobuf { schema: "foxglove.RawImage".into() }
        );
        assert_eq!(PayloadEncoding::parse("application/json"), PayloadEncoding::Json);
        assert_eq!(
            PayloadEncoding::parse("application/protobuf"),
            PayloadEncoding::Other { encoding: "application/protobuf".into() }
        );
        assert_eq!(PayloadEncoding::parse("text/plain"), PayloadEncoding::Other { encoding: "text/plain".into() });
    }

    #[test]
    fn schemas_are_file_descriptor_sets_naming_the_type() {
        for k in MessageKind::ALL {
            let s = k.schema();
            assert_eq!(MessageKind::from_schema_name(s.name), Some(k));
            // A FileDescriptorSet starts with field 1 (file), wire type 2.
            assert_eq!(s.data[0], 0x0a, "{}", s.name);
            let short = s.name.trim_start_matches("foxglove.");
            assert!(s.data.windows(short.len()).any(|w| w == short.as_bytes()), "{}", s.name);
        }
    }

    #[test]
    fn decode_error_names_the_schema() {
        let e = decode::<RawImage>(MessageKind::RawImage, &[0xff, 0xff, 0xff]).unwrap_err();
        assert!(e.to_string().contains("foxglove.RawImage"), "{e}");
    }
}
