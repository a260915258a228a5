//! ROS 2 message definitions as rosbag2 stores them in an MCAP schema
//! (encoding `ros2msg`): the root type's `.msg` text, then every
//! dependency not yet written, depth first, each after a line of 80 `=`
//! and `MSG: <pkg>/<Type>` (shared/design/ros2.md).
//!
//! The definitions the cell needs are part of this module, written from the
//! interface field lists of `ros2/common_interfaces` (comments left out);
//! other types come from `.msg` files the caller finds (a ROS install's
//! `share/<pkg>/msg/<Type>.msg`): this crate does no I/O, so [`definition`]
//! takes a lookup.

use thiserror::Error;

/// The `.msg` texts we carry, by `pkg/Type`.
pub const BUILTIN: [(&str, &str); 13] = [
    ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n"),
    ("std_msgs/Header", "builtin_interfaces/Time stamp\nstring frame_id\n"),
    (
        "sensor_msgs/Image",
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n",
    ),
    ("sensor_msgs/CompressedImage", "std_msgs/Header header\nstring format\nuint8[] data\n"),
    (
        "sensor_msgs/RegionOfInterest",
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n",
    ),
    (
        "sensor_msgs/CameraInfo",
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\n\
         float64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi\n",
    ),
    (
        "sensor_msgs/PointField",
        "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\nuint8 UINT32=6\n\
         uint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\nuint8 datatype\nuint32 count\n",
    ),
    (
        "sensor_msgs/PointCloud2",
        "std_msgs/Header header\nuint32 height\nuint32 width\nsensor_msgs/PointField[] fields\nbool is_bigendian\n\
         uint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
    ),
    ("tf2_msgs/TFMessage", "geometry_msgs/TransformStamped[] transforms\n"),
    (
        "geometry_msgs/TransformStamped",
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n",
    ),
    ("geometry_msgs/Transform", "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"),
    ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n"),
    ("geometry_msgs/Quaternion", "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"),
];

/// The ROS 2 type hashes (RIHS01, Jazzy) of the types we carry, as
/// rosbag2 writes them in the channel's `topic_type_hash`.
pub const TYPE_HASHES: [(&str, &str); 5] = [
    ("sensor_msgs/msg/Image", "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"),
    ("sensor_msgs/msg/CompressedImage", "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a"),
    ("sensor_msgs/msg/CameraInfo", "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275"),
    ("sensor_msgs/msg/PointCloud2", "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5"),
    ("tf2_msgs/msg/TFMessage", "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"),
];

/// A definition that cannot be put together.
#[derive(Debug, Clone, Error, PartialEq, Eq)]
pub enum MsgDefError {
    /// No `.msg` text for a type.
    #[error("no message definition for `{ty}`{}: give the directory of its .msg files (a ROS install's share/) in `ros2.msg_path`", if .needed_by.is_empty() { String::new() } else { format!(" (needed by `{}`)", .needed_by) })]
    Missing {
        /// The type, `pkg/Type`.
        ty: String,
        /// The type whose field needs it (empty for the root).
        needed_by: String,
    },
    /// A type name that is not `pkg/Type` or `pkg/msg/Type`.
    #[error("`{ty}` is not a message type name (pkg/msg/Type)")]
    BadName {
        /// The name.
        ty: String,
    },
}

const PRIMITIVES: [&str; 17] = [
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64",
    "uint64", "string", "wstring", "float", "double",
];

/// `pkg/Type` of `pkg/msg/Type` or `pkg/Type` (`pkg/action/Type` and
/// `pkg/srv/Type` stay as they are).
pub fn short_name(ty: &str) -> Result<String, MsgDefError> {
    let parts: Vec<&str> = ty.split('/').collect();
    match parts.as_slice() {
        [pkg, "msg", t] | [pkg, t] if !pkg.is_empty() && !t.is_empty() => Ok(format!("{pkg}/{t}")),
        // Messages generated from actions and services (feedback, goal status)
        // have no .msg file of their own: named in full, and found by no lookup.
        [pkg, "action" | "srv", t] if !pkg.is_empty() && !t.is_empty() => Ok(ty.to_owned()),
        _ => Err(MsgDefError::BadName { ty: ty.to_owned() }),
    }
}

/// The `.msg` text we carry for `pkg/Type`, if any.
#[must_use]
pub fn builtin(short: &str) -> Option<&'static str> {
    BUILTIN.iter().find(|(n, _)| *n == short).map(|(_, t)| *t)
}

/// The RIHS01 hash we know for `pkg/msg/Type`, if any.
#[must_use]
pub fn type_hash(ty: &str) -> Option<&'static str> {
    TYPE_HASHES.iter().find(|(n, _)| *n == ty).map(|(_, h)| *h)
}

/// The complex field types of a `.msg` text, as `pkg/Type` (types without a
/// package are in `pkg`, the package of the text).
fn dependencies(text: &str, pkg: &str) -> Vec<String> {
    let mut out = Vec::new();
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        let Some(ty) = line.split_whitespace().next() else { continue };
        if line.contains('=') && !line.contains(' ') {
            continue;
        }
        // Strip array and bound suffixes: `T[]`, `T[9]`, `T[<=9]`, `string<=8`.
        let base = ty.split(['[', '<']).next().unwrap_or(ty);
        if PRIMITIVES.contains(&base) {
            continue;
        }
        let full = if base.contains('/') {
            base.to_owned()
        } else if base == "Header" {
            "std_msgs/Header".into()
        } else {
            format!("{pkg}/{base}")
        };
        let full = full.replace("/msg/", "/");
        if !out.contains(&full) {
            out.push(full);
        }
    }
    out
}

/// Write the dependencies of `t` (text `text`) not yet written, depth first, in field order.
fn visit(
    t: &str,
    text: &str,
    written: &mut Vec<String>,
    out: &mut String,
    text_of: &dyn Fn(&str, &str) -> Result<String, MsgDefError>,
) -> Result<(), MsgDefError> {
    let pkg = t.split('/').next().unwrap_or("");
    for dep in dependencies(text, pkg) {
        if written.contains(&dep) {
            continue;
        }
        let dt = text_of(&dep, t)?;
        written.push(dep.clone());
        out.push_str(&"=".repeat(80));
        out.push_str("\nMSG: ");
        out.push_str(&dep);
        out.push('\n');
        out.push_str(dt.trim_end());
        out.push('\n');
        visit(&dep, &dt, written, out, text_of)?;
    }
    Ok(())
}

/// The full definition of `ty` (`pkg/msg/Type`), with `lookup` giving the
/// `.msg` text of a `pkg/Type` that [`BUILTIN`] does not have.
pub fn definition(ty: &str, lookup: &dyn Fn(&str) -> Option<String>) -> Result<String, MsgDefError> {
    let root = short_name(ty)?;
    let text_of = |t: &str, needed_by: &str| -> Result<String, MsgDefError> {
        builtin(t)
            .map(str::to_owned)
            .or_else(|| lookup(t))
            .ok_or_else(|| MsgDefError::Missing { ty: t.to_owned(), needed_by: needed_by.to_owned() })
    };
    let root_text = text_of(&root, "")?;
    let mut out = root_text.trim_end().to_owned();
    out.push('\n');
    let mut written = vec![root.clone()];
    visit(&root, &root_text, &mut written, &mut out, &text_of)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_info_is_composed_depth_first_like_rosbag2() {
        let d = definition("sensor_msgs/msg/CameraInfo", &|_| None).unwrap();
        let sep = format!("\n{}\n", "=".repeat(80));
        let parts: Vec<&str> = d.split(&sep).collect();
        assert_eq!(parts.len(), 4, "{d}");
        assert!(parts[0].starts_with("std_msgs/Header header\nuint32 height"));
        assert!(parts[1].starts_with("MSG: std_msgs/Header\n"));
        assert!(parts[2].starts_with("MSG: builtin_interfaces/Time\n"));
        assert!(parts[3].starts_with("MSG: sensor_msgs/RegionOfInterest\n"));
        let tf = definition("tf2_msgs/msg/TFMessage", &|_| None).unwrap();
        for t in [
            "geometry_msgs/TransformStamped",
            "std_msgs/Header",
            "builtin_interfaces/Time",
            "geometry_msgs/Transform",
            "geometry_msgs/Vector3",
            "geometry_msgs/Quaternion",
        ] {
            assert_eq!(tf.matches(&format!("MSG: {t}\n")).count(), 1, "{t} once in\n{tf}");
        }
    }

    #[test]
    fn other_types_come_from_the_lookup_or_are_refused_by_name() {
        let e = definition("my_pkg/msg/Grip", &|_| None).unwrap_err();
        assert_eq!(e, MsgDefError::Missing { ty: "my_pkg/Grip".into(), needed_by: String::new() });
        let look = |t: &str| match t {
            "my_pkg/Grip" => Some("std_msgs/Header header\nForce force\nfloat64[] widths\n".to_owned()),
            "my_pkg/Force" => Some("float64 newtons\n".to_owned()),
            _ => None,
        };
        let d = definition("my_pkg/msg/Grip", &look).unwrap();
        assert!(d.contains("MSG: my_pkg/Force\nfloat64 newtons") && d.contains("MSG: builtin_interfaces/Time"), "{d}");
        let e =
            definition("my_pkg/msg/Grip", &|t| (t == "my_pkg/Grip").then(|| "Force force\n".to_owned())).unwrap_err();
        assert!(e.to_string().contains("`my_pkg/Force` (needed by `my_pkg/Grip`)"), "{e}");
        assert!(matches!(short_name("Image"), Err(MsgDefError::BadName { .. })));
    }
}
