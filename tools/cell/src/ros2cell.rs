//! The simulated cell as its ROS 2 drivers would publish it
//! (shared/design/ros2.md): realsense-ros names and encodings for the wrist
//! camera (`/camera/camera/color/image_raw` rgb8,
//! `/camera/camera/aligned_depth_to_color/image_raw` 16UC1 mm, the camera
//! infos), zivid-ros names for the bin camera (`/color/image_color` rgba8,
//! `/depth/image` 32FC1 metres with NaN holes, `/color/camera_info`), and
//! `/tf` and `/tf_static` as `tf2_msgs/msg/TFMessage` from the robot driver.
//! Payloads are CDR with the 4-byte encapsulation header.

use donkit_schemas::msg::{self, CameraCalibration, CompressedImage, FrameTransforms, MessageKind, RawImage};
use donkit_schemas::ros2::{self, Ros2Type};
use donkit_schemas::topics::{self, StreamRole, BIN_CAMERA, WRIST_CAMERA};
use donkit_sim::cell::{Payload, SimMessage};

/// The ROS 2 topic of one of our topics, with its type; `None` for streams
/// the drivers do not have (the bin camera's trigger stays in our conventions).
#[must_use]
pub fn ros_topic(topic: &str, payload: Payload) -> Option<(String, Ros2Type)> {
    let compressed = payload == Payload::Protobuf(MessageKind::CompressedImage);
    let image = if compressed { Ros2Type::CompressedImage } else { Ros2Type::Image };
    let (name, ty) = match StreamRole::of_topic(topic) {
        StreamRole::Tf => (topics::TF.to_owned(), Ros2Type::TfMessage),
        StreamRole::TfStatic => (topics::TF_STATIC.to_owned(), Ros2Type::TfMessage),
        StreamRole::ColorImage { camera } if camera == WRIST_CAMERA => {
            let t =
                if compressed { "/camera/camera/color/image_raw/compressed" } else { "/camera/camera/color/image_raw" };
            (t.to_owned(), image)
        }
        StreamRole::DepthImage { camera } if camera == WRIST_CAMERA => {
            ("/camera/camera/aligned_depth_to_color/image_raw".to_owned(), Ros2Type::Image)
        }
        StreamRole::ColorInfo { camera } if camera == WRIST_CAMERA => {
            ("/camera/camera/color/camera_info".to_owned(), Ros2Type::CameraInfo)
        }
        StreamRole::DepthInfo { camera } if camera == WRIST_CAMERA => {
            ("/camera/camera/aligned_depth_to_color/camera_info".to_owned(), Ros2Type::CameraInfo)
        }
        StreamRole::ColorImage { camera } if camera == BIN_CAMERA => {
            let t = if compressed { "/color/image_color/compressed" } else { "/color/image_color" };
            (t.to_owned(), image)
        }
        StreamRole::DepthImage { camera } if camera == BIN_CAMERA => ("/depth/image".to_owned(), Ros2Type::Image),
        StreamRole::ColorInfo { camera } if camera == BIN_CAMERA => {
            ("/color/camera_info".to_owned(), Ros2Type::CameraInfo)
        }
        StreamRole::DepthInfo { camera } if camera == BIN_CAMERA => {
            ("/depth/camera_info".to_owned(), Ros2Type::CameraInfo)
        }
        _ => return None,
    };
    Some((name, ty))
}

/// rgb8 → rgba8 (opaque), as zivid-ros publishes colour.
fn to_rgba8(m: &RawImage) -> RawImage {
    let (w, h) = (m.width as usize, m.height as usize);
    let mut data = Vec::with_capacity(w * h * 4);
    for v in 0..h {
        let row = &m.data[v * m.step as usize..v * m.step as usize + w * 3];
        for px in row.chunks_exact(3) {
            data.extend_from_slice(&[px[0], px[1], px[2], 255]);
        }
    }
    RawImage { encoding: "rgba8".into(), step: m.width * 4, data: data.into(), ..m.clone() }
}

/// 16UC1 millimetres → 32FC1 metres with NaN for no return, as zivid-ros publishes depth.
fn to_32fc1(m: &RawImage) -> RawImage {
    let (w, h) = (m.width as usize, m.height as usize);
    let mut data = Vec::with_capacity(w * h * 4);
    for v in 0..h {
        let row = &m.data[v * m.step as usize..v * m.step as usize + w * 2];
        for px in row.chunks_exact(2) {
            let mm = u16::from_le_bytes([px[0], px[1]]);
            let z = if mm == 0 { f32::NAN } else { f32::from(mm) / 1000.0 };
            data.extend_from_slice(&z.to_le_bytes());
        }
    }
    RawImage { encoding: "32FC1".into(), step: m.width * 4, data: data.into(), ..m.clone() }
}

/// One simulated message as its driver publishes it: (ROS topic, type, CDR).
#[must_use]
pub fn convert(m: &SimMessage) -> Option<(String, Ros2Type, Vec<u8>)> {
    let (name, ty) = ros_topic(&m.topic, m.payload)?;
    let zivid = !name.starts_with("/camera/") && name != topics::TF && name != topics::TF_STATIC;
    let cdr = match m.payload {
        Payload::Protobuf(MessageKind::RawImage) => {
            let img: RawImage = msg::decode(MessageKind::RawImage, &m.data).ok()?;
            let img = match (zivid, img.encoding.as_str()) {
                (true, "rgb8") => to_rgba8(&img),
                (true, "16UC1") => to_32fc1(&img),
                _ => img,
            };
            ros2::encode_image(&img)
        }
        Payload::Protobuf(MessageKind::CompressedImage) => {
            let img: CompressedImage = msg::decode(MessageKind::CompressedImage, &m.data).ok()?;
            ros2::encode_compressed_image(&img)
        }
        Payload::Protobuf(MessageKind::CameraCalibration) => {
            let c: CameraCalibration = msg::decode(MessageKind::CameraCalibration, &m.data).ok()?;
            ros2::encode_camera_info(&c)
        }
        Payload::Protobuf(MessageKind::FrameTransforms) => {
            let t: FrameTransforms = msg::decode(MessageKind::FrameTransforms, &m.data).ok()?;
            ros2::encode_tf(&t)
        }
        _ => return None,
    };
    Some((name, ty, cdr))
}

#[cfg(test)]
mod tests {
    use super::*;
    use donkit_sim::cell::{CellSettings, SceneSpec, SimScene};

    #[test]
    fn every_camera_and_tf_message_has_a_driver_topic() {
        let mut c = CellSettings::default();
        c.wrist.intrinsics = donkit_schemas::calib::Intrinsics::new(16, 12, 15.0, 15.0, 7.5, 5.5);
        c.bin.intrinsics = donkit_schemas::calib::Intrinsics::new(16, 10, 15.0, 15.0, 7.5, 4.5);
        let seq = SimScene::new(&c, &SceneSpec::sequence("s", donkit_sim::motion::PathKind::Orbit, 2, 1));
        let stills = SimScene::new(&c, &SceneSpec::stills("b", 2, 1));
        let mut seen = std::collections::BTreeMap::new();
        for m in seq.messages().chain(stills.messages()) {
            match convert(&m) {
                Some((t, ty, cdr)) => {
                    assert_eq!(&cdr[..4], &[0, 1, 0, 0]);
                    if ty == Ros2Type::Image {
                        let img = ros2::decode_image(&cdr).unwrap();
                        donkit_schemas::image::RawImageView::new(&img).unwrap();
                        seen.insert(t, img.encoding);
                    } else {
                        seen.insert(t, ty.name().to_owned());
                    }
                }
                None => assert!(m.topic.ends_with("/trigger"), "{}", m.topic),
            }
        }
        assert_eq!(seen["/camera/camera/color/image_raw"], "rgb8");
        assert_eq!(seen["/camera/camera/aligned_depth_to_color/image_raw"], "16UC1");
        assert_eq!(seen["/color/image_color"], "rgba8");
        assert_eq!(seen["/depth/image"], "32FC1");
        assert!(seen.contains_key("/tf") && seen.contains_key("/tf_static") && seen.contains_key("/color/camera_info"));
    }
}
