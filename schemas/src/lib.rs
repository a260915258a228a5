//! The recording conventions of the cell, as types: the one place that knows
//! them (`shared/design/recording.md` in prose).
//!
//! This crate owns
//! - the naming of Zenoh key expressions and MCAP topics and the mapping
//!   between them ([`topics`]);
//! - the Foxglove well-known message types we read and write, their schema
//!   names, FileDescriptorSets and Zenoh encodings ([`msg`]);
//! - typed, validated views of images and calibrations with errors that
//!   name the field that is wrong ([`image`], [`calib`]);
//! - rigid transforms and the `a_from_b` naming convention ([`geom`]);
//! - the `scene` and `recorder` MCAP metadata records and scene ids ([`meta`]);
//! - ROS 2 messages in CDR and ROS 1 messages as ROS 1 bags hold them,
//!   decoded into the same Foxglove types ([`ros2`], [`ros1`]).
//!
//! It must not do I/O, and must not depend on zenoh, rayon, or any
//! runtime: every crate links it (checked by `cargo tree` in CI). The
//! Foxglove message types and everything built on them (`msg`, `image`,
//! `calib`, `ros2`, and `geom`'s `FrameTransform` conversions) are the
//! default feature `messages`; the training side (`donkit-format` and
//! everything above it that runs on a training machine) takes the crate
//! without it: the metadata records, topics, rigid transforms and
//! [`fnv1a`], and no foxglove (which links mcap).
//!
//! ```
//! use donkit_schemas::{image::RawImageView, msg::MessageKind, topics};
//! use foxglove::messages::RawImage;
//!
//! // Key expression <-> topic.
//! let topic = topics::topic_from_key("cell", "cell/wrist_camera/color/image").unwrap();
//! assert_eq!(topic, "/wrist_camera/color/image");
//!
//! // A validated view of a 2x1 rgb8 image.
//! let msg = RawImage {
//!     width: 2, height: 1, step: 6, encoding: "rgb8".into(),
//!     data: vec![255, 0, 0, 0, 255, 0].into(), ..Default::default()
//! };
//! let view = RawImageView::new(&msg).unwrap();
//! assert_eq!(view.to_rgb8(), vec![255, 0, 0, 0, 255, 0]);
//! assert_eq!(MessageKind::RawImage.zenoh_encoding(), "application/protobuf;foxglove.RawImage");
//! ```

#[cfg(feature = "messages")]
pub mod calib;
pub mod geom;
#[cfg(feature = "messages")]
pub mod image;
pub mod meta;
#[cfg(feature = "messages")]
pub mod msg;
#[cfg(feature = "messages")]
pub mod ros1;
#[cfg(feature = "messages")]
pub mod ros2;
pub mod topics;

/// Version of the recording conventions this crate implements. Written into
/// the `recorder` metadata record of every file; bumped on any change of
/// topic layout, record keys or message semantics.
pub const RECORDING_FORMAT_VERSION: u32 = 1;

/// Nanoseconds since the Unix epoch of a Foxglove timestamp.
#[cfg(feature = "messages")]
#[must_use]
pub fn stamp_ns(ts: Option<&foxglove::messages::Timestamp>) -> Option<u64> {
    ts.map(foxglove::messages::Timestamp::total_nanos)
}

/// A Foxglove timestamp from nanoseconds since the Unix epoch.
///
/// Saturates at the largest representable time (year 2106).
#[cfg(feature = "messages")]
#[must_use]
pub fn timestamp_from_ns(stamp_ns: u64) -> foxglove::messages::Timestamp {
    let sec = u32::try_from(stamp_ns / 1_000_000_000).unwrap_or(u32::MAX);
    let nsec = (stamp_ns % 1_000_000_000) as u32;
    foxglove::messages::Timestamp::new(sec, nsec)
}

/// 64-bit FNV-1a of `bytes`: the seed derivation from names that the
/// simulator's streams and the evaluation's random baseline share.
#[must_use]
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    #[test]
    fn fnv1a_matches_the_reference_vectors() {
        // The FNV-1a 64-bit test vectors of the algorithm's authors.
        assert_eq!(super::fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(super::fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(super::fnv1a(b"foobar"), 0x8594_4171_f739_67e8);
    }
}
