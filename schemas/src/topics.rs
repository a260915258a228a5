//! Key expressions on the Zenoh side, topics on the MCAP side.
//!
//! Topic = `/` + key expression without the prefix:
//! `cell/wrist_camera/color/image` ↔ `/wrist_camera/color/image`.

use thiserror::Error;

/// Default key-expression prefix of a cell.
pub const DEFAULT_PREFIX: &str = "cell";
/// Topic of dynamic transforms.
pub const TF: &str = "/tf";
/// Topic of static transforms.
pub const TF_STATIC: &str = "/tf_static";
/// Default name of the fixed camera above the bin.
pub const BIN_CAMERA: &str = "bin_camera";
/// Default name of the wrist camera.
pub const WRIST_CAMERA: &str = "wrist_camera";

/// A key expression or topic that does not follow the conventions.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum TopicError {
    /// The key expression is not under the prefix.
    #[error("key expression `{key}` is not under the prefix `{prefix}/`")]
    NotUnderPrefix {
        /// The key expression.
        key: String,
        /// The expected prefix.
        prefix: String,
    },
    /// The topic does not start with `/` or has an empty segment.
    #[error("topic `{topic}` is not of the form /segment[/segment…]")]
    BadTopic {
        /// The topic.
        topic: String,
    },
    /// A wildcard or verbatim chunk where a concrete stream name is needed.
    #[error("`{name}` contains `*`, `$`, `?`, `#` or `@`, which cannot name a recorded stream")]
    NotConcrete {
        /// The offending name.
        name: String,
    },
}

fn check_segments(name: &str) -> bool {
    !name.is_empty() && name.split('/').all(|s| !s.is_empty())
}

fn check_concrete(name: &str) -> Result<(), TopicError> {
    if name.contains(['*', '$', '?', '#', '@']) {
        return Err(TopicError::NotConcrete { name: name.to_owned() });
    }
    Ok(())
}

/// MCAP topic of a concrete key expression under `prefix`.
pub fn topic_from_key(prefix: &str, key: &str) -> Result<String, TopicError> {
    let rest = key
        .strip_prefix(prefix)
        .and_then(|r| r.strip_prefix('/'))
        .filter(|r| check_segments(r))
        .ok_or_else(|| TopicError::NotUnderPrefix { key: key.to_owned(), prefix: prefix.to_owned() })?;
    check_concrete(rest)?;
    Ok(format!("/{rest}"))
}

/// Key expression of an MCAP topic under `prefix`.
pub fn key_from_topic(prefix: &str, topic: &str) -> Result<String, TopicError> {
    let rest = topic
        .strip_prefix('/')
        .filter(|r| check_segments(r))
        .ok_or_else(|| TopicError::BadTopic { topic: topic.to_owned() })?;
    check_concrete(rest)?;
    Ok(format!("{prefix}/{rest}"))
}

/// The key expression a recorder subscribes to by default: everything under
/// the prefix. It does not match the recorder's own `@recorder` chunk.
#[must_use]
pub fn subscribe_all(prefix: &str) -> String {
    format!("{prefix}/**")
}

/// Key expression of a recorder's control queryable.
#[must_use]
pub fn recorder_control_key(prefix: &str, recorder: &str) -> String {
    format!("{prefix}/@recorder/{recorder}/control")
}

/// Key expression of a recorder's status publication and queryable.
#[must_use]
pub fn recorder_status_key(prefix: &str, recorder: &str) -> String {
    format!("{prefix}/@recorder/{recorder}/status")
}

/// The streams of one camera, as MCAP topics.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CameraTopics {
    /// Camera name, e.g. `wrist_camera`.
    pub camera: String,
}

impl CameraTopics {
    /// Topics of the camera called `camera`.
    #[must_use]
    pub fn new(camera: &str) -> Self {
        Self { camera: camera.to_owned() }
    }
    /// `/<cam>/color/image` (RawImage or CompressedImage).
    #[must_use]
    pub fn color_image(&self) -> String {
        format!("/{}/color/image", self.camera)
    }
    /// `/<cam>/color/camera_info` (CameraCalibration of the color image).
    #[must_use]
    pub fn color_info(&self) -> String {
        format!("/{}/color/camera_info", self.camera)
    }
    /// `/<cam>/depth/image` (registered depth, RawImage 16UC1 or 32FC1).
    #[must_use]
    pub fn depth_image(&self) -> String {
        format!("/{}/depth/image", self.camera)
    }
    /// `/<cam>/depth/camera_info` (the color calibration, next to the depth).
    #[must_use]
    pub fn depth_info(&self) -> String {
        format!("/{}/depth/camera_info", self.camera)
    }
    /// `/<cam>/trigger` (JSON: the bin configuration of the stills that follow).
    #[must_use]
    pub fn trigger(&self) -> String {
        format!("/{}/trigger", self.camera)
    }
}

/// What a topic is, when it follows the camera conventions.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StreamRole {
    /// `/<cam>/color/image`.
    ColorImage {
        /// Camera name.
        camera: String,
    },
    /// `/<cam>/depth/image`.
    DepthImage {
        /// Camera name.
        camera: String,
    },
    /// `/<cam>/color/camera_info`.
    ColorInfo {
        /// Camera name.
        camera: String,
    },
    /// `/<cam>/depth/camera_info`.
    DepthInfo {
        /// Camera name.
        camera: String,
    },
    /// `/<cam>/trigger`.
    Trigger {
        /// Camera name.
        camera: String,
    },
    /// `/tf`.
    Tf,
    /// `/tf_static`.
    TfStatic,
    /// Anything else.
    Other,
}

impl StreamRole {
    /// Classify an MCAP topic.
    #[must_use]
    pub fn of_topic(topic: &str) -> Self {
        match topic {
            TF => return Self::Tf,
            TF_STATIC => return Self::TfStatic,
            _ => {}
        }
        let Some(rest) = topic.strip_prefix('/') else { return Self::Other };
        let parts: Vec<&str> = rest.split('/').collect();
        let cam = |s: &str| s.to_owned();
        match parts.as_slice() {
            [c, "color", "image"] => Self::ColorImage { camera: cam(c) },
            [c, "depth", "image"] => Self::DepthImage { camera: cam(c) },
            [c, "color", "camera_info"] => Self::ColorInfo { camera: cam(c) },
            [c, "depth", "camera_info"] => Self::DepthInfo { camera: cam(c) },
            [c, "trigger"] => Self::Trigger { camera: cam(c) },
            _ => Self::Other,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_topic_roundtrip() {
        let t = topic_from_key("cell", "cell/wrist_camera/color/image").unwrap();
        assert_eq!(t, "/wrist_camera/color/image");
        assert_eq!(key_from_topic("cell", &t).unwrap(), "cell/wrist_camera/color/image");
        assert_eq!(topic_from_key("a/b", "a/b/tf").unwrap(), "/tf");
    }

    #[test]
    fn rejects_foreign_and_wild_keys() {
        assert!(matches!(topic_from_key("cell", "cellar/x"), Err(TopicError::NotUnderPrefix { .. })));
        assert!(matches!(topic_from_key("cell", "cell/"), Err(TopicError::NotUnderPrefix { .. })));
        assert!(matches!(topic_from_key("cell", "cell/a//b"), Err(TopicError::NotUnderPrefix { .. })));
        assert!(matches!(topic_from_key("cell", "cell/@recorder/r/status"), Err(TopicError::NotConcrete { .. })));
        assert!(matches!(key_from_topic("cell", "tf"), Err(TopicError::BadTopic { .. })));
    }

    #[test]
    fn roles() {
        assert_eq!(StreamRole::of_topic("/tf_static"), StreamRole::TfStatic);
        assert_eq!(
            StreamRole::of_topic("/bin_camera/color/image"),
            StreamRole::ColorImage { camera: "bin_camera".into() }
        );
        assert_eq!(StreamRole::of_topic("/a/b/color/image"), StreamRole::Other);
        let c = CameraTopics::new("wrist_camera");
        assert_eq!(StreamRole::of_topic(&c.depth_info()), StreamRole::DepthInfo { camera: "wrist_camera".into() });
    }

    #[test]
    fn recorder_keys_are_outside_the_recorded_set() {
        // `cell/**` does not match a verbatim chunk `@recorder`: checked in the
        // recorder's zenoh tests; here we pin the names.
        assert_eq!(recorder_control_key("cell", "r1"), "cell/@recorder/r1/control");
        assert_eq!(recorder_status_key("cell", "r1"), "cell/@recorder/r1/status");
    }
}
