//! Thinning images for the live view: a raw image wider than the limit is
//! subsampled by a whole factor (nearest pixel, so depth keeps real values
//! and no edge gets a depth that no surface has), and the calibration next
//! to it is scaled by the same factor so that Foxglove's 3D panel still
//! projects it right. Protobuf and ROS 2 CDR messages come out in their own
//! encoding and schema. Compressed images pass unchanged (only their rate is
//! limited): decoding them to shrink them would cost the cell's CPU.

use crate::ingest::Encoding;
use bytes::Bytes;
use donkit_schemas::image::RawImageView;
use donkit_schemas::msg::{CameraCalibration, MessageKind, RawImage};
use donkit_schemas::ros2::{self, Ros2Type};
use prost::Message as _;

/// The whole factor that brings `width` to at most `max_width` (1 = unchanged).
#[must_use]
pub fn factor(width: u32, max_width: u32) -> u32 {
    if max_width == 0 || width <= max_width {
        1
    } else {
        width.div_ceil(max_width)
    }
}

/// Pixel `(f·i, f·j)` of `img` for every `(i, j)`: `⌈w/f⌉ × ⌈h/f⌉` pixels,
/// packed rows. `None` when the image does not validate (it is then sent as
/// it came).
#[must_use]
pub fn subsample(img: &RawImage, f: u32) -> Option<RawImage> {
    let view = RawImageView::new(img).ok()?;
    let bpp = view.encoding.bytes_per_pixel();
    let (w, h) = (view.width.div_ceil(f), view.height.div_ceil(f));
    let step = (w as usize).checked_mul(bpp)?;
    let mut data = Vec::with_capacity(step.checked_mul(h as usize)?);
    for j in 0..h {
        let row = view.row(j * f);
        for i in 0..w as usize {
            let at = i * f as usize * bpp;
            data.extend_from_slice(&row[at..at + bpp]);
        }
    }
    Some(RawImage { width: w, height: h, step: u32::try_from(step).ok()?, data: Bytes::from(data), ..img.clone() })
}

/// The calibration of an image subsampled by `f`: the first two rows of K and P
/// divided by `f` (pixel `i` of the new image is pixel `f·i` of the old one).
#[must_use]
pub fn scale_calibration(c: &CameraCalibration, f: u32) -> CameraCalibration {
    let s = 1.0 / f64::from(f);
    let mut out = c.clone();
    out.width = c.width.div_ceil(f);
    out.height = c.height.div_ceil(f);
    for k in out.k.iter_mut().take(6) {
        *k *= s;
    }
    for p in out.p.iter_mut().take(8) {
        *p *= s;
    }
    out
}

/// True for calibration messages (thinned with their image's width).
#[must_use]
pub fn is_calibration(enc: &Encoding) -> bool {
    match enc {
        Encoding::Foxglove(k) => *k == MessageKind::CameraCalibration,
        Encoding::Ros2(c) => Ros2Type::from_name(&c.ty) == Some(Ros2Type::CameraInfo),
        _ => false,
    }
}

/// The payload to send for a message of `enc`, thinned to `max_width`;
/// `None` when the message goes as it came.
#[must_use]
pub fn thin(enc: &Encoding, payload: &[u8], max_width: u32) -> Option<Vec<u8>> {
    match enc {
        Encoding::Foxglove(MessageKind::RawImage) => {
            let img = RawImage::decode(payload).ok()?;
            let f = factor(img.width, max_width);
            (f > 1).then(|| subsample(&img, f)).flatten().map(|s| s.encode_to_vec())
        }
        Encoding::Foxglove(MessageKind::CameraCalibration) => {
            let c = CameraCalibration::decode(payload).ok()?;
            let f = factor(c.width, max_width);
            (f > 1).then(|| scale_calibration(&c, f).encode_to_vec())
        }
        Encoding::Ros2(c) => match Ros2Type::from_name(&c.ty)? {
            Ros2Type::Image => {
                let img = ros2::decode_image(payload).ok()?;
                let f = factor(img.width, max_width);
                (f > 1).then(|| subsample(&img, f)).flatten().map(|s| ros2::encode_image(&s))
            }
            Ros2Type::CameraInfo => {
                let cal = ros2::decode_camera_info(payload).ok()?;
                let f = factor(cal.width, max_width);
                (f > 1).then(|| ros2::encode_camera_info(&scale_calibration(&cal, f)))
            }
            _ => None,
        },
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use donkit_schemas::calib::Intrinsics;

    fn image(w: u32, h: u32, encoding: &str, bpp: u32) -> RawImage {
        let data: Vec<u8> = (0..w * h * bpp).map(|i| (i % 251) as u8).collect();
        RawImage {
            width: w,
            height: h,
            step: w * bpp,
            encoding: encoding.into(),
            data: data.into(),
            ..RawImage::default()
        }
    }

    #[test]
    fn factors() {
        assert_eq!(factor(640, 640), 1);
        assert_eq!(factor(1280, 640), 2);
        assert_eq!(factor(1920, 640), 3);
        assert_eq!(factor(1944, 640), 4);
        assert_eq!(factor(1944, 0), 1);
    }

    #[test]
    fn subsampling_keeps_exact_pixels_of_every_encoding() {
        for (enc, bpp) in [("rgb8", 3), ("mono8", 1), ("16UC1", 2), ("32FC1", 4)] {
            let img = image(7, 5, enc, bpp);
            let s = subsample(&img, 3).unwrap();
            assert_eq!((s.width, s.height, s.step), (3, 2, 3 * bpp), "{enc}");
            let view = RawImageView::new(&s).unwrap();
            let orig = RawImageView::new(&img).unwrap();
            for j in 0..2 {
                for i in 0..3usize {
                    let b = bpp as usize;
                    assert_eq!(&view.row(j)[i * b..(i + 1) * b], &orig.row(j * 3)[i * 3 * b..(i * 3 + 1) * b], "{enc}");
                }
            }
        }
    }

    #[test]
    fn scaled_calibration_projects_onto_the_subsampled_pixel() {
        let k = Intrinsics::new(1280, 720, 910.0, 905.0, 641.3, 358.9);
        let cal = CameraCalibration {
            width: 1280,
            height: 720,
            k: vec![k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
            p: vec![k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            ..CameraCalibration::default()
        };
        let s = scale_calibration(&cal, 2);
        assert_eq!((s.width, s.height), (640, 360));
        // A point that lands on old pixel (800, 400) lands on new pixel (400, 200).
        let (x, z, y) = ((800.0 - k.cx) / k.fx, 1.0, (400.0 - k.cy) / k.fy);
        assert!((s.k[0] * x / z + s.k[2] - 400.0).abs() < 1e-9);
        assert!((s.k[4] * y / z + s.k[5] - 200.0).abs() < 1e-9);
        assert_eq!(s.k[8], 1.0);
        assert_eq!(s.p[10], 1.0);
    }

    #[test]
    fn thinning_goes_through_protobuf_and_cdr() {
        let img = image(1280, 4, "rgb8", 3);
        let small =
            RawImage::decode(&*thin(&Encoding::Foxglove(MessageKind::RawImage), &img.encode_to_vec(), 640).unwrap())
                .unwrap();
        assert_eq!((small.width, small.height), (640, 2));
        assert!(thin(&Encoding::Foxglove(MessageKind::RawImage), &img.encode_to_vec(), 1280).is_none());
        let cdr = ros2::encode_image(&img);
        let ch = std::sync::Arc::new(crate::ros2::Ros2Channel {
            ty: "sensor_msgs/msg/Image".into(),
            definition: String::new(),
            type_hash: None,
            qos_yaml: String::new(),
        });
        let out = ros2::decode_image(&thin(&Encoding::Ros2(ch), &cdr, 640).unwrap()).unwrap();
        assert_eq!((out.width, out.height, out.step), (640, 2, 1920));
        assert!(thin(&Encoding::Json, b"{}", 1).is_none());
    }
}
