//! ROS 2 sources: the cell's drivers reaching Zenoh through rmw_zenoh or
//! zenoh-bridge-ros2dds (shared/design/ros2.md).
//!
//! Topics and types are discovered from the middleware's liveliness
//! tokens; for every publisher of a wanted topic the recorder declares a
//! subscriber (an advanced one with history and late-publisher detection,
//! so transient-local topics such as `/tf_static` reach a late joiner) and,
//! under rmw_zenoh, a subscriber token of its own, so drivers that publish
//! only while subscribed (zivid-ros) start publishing. Payloads pass through
//! untouched; the channels are what rosbag2's MCAP storage writes.

use donkit_schemas::ros2::msgdef::{self, MsgDefError};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

/// How a source reaches Zenoh.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Ros2Style {
    /// ROS 2's Zenoh middleware.
    RmwZenoh,
    /// zenoh-bridge-ros2dds next to a DDS middleware.
    Bridge,
}

/// One ROS 2 source.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2Source {
    /// rmw_zenoh or bridge.
    pub style: Ros2Style,
    /// ROS domain id (rmw_zenoh).
    #[serde(default)]
    pub domain: u32,
    /// The bridge's `namespace` setting (its keys start with it).
    #[serde(default)]
    pub namespace: String,
    /// ROS topics to record: exact names, `/prefix/**`, or `**` for all.
    #[serde(default = "all_topics")]
    pub topics: Vec<String>,
}

fn all_topics() -> Vec<String> {
    vec!["**".into()]
}

/// The ROS 2 part of the settings (`[ros2]`).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ros2Settings {
    /// Directories searched for `<pkg>/msg/<Type>.msg` (a ROS install's
    /// `share/`), for types beyond the ones the project carries.
    pub msg_path: Vec<PathBuf>,
    /// The sources (`[[ros2.source]]`).
    pub source: Vec<Ros2Source>,
}

impl Ros2Settings {
    /// One source of `style` (domain 0, no namespace) taking every topic, or
    /// none: how the demo and the tests run the simulated cell.
    #[must_use]
    pub fn all_topics(style: Option<Ros2Style>) -> Self {
        Self {
            msg_path: Vec::new(),
            source: style
                .map(|style| Ros2Source { style, domain: 0, namespace: String::new(), topics: vec!["**".into()] })
                .into_iter()
                .collect(),
        }
    }
}

/// True when `topic` is one of `patterns`.
#[must_use]
pub fn wanted(patterns: &[String], topic: &str) -> bool {
    patterns.iter().any(|p| {
        p == "**" || p == topic || p.strip_suffix("/**").is_some_and(|pre| topic.starts_with(&format!("{pre}/")))
    })
}

/// A recorded ROS 2 channel: its type, definition, hash and QoS.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Ros2Channel {
    /// `pkg/msg/Type`.
    pub ty: String,
    /// The full `ros2msg` definition.
    pub definition: String,
    /// RIHS01 type hash, when known.
    pub type_hash: Option<String>,
    /// `offered_qos_profiles` YAML.
    pub qos_yaml: String,
}

/// `offered_qos_profiles` of one publisher (rosbag2's v9 YAML with names).
#[must_use]
pub fn qos_yaml(reliable: bool, transient_local: bool, depth: u32) -> String {
    let inf = "\n    sec: 9223372036\n    nsec: 854775807";
    format!(
        "- history: keep_last\n  depth: {depth}\n  reliability: {}\n  durability: {}\n  deadline:{inf}\n  lifespan:{inf}\n  liveliness: automatic\n  liveliness_lease_duration:{inf}\n  avoid_ros_namespace_conventions: false",
        if reliable { "reliable" } else { "best_effort" },
        if transient_local { "transient_local" } else { "volatile" },
    )
}

/// (reliable, transient local, depth) of an rmw_zenoh QoS field
/// `rel:dur:hist,depth:…` (empty fields are the defaults: reliable,
/// volatile, keep last 42).
#[must_use]
pub fn parse_rmw_qos(q: &str) -> (bool, bool, u32) {
    let mut f = q.split(':');
    let rel = f.next().unwrap_or("");
    let dur = f.next().unwrap_or("");
    let depth = f.next().and_then(|h| h.split(',').nth(1)).and_then(|d| d.parse().ok()).unwrap_or(42);
    (rel != "2", dur == "1", depth)
}

/// (reliable, transient local, depth) of a zenoh-bridge-ros2dds QoS field
/// `<keyless>:<reliability>:<durability>:<history>,<depth>[:<user data>]`
/// (DDS enums: reliability 0 best effort, 1 reliable; durability 1 transient
/// local; empty fields are the defaults). Without one, the topics ROS latches
/// (`/tf_static`) are taken as transient local.
#[must_use]
pub fn parse_bridge_qos(q: &str, topic: &str) -> (bool, bool, u32) {
    if q.is_empty() {
        let latched = topic == "/tf_static" || topic.ends_with("/tf_static");
        return (true, latched, if latched { 1 } else { 10 });
    }
    let f: Vec<&str> = q.split(':').collect();
    let reliable = f.get(1).is_none_or(|r| *r != "0");
    let transient = f.get(2) == Some(&"1");
    let depth = f.get(3).and_then(|h| h.split(',').nth(1)).and_then(|d| d.parse().ok()).unwrap_or(1);
    (reliable, transient, depth)
}

/// Message definitions by type: the ones we carry, then `msg_path`; each
/// put together once.
#[derive(Debug, Default)]
pub struct Definitions {
    msg_path: Vec<PathBuf>,
    cache: Mutex<HashMap<String, Result<Arc<str>, MsgDefError>>>,
}

impl Definitions {
    /// Definitions searched in `msg_path` beyond the built-in ones.
    #[must_use]
    pub fn new(msg_path: Vec<PathBuf>) -> Self {
        Self { msg_path, cache: Mutex::new(HashMap::new()) }
    }

    fn lookup(&self, short: &str) -> Option<String> {
        let (pkg, ty) = short.split_once('/')?;
        self.msg_path
            .iter()
            .find_map(|d| std::fs::read_to_string(d.join(pkg).join("msg").join(format!("{ty}.msg"))).ok())
    }

    /// The definition of `ty`, or why there is none.
    pub fn get(&self, ty: &str) -> Result<Arc<str>, MsgDefError> {
        let mut c = self.cache.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        c.entry(ty.to_owned()).or_insert_with(|| msgdef::definition(ty, &|t| self.lookup(t)).map(Arc::from)).clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patterns_qos_and_definitions() {
        let p = vec!["/tf".to_owned(), "/camera/**".to_owned()];
        assert!(wanted(&p, "/tf") && wanted(&p, "/camera/camera/color/image_raw"));
        assert!(!wanted(&p, "/tf_static") && !wanted(&p, "/cameras"));
        assert!(wanted(&all_topics(), "/anything"));
        assert_eq!(parse_rmw_qos("1:1:1,1:,:,:,,"), (true, true, 1));
        assert_eq!(parse_rmw_qos("2:2:1,5:,:,:,,"), (false, false, 5));
        assert_eq!(parse_rmw_qos(""), (true, false, 42));
        assert_eq!(parse_bridge_qos(":1:1:0,1", "/robot_description"), (true, true, 1));
        assert_eq!(parse_bridge_qos(":0::0,5", "/camera/camera/color/camera_info"), (false, false, 5));
        assert_eq!(parse_bridge_qos("", "/tf_static"), (true, true, 1));
        let y = qos_yaml(true, true, 1);
        assert!(
            y.starts_with("- history: keep_last\n  depth: 1\n  reliability: reliable\n  durability: transient_local")
        );
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("my_pkg/msg")).unwrap();
        std::fs::write(dir.path().join("my_pkg/msg/Grip.msg"), "float64 width\n").unwrap();
        let d = Definitions::new(vec![dir.path().to_owned()]);
        assert_eq!(&*d.get("my_pkg/msg/Grip").unwrap(), "float64 width\n");
        assert!(d.get("sensor_msgs/msg/Image").unwrap().contains("MSG: std_msgs/Header"));
        let e = d.get("other_pkg/msg/Thing").unwrap_err().to_string();
        assert!(e.contains("`other_pkg/Thing`") && e.contains("msg_path"), "{e}");
    }
}
