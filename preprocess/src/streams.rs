//! Which topics of a recording are colour, registered depth, calibration,
//! trigger and transforms.
//!
//! Three sources, first match wins:
//! 1. topics named in the settings (`--color-topic`, `--depth-topic`,
//!    `--camera-info-topic`);
//! 2. our conventions (`/<cam>/color/image`, recording.md);
//! 3. the defaults of the ROS 2 drivers (ros2.md): realsense-ros
//!    (`…/color/image_raw`, `…/aligned_depth_to_color/image_raw`,
//!    `…/color/camera_info`) and zivid-ros (`…/color/image_color`,
//!    `…/depth/image`, `…/color/camera_info`); the camera is the namespace
//!    before the suffix (`camera/camera`), or `camera` at the root;
//! 4. librealsense's own recordings (sensors.md: the RealSense Viewer,
//!    `rs-record`): `/device_N/sensor_M/Color_0/image/data` and its
//!    `…/info/camera_info`, the camera `device_N`; its depth
//!    `…/Depth_0/image/data` with `…/Depth_0/info/camera_info`, the
//!    depth→colour extrinsic `…/Color_0/tf/0` and the depth unit
//!    `/device_N/sensor_M/option/Depth Units/value`.
//!
//! Depth whose topic says it is in the depth sensor's own frame
//! (librealsense's `Depth_0`, realsense-ros' `…/depth/image_rect_raw` and
//! `…/depth/image_raw`) is marked unregistered; it is used only when its
//! camera has no registered depth topic, and the scan registers it into
//! the colour camera (`crate::register`).
//!
//! A compressed colour topic (`…/image_raw/compressed`) is used only when
//! its raw sibling is absent, so a frame is never taken twice.

use donkit_schemas::topics::StreamRole;
use std::collections::{BTreeMap, BTreeSet};

pub use donkit_format::settings::TopicSettings;

/// ROS 2 driver suffixes: (suffix, role kind).
const DRIVER_SUFFIXES: [(&str, Kind); 11] = [
    ("/color/image_raw", Kind::Color),
    ("/color/image_raw/compressed", Kind::ColorCompressed),
    ("/color/image_color", Kind::Color),
    ("/color/image_color/compressed", Kind::ColorCompressed),
    ("/aligned_depth_to_color/image_raw", Kind::Depth),
    ("/depth/image", Kind::Depth),
    ("/color/camera_info", Kind::ColorInfo),
    ("/aligned_depth_to_color/camera_info", Kind::DepthInfo),
    ("/depth/camera_info", Kind::DepthInfo),
    // realsense-ros without alignment: depth in the depth sensor's frame.
    ("/depth/image_rect_raw", Kind::RawDepth),
    ("/depth/image_raw", Kind::RawDepth),
];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Color,
    ColorCompressed,
    Depth,
    /// Depth in the depth sensor's own frame.
    RawDepth,
    ColorInfo,
    DepthInfo,
    /// librealsense's depth→colour extrinsic (`Color_0/tf/0`).
    Extrinsic,
    /// librealsense's depth unit option.
    DepthUnits,
}

/// A topic that describes a camera's depth sensor rather than carrying
/// images: how its samples scale and where it sits.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SensorTopic {
    /// `geometry_msgs/Transform` from the depth stream to the colour
    /// stream (librealsense's `…/Color_0/tf/0`: p_c = R p_d + t).
    DepthExtrinsic {
        /// The camera.
        camera: String,
    },
    /// `std_msgs/Float32` metres per depth unit (`…/option/Depth Units/value`).
    DepthUnits {
        /// The camera.
        camera: String,
    },
}

fn camera_of(prefix: &str) -> String {
    let p = prefix.trim_start_matches('/');
    if p.is_empty() {
        "camera".to_owned()
    } else {
        p.to_owned()
    }
}

/// librealsense's layout: `/device_N/sensor_M/<Stream>_<i>/<what>`, as
/// (device, stream name, `<what>`).
fn realsense_parts(topic: &str) -> Option<(&str, &str, &str)> {
    let rest = topic.strip_prefix('/')?;
    let mut parts = rest.splitn(4, '/');
    let (device, sensor, stream, what) = (parts.next()?, parts.next()?, parts.next()?, parts.next()?);
    let numbered = |s: &str, prefix: &str| {
        s.strip_prefix(prefix).is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
    };
    let (name, index) = stream.rsplit_once('_')?;
    (numbered(device, "device_")
        && numbered(sensor, "sensor_")
        && !index.is_empty()
        && index.bytes().all(|b| b.is_ascii_digit()))
    .then_some((device, name, what))
}

fn realsense_role(topic: &str) -> Option<(Kind, String)> {
    if let Some(device) = realsense_option(topic, "Depth Units") {
        return Some((Kind::DepthUnits, device.to_owned()));
    }
    let (device, stream, what) = realsense_parts(topic)?;
    let kind = match (stream, what) {
        ("Color", "image/data") => Kind::Color,
        ("Color", "info/camera_info") => Kind::ColorInfo,
        ("Color", "tf/0") => Kind::Extrinsic,
        ("Depth", "image/data") => Kind::RawDepth,
        ("Depth", "info/camera_info") => Kind::DepthInfo,
        _ => return None,
    };
    Some((kind, device.to_owned()))
}

/// librealsense's option topic `/device_N/sensor_M/option/<name>/value`: the device.
fn realsense_option<'a>(topic: &'a str, name: &str) -> Option<&'a str> {
    let rest = topic.strip_prefix('/')?;
    let (device, rest) = rest.split_once('/')?;
    let (sensor, rest) = rest.split_once('/')?;
    let numbered =
        |s: &str, p: &str| s.strip_prefix(p).is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()));
    (numbered(device, "device_")
        && numbered(sensor, "sensor_")
        && rest.strip_prefix("option/")? == format!("{name}/value"))
    .then_some(device)
}

fn driver_role(topic: &str) -> Option<(Kind, String)> {
    if let Some(r) = realsense_role(topic) {
        return Some(r);
    }
    DRIVER_SUFFIXES.iter().find_map(|&(suffix, kind)| {
        let prefix = topic.strip_suffix(suffix)?;
        (prefix.is_empty() || prefix.starts_with('/')).then(|| (kind, camera_of(prefix)))
    })
}

/// The roles of the topics of one scene.
#[derive(Debug, Clone, Default)]
pub struct StreamMap {
    roles: BTreeMap<String, StreamRole>,
    /// Depth topics whose names say they are in the depth sensor's own frame.
    unregistered: BTreeSet<String>,
    /// Topics describing a depth sensor.
    sensor: BTreeMap<String, SensorTopic>,
    /// Notes for the user (topics passed over and why).
    pub notes: Vec<String>,
    /// The colour comes from zivid-ros (`…/color/image_color`): the fixed camera.
    fixed_camera: bool,
}

impl StreamMap {
    /// Resolve the roles of `topics` (every topic of the scene).
    #[must_use]
    pub fn resolve<'a>(topics: impl IntoIterator<Item = &'a str>, named: &TopicSettings) -> Self {
        let topics: BTreeSet<&str> = topics.into_iter().collect();
        let mut roles = BTreeMap::new();
        let mut notes = Vec::new();
        let mut unregistered = BTreeSet::new();
        let mut sensor = BTreeMap::new();
        for &t in &topics {
            let role = (|| {
                let ours = StreamRole::of_topic(t);
                if ours != StreamRole::Other {
                    return ours;
                }
                match driver_role(t) {
                    Some((Kind::Color, camera)) => StreamRole::ColorImage { camera },
                    Some((Kind::ColorCompressed, camera)) => {
                        let raw = t.strip_suffix("/compressed").unwrap_or(t);
                        if topics.contains(raw) {
                            notes.push(format!("`{t}` passed over: its raw sibling `{raw}` is used"));
                            StreamRole::Other
                        } else {
                            StreamRole::ColorImage { camera }
                        }
                    }
                    Some((Kind::Depth, camera)) => StreamRole::DepthImage { camera },
                    Some((Kind::RawDepth, camera)) => {
                        unregistered.insert(t.to_owned());
                        StreamRole::DepthImage { camera }
                    }
                    Some((Kind::ColorInfo, camera)) => StreamRole::ColorInfo { camera },
                    Some((Kind::DepthInfo, camera)) => StreamRole::DepthInfo { camera },
                    Some((Kind::Extrinsic, camera)) => {
                        sensor.insert(t.to_owned(), SensorTopic::DepthExtrinsic { camera });
                        StreamRole::Other
                    }
                    Some((Kind::DepthUnits, camera)) => {
                        sensor.insert(t.to_owned(), SensorTopic::DepthUnits { camera });
                        StreamRole::Other
                    }
                    None => StreamRole::Other,
                }
            })();
            roles.insert(t.to_owned(), role);
        }
        // Named topics win; their camera is `--camera-name`, else the
        // namespace of the named colour topic, else the one colour camera
        // the other rules found, so calibration, colour and depth of one
        // camera always share its name.
        let named_camera = named.camera.clone().unwrap_or_else(|| {
            let found: BTreeSet<String> = roles
                .iter()
                .filter(|(t, _)| named.color.as_deref() != Some(t.as_str()))
                .filter_map(|(_, r)| match r {
                    StreamRole::ColorImage { camera } => Some(camera.clone()),
                    _ => None,
                })
                .collect();
            match (&named.color, found.len()) {
                (Some(c), _) => {
                    driver_role(c).map_or_else(|| camera_of(c.rsplit_once('/').map_or("", |(p, _)| p)), |(_, cam)| cam)
                }
                (None, 1) => found.into_iter().next().expect("one"),
                (None, _) => "camera".to_owned(),
            }
        });
        for (t, make) in [
            (&named.color, StreamRole::ColorImage { camera: named_camera.clone() }),
            (&named.depth, StreamRole::DepthImage { camera: named_camera.clone() }),
            (&named.camera_info, StreamRole::ColorInfo { camera: named_camera.clone() }),
        ] {
            if let Some(t) = t {
                if topics.contains(t.as_str()) {
                    roles.insert(t.clone(), make);
                }
            }
        }
        // A named colour topic replaces the colour a rule found for the same camera.
        if named.color.as_ref().is_some_and(|c| topics.contains(c.as_str())) {
            for (t, r) in &mut roles {
                if named.color.as_deref() != Some(t.as_str())
                    && matches!(r, StreamRole::ColorImage { camera } if *camera == named_camera)
                {
                    *r = StreamRole::Other;
                }
            }
        }
        // An explicitly named topic missing from the scene is worth a note.
        for (what, t) in [("colour", &named.color), ("depth", &named.depth), ("calibration", &named.camera_info)] {
            if let Some(t) = t {
                if !topics.contains(t.as_str()) {
                    notes.push(format!("the {what} topic `{t}` named in the settings is not in this scene"));
                }
            }
        }
        // A camera with registered depth does not use its unregistered depth.
        let registered_cameras: BTreeSet<String> = roles
            .iter()
            .filter(|(t, _)| !unregistered.contains(*t))
            .filter_map(|(_, r)| match r {
                StreamRole::DepthImage { camera } => Some(camera.clone()),
                _ => None,
            })
            .collect();
        for t in &unregistered {
            if let Some(StreamRole::DepthImage { camera }) = roles.get(t) {
                if registered_cameras.contains(camera) {
                    notes.push(format!(
                        "`{t}` passed over: it is depth in the depth sensor's own frame, and camera `{camera}` has \
                         registered depth"
                    ));
                    roles.insert(t.clone(), StreamRole::Other);
                }
            }
        }
        unregistered.retain(|t| matches!(roles.get(t), Some(StreamRole::DepthImage { .. })));
        let fixed_camera = roles.iter().any(|(t, r)| {
            matches!(r, StreamRole::ColorImage { .. })
                && (t.ends_with("/color/image_color") || t.ends_with("/color/image_color/compressed"))
        });
        Self { roles, unregistered, sensor, notes, fixed_camera }
    }

    /// True when the topic's name says its depth is in the depth sensor's
    /// own frame (librealsense's `Depth_0`, realsense-ros' `depth/image_rect_raw`).
    #[must_use]
    pub fn unregistered_by_name(&self, topic: &str) -> bool {
        self.unregistered.contains(topic)
    }

    /// What a topic says of a depth sensor, if anything.
    #[must_use]
    pub fn sensor_topic(&self, topic: &str) -> Option<&SensorTopic> {
        self.sensor.get(topic)
    }

    /// The kind a scene without a `scene` record has: a sequence when it
    /// has registered depth and dynamic transforms (`/tf`) and its colour is
    /// not the fixed zivid-ros camera's; stills otherwise.
    #[must_use]
    pub fn implied_kind(&self) -> donkit_schemas::meta::SceneKind {
        let dynamic_tf = self.roles.values().any(|r| matches!(r, StreamRole::Tf));
        if self.has_depth() && dynamic_tf && !self.fixed_camera {
            donkit_schemas::meta::SceneKind::Sequence
        } else {
            donkit_schemas::meta::SceneKind::Stills
        }
    }

    /// The role of a topic.
    #[must_use]
    pub fn role(&self, topic: &str) -> StreamRole {
        self.roles.get(topic).cloned().unwrap_or(StreamRole::Other)
    }

    /// True if some topic is a colour image.
    #[must_use]
    pub fn has_color(&self) -> bool {
        self.roles.values().any(|r| matches!(r, StreamRole::ColorImage { .. }))
    }

    /// True if some topic is registered depth.
    #[must_use]
    pub fn has_depth(&self) -> bool {
        self.roles.values().any(|r| matches!(r, StreamRole::DepthImage { .. }))
    }

    /// True if some topic carries transforms.
    #[must_use]
    pub fn has_tf(&self) -> bool {
        self.roles.values().any(|r| matches!(r, StreamRole::Tf | StreamRole::TfStatic))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam(c: &str) -> String {
        c.to_owned()
    }

    #[test]
    fn driver_defaults_and_our_conventions() {
        let topics = [
            "/camera/camera/color/image_raw",
            "/camera/camera/color/image_raw/compressed",
            "/camera/camera/aligned_depth_to_color/image_raw",
            "/camera/camera/color/camera_info",
            "/color/image_color",
            "/depth/image",
            "/color/camera_info",
            "/wrist_camera/color/image",
            "/tf",
            "/tf_static",
            "/joint_states",
        ];
        let m = StreamMap::resolve(topics, &TopicSettings::default());
        assert_eq!(m.role("/camera/camera/color/image_raw"), StreamRole::ColorImage { camera: cam("camera/camera") });
        assert_eq!(m.role("/camera/camera/color/image_raw/compressed"), StreamRole::Other);
        assert_eq!(
            m.role("/camera/camera/aligned_depth_to_color/image_raw"),
            StreamRole::DepthImage { camera: cam("camera/camera") }
        );
        assert_eq!(m.role("/camera/camera/color/camera_info"), StreamRole::ColorInfo { camera: cam("camera/camera") });
        assert_eq!(m.role("/color/image_color"), StreamRole::ColorImage { camera: cam("camera") });
        assert_eq!(m.role("/depth/image"), StreamRole::DepthImage { camera: cam("camera") });
        assert_eq!(m.role("/color/camera_info"), StreamRole::ColorInfo { camera: cam("camera") });
        assert_eq!(m.role("/wrist_camera/color/image"), StreamRole::ColorImage { camera: cam("wrist_camera") });
        assert_eq!(m.role("/tf_static"), StreamRole::TfStatic);
        assert_eq!(m.role("/joint_states"), StreamRole::Other);
        assert!(m.has_color() && m.has_depth() && m.has_tf());
        assert_eq!(m.notes.len(), 1, "{:?}", m.notes);
        let realsense = ["/camera/camera/color/image_raw", "/camera/camera/aligned_depth_to_color/image_raw", "/tf"];
        let kind = |t: &[&str]| StreamMap::resolve(t.iter().copied(), &TopicSettings::default()).implied_kind();
        assert_eq!(kind(&realsense), donkit_schemas::meta::SceneKind::Sequence);
        assert_eq!(kind(&realsense[..2]), donkit_schemas::meta::SceneKind::Stills, "no /tf: a fixed camera");
        assert_eq!(kind(&["/color/image_color", "/depth/image", "/tf"]), donkit_schemas::meta::SceneKind::Stills);
    }

    #[test]
    fn compressed_alone_is_used_and_unregistered_depth_is_marked() {
        let m = StreamMap::resolve(
            ["/camera/camera/color/image_raw/compressed", "/camera/camera/depth/image_rect_raw"],
            &TopicSettings::default(),
        );
        assert!(m.has_color() && m.has_depth());
        assert_eq!(
            m.role("/camera/camera/depth/image_rect_raw"),
            StreamRole::DepthImage { camera: cam("camera/camera") }
        );
        assert!(m.unregistered_by_name("/camera/camera/depth/image_rect_raw"));
        // With aligned depth beside it, the unregistered stream is passed over.
        let m = StreamMap::resolve(
            [
                "/camera/camera/color/image_raw",
                "/camera/camera/depth/image_rect_raw",
                "/camera/camera/aligned_depth_to_color/image_raw",
            ],
            &TopicSettings::default(),
        );
        assert_eq!(m.role("/camera/camera/depth/image_rect_raw"), StreamRole::Other);
        assert!(!m.unregistered_by_name("/camera/camera/depth/image_rect_raw"));
        assert!(!m.unregistered_by_name("/camera/camera/aligned_depth_to_color/image_raw"));
        assert!(m.notes.iter().any(|n| n.contains("registered depth")), "{:?}", m.notes);
    }

    #[test]
    fn librealsense_layout() {
        let topics = [
            "/device_0/sensor_1/Color_0/image/data",
            "/device_0/sensor_1/Color_0/info/camera_info",
            "/device_0/sensor_0/Depth_0/image/data",
            "/device_0/sensor_0/Depth_0/info/camera_info",
            "/device_0/sensor_1/Color_0/tf/0",
            "/device_0/sensor_0/option/Depth Units/value",
            "/device_0/sensor_0/Depth_0/tf/0",
            "/device_0/sensor_0/option/Exposure/value",
            "/device_10/sensor_x/Color_0/image/data",
        ];
        let m = StreamMap::resolve(topics, &TopicSettings::default());
        let dev = || "device_0".to_owned();
        assert_eq!(m.role(topics[0]), StreamRole::ColorImage { camera: dev() });
        assert_eq!(m.role(topics[1]), StreamRole::ColorInfo { camera: dev() });
        assert_eq!(m.role(topics[2]), StreamRole::DepthImage { camera: dev() });
        assert_eq!(m.role(topics[3]), StreamRole::DepthInfo { camera: dev() });
        assert!(m.unregistered_by_name(topics[2]));
        assert_eq!(m.sensor_topic(topics[4]), Some(&SensorTopic::DepthExtrinsic { camera: dev() }));
        assert_eq!(m.sensor_topic(topics[5]), Some(&SensorTopic::DepthUnits { camera: dev() }));
        for t in &topics[4..] {
            assert_eq!(m.role(t), StreamRole::Other, "{t}");
        }
        for t in &topics[6..] {
            assert_eq!(m.sensor_topic(t), None, "{t}");
        }
        assert_eq!(m.implied_kind(), donkit_schemas::meta::SceneKind::Stills, "no /tf");
    }

    #[test]
    fn named_topics_win() {
        let named = TopicSettings {
            color: Some("/cam0/rgb".into()),
            depth: Some("/cam0/registered_depth".into()),
            camera_info: Some("/cam0/info".into()),
            camera: None,
        };
        let m = StreamMap::resolve(["/cam0/rgb", "/cam0/registered_depth", "/cam0/info", "/tf"], &named);
        assert_eq!(m.role("/cam0/rgb"), StreamRole::ColorImage { camera: cam("cam0") });
        assert_eq!(m.role("/cam0/registered_depth"), StreamRole::DepthImage { camera: cam("cam0") });
        assert_eq!(m.role("/cam0/info"), StreamRole::ColorInfo { camera: cam("cam0") });
        let m = StreamMap::resolve(["/x"], &named);
        assert_eq!(m.notes.len(), 3);
        // Only the calibration named: it joins the camera the colour rule found.
        let only_info = TopicSettings { camera_info: Some("/cam0/info".into()), ..TopicSettings::default() };
        let m = StreamMap::resolve(["/cam0/color/image_raw", "/cam0/info"], &only_info);
        assert_eq!(m.role("/cam0/color/image_raw"), StreamRole::ColorImage { camera: cam("cam0") });
        assert_eq!(m.role("/cam0/info"), StreamRole::ColorInfo { camera: cam("cam0") });
    }
}
