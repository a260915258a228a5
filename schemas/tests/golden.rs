//! Golden bytes of the on-wire encodings. A change here changes what every
//! recording holds: bump `RECORDING_FORMAT_VERSION` and say why.
//!
//! The hex strings were checked independently by decoding them with the
//! Python `foxglove-schemas-protobuf` classes (see the comment of each).

use donkit_schemas::calib::Intrinsics;
use donkit_schemas::geom::{Pose, Quat};
use donkit_schemas::meta::{SceneId, SceneKind, SceneRecord, SceneRole};
use donkit_schemas::msg::{self, MessageKind, RawImage};

fn hex(b: &[u8]) -> String {
    use std::fmt::Write;
    b.iter().fold(String::new(), |mut s, x| {
        write!(s, "{x:02x}").expect("writing to a String");
        s
    })
}

#[test]
fn raw_image_bytes() {
    // RawImage(timestamp=1.5 s, frame_id="cam", width=2, height=1, encoding="rgb8", step=6, data=010203040506)
    let m = RawImage {
        timestamp: Some(donkit_schemas::timestamp_from_ns(1_500_000_000)),
        frame_id: "cam".into(),
        width: 2,
        height: 1,
        encoding: "rgb8".into(),
        step: 6,
        data: vec![1, 2, 3, 4, 5, 6].into(),
    };
    assert_eq!(hex(&msg::encode(&m)), GOLDEN_RAW_IMAGE);
}

#[test]
fn calibration_bytes() {
    // Python: K = [2, 0, 1.5, 0, 2.5, 1, 0, 0, 1], 4x3, frame "cam", stamp 7 ns, plumb_bob, D = 0.
    let c = Intrinsics::new(4, 3, 2.0, 2.5, 1.5, 1.0).to_calibration("cam", 7);
    assert_eq!(hex(&msg::encode(&c)), GOLDEN_CALIBRATION);
}

#[test]
fn frame_transform_bytes() {
    // Python: one transform world -> flange at 2.000000001 s, t = (1, 2, 3), q = (w 1).
    let p = Pose::new(Quat { w: 1.0, x: 0.0, y: 0.0, z: 0.0 }, [1.0, 2.0, 3.0]);
    let t = msg::FrameTransforms { transforms: vec![p.to_frame_transform("world", "flange", 2_000_000_001)] };
    assert_eq!(hex(&msg::encode(&t)), GOLDEN_FRAME_TRANSFORMS);
}

#[test]
fn scene_record_keys_and_encodings() {
    let mut r = SceneRecord::new(SceneId::parse("bin-03").unwrap(), SceneKind::Stills);
    r.role = SceneRole::Holdout;
    let m = r.to_map();
    let pairs: Vec<String> = m.iter().map(|(k, v)| format!("{k}={v}")).collect();
    assert_eq!(pairs, ["id=bin-03", "kind=stills", "part=0", "role=holdout"]);
    assert_eq!(MessageKind::CameraCalibration.zenoh_encoding(), "application/protobuf;foxglove.CameraCalibration");
    assert_eq!(donkit_schemas::RECORDING_FORMAT_VERSION, 1);
}

const GOLDEN_RAW_IMAGE: &str =
    "0a0808011080cab5ee0115020000001d010000002204726762382d0600000032060102030405063a0363616d";
const GOLDEN_CALIBRATION: &str = "0a02100715040000001d030000002209706c756d625f626f622a2800000000000000000000000000000000000000000000000000000000000000000000000000000000324800000000000000400000000000000000000000000000f83f00000000000000000000000000000440000000000000f03f00000000000000000000000000000000000000000000f03f3a48000000000000f03f000000000000000000000000000000000000000000000000000000000000f03f000000000000000000000000000000000000000000000000000000000000f03f426000000000000000400000000000000000000000000000f83f000000000000000000000000000000000000000000000440000000000000f03f000000000000000000000000000000000000000000000000000000000000f03f00000000000000004a0363616d";
const GOLDEN_FRAME_TRANSFORMS: &str = "0a3d0a04080210011205776f726c641a06666c616e6765221b09000000000000f03f1100000000000000401900000000000008402a0921000000000000f03f";
