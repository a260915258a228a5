//! A scene's depth streams: what unit their samples are in, and whether
//! each is registered into its colour camera before anything uses it
//! (sensors.md). The scan decides once per stream; shards, the tables'
//! spill and through them the Python package all take a frame's depth
//! through [`DepthStream::colour_depth`], so every consumer sees the same
//! colour-camera depth.
//!
//! **How registration is decided** (`depth.register = auto`): a stream is
//! registered when the recording shows it is not in the colour camera's
//! frame:
//! - its topic says so (librealsense's `Depth_0`, realsense-ros'
//!   `…/depth/image_rect_raw` or `…/depth/image_raw`);
//! - its own calibration differs from the colour camera's (size, K, D);
//! - its depth→colour extrinsic is not the identity: librealsense's
//!   `…/Color_0/tf/0`, or the transform tree between the depth image's
//!   `frame_id` and the colour image's.
//!
//! Registration needs the depth camera's calibration and an extrinsic;
//! missing either is an error naming the topic, never a silent guess.
//! `always` registers every depth stream (its own calibration required);
//! `never` takes depth as registered.

#![allow(clippy::cast_possible_truncation, reason = "depth in metres is stored as f32, as 32FC1 holds it")]

use crate::calib::Calib;
use crate::geometric::{Depth, DepthValues};
use crate::register::{register, Registration};
use donkit_format::manifest::{DepthCameraRecord, DepthStreamRecord};
use donkit_format::settings::{DepthSettings, RegisterDepth};
use donkit_schemas::geom::Pose;
use donkit_schemas::image::{DepthUnit, DepthView, PixelEncoding};

/// One millimetre, the unit of `16UC1` (REP 118).
const MM: f64 = 1e-3;

/// How one depth topic of a scene is read.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthStream {
    /// The topic.
    pub topic: String,
    /// The colour camera it pairs with.
    pub camera: String,
    /// The `frame_id` of its images.
    pub frame_id: String,
    /// Its encoding.
    pub encoding: PixelEncoding,
    /// Metres per stored sample of a 16-bit encoding (1 for `32FC1`).
    pub unit_m: f64,
    /// Where the unit came from (`encoding`, `setting`, or a topic).
    pub unit_from: String,
    /// Registered into the colour camera before use.
    pub register: bool,
    /// Why it is (or is not) registered.
    pub reason: String,
    /// The depth camera's calibration (registered streams).
    pub depth_calib: Option<Calib>,
    /// `color_from_depth` (registered streams).
    pub color_from_depth: Pose,
    /// Where the extrinsic came from.
    pub extrinsic_from: Option<String>,
}

/// What the scan saw of one depth topic and its sensor.
#[derive(Debug, Clone)]
pub struct DepthFacts<'a> {
    /// The topic.
    pub topic: &'a str,
    /// Its camera.
    pub camera: &'a str,
    /// The `frame_id` of its first image.
    pub frame_id: &'a str,
    /// Its encoding.
    pub encoding: PixelEncoding,
    /// The size of its first image.
    pub size: (u32, u32),
    /// The topic's name says the depth is in the depth sensor's frame.
    pub unregistered_by_name: bool,
    /// The depth camera's calibration, if the scene has one.
    pub depth_calib: Option<&'a Calib>,
    /// The colour camera's calibration, if the scene has one.
    pub color_calib: Option<&'a Calib>,
    /// The colour images' `frame_id`.
    pub color_frame_id: Option<&'a str>,
    /// The colour images' size.
    pub color_size: Option<(u32, u32)>,
    /// librealsense's extrinsic: (topic, `color_from_depth`).
    pub extrinsic_topic: Option<(&'a str, Pose)>,
    /// The transform tree's `color_from_depth`, when the frames differ and
    /// the tree joins them (Err: why not).
    pub extrinsic_tf: Option<Result<Pose, String>>,
    /// librealsense's depth unit: (topic, metres per unit).
    pub unit_topic: Option<(&'a str, f64)>,
}

fn is_identity(p: &Pose) -> bool {
    p.translation.iter().all(|t| t.abs() < 1e-9) && (p.rotation.w.abs() - 1.0).abs() < 1e-12
}

fn same_camera(a: &Calib, b: &Calib) -> bool {
    a.width == b.width && a.height == b.height && a.k == b.k && a.d == b.d
}

/// The shortest decimal of an `f32` as `f64` (0.001 stays 0.001).
#[must_use]
pub fn f32_decimal(v: f32) -> f64 {
    format!("{v}").parse().unwrap_or(f64::from(v))
}

impl DepthStream {
    /// Decide how a depth topic is read. Errors say what is missing.
    pub fn decide(f: &DepthFacts<'_>, s: &DepthSettings) -> Result<Self, String> {
        let sixteen = matches!(f.encoding, PixelEncoding::Depth16UC1 | PixelEncoding::Mono16);
        let (unit_m, unit_from) = match (sixteen, s.unit_m, f.unit_topic) {
            (false, _, _) => (1.0, "encoding".to_owned()),
            (true, Some(u), _) => (u, "setting".to_owned()),
            (true, None, Some((t, u))) => (u, t.to_owned()),
            (true, None, None) => (MM, "encoding".to_owned()),
        };
        // The evidence that the depth is not in the colour camera's frame.
        let mut why = Vec::new();
        if f.unregistered_by_name {
            why.push(format!("the topic `{}` is depth in the depth sensor's own frame", f.topic));
        }
        let resized = f.color_size.filter(|&c| c != f.size);
        if let Some((w, h)) = resized {
            why.push(format!("the depth is {}×{}, the colour {w}×{h}", f.size.0, f.size.1));
        }
        if let (Some(c), Some(d), None) = (f.color_calib, f.depth_calib, resized) {
            if !same_camera(d, c) {
                why.push("the depth camera's calibration differs from the colour camera's".to_owned());
            }
        }
        let extrinsic = match (&f.extrinsic_topic, &f.extrinsic_tf) {
            (Some((t, p)), _) => Some((*p, (*t).to_owned())),
            (None, Some(Ok(p))) => {
                Some((*p, format!("transform tree: {} ← {}", f.color_frame_id.unwrap_or("?"), f.frame_id)))
            }
            _ => None,
        };
        if let Some((p, from)) = &extrinsic {
            if !is_identity(p) {
                why.push(format!("the depth→colour extrinsic ({from}) is not the identity"));
            }
        }
        let register = match s.register {
            RegisterDepth::Never => false,
            RegisterDepth::Always => true,
            RegisterDepth::Auto => !why.is_empty(),
        };
        let reason = match (s.register, register) {
            (RegisterDepth::Never, _) => "depth.register = never: taken as registered".to_owned(),
            (RegisterDepth::Always, _) => "depth.register = always".to_owned(),
            (RegisterDepth::Auto, true) => why.join("; "),
            (RegisterDepth::Auto, false) => "already in the colour camera's frame".to_owned(),
        };
        let mut out = Self {
            topic: f.topic.to_owned(),
            camera: f.camera.to_owned(),
            frame_id: f.frame_id.to_owned(),
            encoding: f.encoding,
            unit_m,
            unit_from,
            register,
            reason,
            depth_calib: None,
            color_from_depth: Pose::IDENTITY,
            extrinsic_from: None,
        };
        if !register {
            return Ok(out);
        }
        let Some(d) = f.depth_calib else {
            return Err(format!(
                "depth needs registering into the colour camera ({}), but the scene has no calibration of the depth \
                 camera (its camera_info topic: …/depth/camera_info, librealsense's …/Depth_0/info/camera_info)",
                out.reason
            ));
        };
        if f.color_calib.is_none() {
            return Err(format!(
                "depth needs registering into the colour camera ({}), but the scene has no calibration of camera `{}`",
                out.reason, f.camera
            ));
        }
        let frames_differ = f.color_frame_id.is_some_and(|c| c != f.frame_id);
        let (pose, from) = match extrinsic {
            Some(e) => (e.0, Some(e.1)),
            None if frames_differ || f.unregistered_by_name => {
                let tf = match &f.extrinsic_tf {
                    Some(Err(e)) => format!(": {e}"),
                    _ => String::new(),
                };
                return Err(format!(
                    "depth needs registering into the colour camera ({}), but no depth→colour extrinsic was found: \
                     neither librealsense's …/Color_0/tf/0 nor a transform from `{}` to `{}`{tf}",
                    out.reason,
                    f.frame_id,
                    f.color_frame_id.unwrap_or("(no colour frame)")
                ));
            }
            None => (Pose::IDENTITY, Some("identity: depth and colour share the frame `{}`".replace("{}", f.frame_id))),
        };
        out.depth_calib = Some(d.clone());
        out.color_from_depth = pose;
        out.extrinsic_from = from;
        // The lens models are checked now, not per frame.
        d.intrinsics().map_err(|e| format!("the depth camera's calibration: {e}"))?;
        Ok(out)
    }

    /// The registration into the colour camera of calibration `color`.
    pub fn registration(&self, color: &Calib) -> Result<Registration, String> {
        let depth = self.depth_calib.as_ref().ok_or("no depth camera calibration")?;
        Ok(Registration {
            depth: depth.intrinsics().map_err(|e| format!("the depth camera's calibration: {e}"))?,
            color: color.intrinsics().map_err(|e| format!("the colour camera's calibration: {e}"))?,
            color_from_depth: self.color_from_depth,
        })
    }

    /// How far a frame's registered edges may lie from the silhouettes
    /// (`crate::register::edge_margin_px`); 0 for depth registered already.
    #[must_use]
    pub fn edge_margin_px(&self, color: Option<&Calib>) -> u32 {
        match (self.register, color.map(|c| self.registration(c))) {
            (true, Some(Ok(r))) => crate::register::edge_margin_px(&r),
            _ => 0,
        }
    }

    /// True when a frame's samples are stored as they are: registered
    /// already and in the encoding's own unit.
    #[must_use]
    pub fn passes_through(&self) -> bool {
        !self.register && (self.unit_m == MM || self.encoding == PixelEncoding::Depth32FC1)
    }

    /// A frame's depth in the colour camera, in millimetres when its unit is
    /// 1 mm and metres otherwise; `None` when it [passes
    /// through](Self::passes_through) (the message's own samples are it).
    pub fn colour_depth(&self, d: &DepthView<'_>, color: Option<&Calib>) -> Result<Option<Depth>, String> {
        if self.passes_through() {
            return Ok(None);
        }
        let (w, h) = (d.width(), d.height());
        let native = match d.unit {
            DepthUnit::Metres => Depth::metres(w, h, d.to_metres()),
            DepthUnit::Millimetres if self.unit_m == MM => {
                let packed = d.packed_native();
                Depth::millimetres(w, h, packed.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect())
            }
            DepthUnit::Millimetres => {
                let packed = d.packed_native();
                let unit = self.unit_m;
                Depth::metres(
                    w,
                    h,
                    packed
                        .chunks_exact(2)
                        .map(|c| match u16::from_le_bytes([c[0], c[1]]) {
                            0 => f32::NAN,
                            v => (f64::from(v) * unit) as f32,
                        })
                        .collect(),
                )
            }
        };
        if !self.register {
            return Ok(Some(native));
        }
        let color = color.ok_or_else(|| format!("camera `{}` has no calibration to register into", self.camera))?;
        let r = self.registration(color)?;
        if (w, h) != (r.depth.width, r.depth.height) {
            return Err(format!(
                "depth image {w}×{h}, but the depth camera's calibration is {}×{}",
                r.depth.width, r.depth.height
            ));
        }
        Ok(Some(register(&native, &r)))
    }

    /// What the manifest records of this stream, if anything differs from
    /// depth in its encoding's unit and already registered.
    #[must_use]
    pub fn record(&self) -> Option<DepthStreamRecord> {
        if self.unit_from == "encoding" && !self.register {
            return None;
        }
        let p = &self.color_from_depth;
        Some(DepthStreamRecord {
            topic: self.topic.clone(),
            camera: self.camera.clone(),
            encoding: self.encoding.as_str().to_owned(),
            unit_m: self.unit_m,
            unit_from: self.unit_from.clone(),
            registered: self.register,
            registration: self.reason.clone(),
            depth_camera: self.depth_calib.as_ref().map(|c| DepthCameraRecord {
                width: c.width,
                height: c.height,
                k: c.k,
                d: c.d.clone(),
                model: c.model.clone(),
            }),
            color_from_depth: self.register.then(|| {
                let q = p.rotation;
                [p.translation[0], p.translation[1], p.translation[2], q.x, q.y, q.z, q.w]
            }),
            extrinsic_from: self.extrinsic_from.clone(),
        })
    }
}

/// A depth image's samples as `depth.npy` stores them: `<u2` millimetres
/// or `<f4` metres, little-endian, row-major.
#[must_use]
pub fn packed_samples(d: &Depth) -> (DepthUnit, Vec<u8>) {
    match &d.values {
        DepthValues::Millimetres(v) => (DepthUnit::Millimetres, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
        DepthValues::Metres(v) => (DepthUnit::Metres, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn calib(w: u32, h: u32, f: f64) -> Calib {
        Calib {
            stamp_ns: 0,
            k: [f, 0.0, f64::from(w) / 2.0, 0.0, f, f64::from(h) / 2.0, 0.0, 0.0, 1.0],
            d: vec![0.0; 5],
            model: "plumb_bob".into(),
            width: w,
            height: h,
        }
    }

    fn facts<'a>(depth: &'a Calib, color: &'a Calib) -> DepthFacts<'a> {
        DepthFacts {
            topic: "/cam/depth/image",
            camera: "cam",
            frame_id: "cam_optical",
            encoding: PixelEncoding::Depth16UC1,
            size: (depth.width, depth.height),
            unregistered_by_name: false,
            depth_calib: Some(depth),
            color_calib: Some(color),
            color_frame_id: Some("cam_optical"),
            color_size: Some((color.width, color.height)),
            extrinsic_topic: None,
            extrinsic_tf: None,
            unit_topic: None,
        }
    }

    #[test]
    fn registered_depth_passes_through() {
        let c = calib(64, 48, 50.0);
        let s = DepthStream::decide(&facts(&c, &c), &DepthSettings::default()).unwrap();
        assert!(!s.register && s.passes_through() && s.record().is_none(), "{s:?}");
    }

    #[test]
    fn each_sign_of_an_unregistered_stream_is_named() {
        let (c, d) = (calib(64, 48, 50.0), calib(80, 48, 40.0));
        let s = DepthStream::decide(&facts(&d, &c), &DepthSettings::default()).unwrap();
        assert!(s.register && s.reason.contains("80×48"), "{}", s.reason);
        assert_eq!(s.extrinsic_from.as_deref(), Some("identity: depth and colour share the frame `cam_optical`"));
        // Same size, other intrinsics.
        let d2 = calib(64, 48, 45.0);
        let s = DepthStream::decide(&facts(&d2, &c), &DepthSettings::default()).unwrap();
        assert!(s.register && s.reason.contains("calibration differs"), "{}", s.reason);
        // Only the extrinsic differs.
        let mut f = facts(&c, &c);
        f.extrinsic_topic =
            Some(("/device_0/sensor_1/Color_0/tf/0", Pose { translation: [0.015, 0.0, 0.0], ..Pose::IDENTITY }));
        let s = DepthStream::decide(&f, &DepthSettings::default()).unwrap();
        assert!(s.register && s.reason.contains("Color_0/tf/0"), "{}", s.reason);
        assert!(s.record().unwrap().color_from_depth.unwrap()[0] == 0.015);
        // By name, in another frame the tree does not join: an error naming both frames.
        let mut f = facts(&d, &c);
        f.unregistered_by_name = true;
        f.frame_id = "cam_depth_optical";
        f.extrinsic_tf = Some(Err("frame not in the tree".into()));
        let e = DepthStream::decide(&f, &DepthSettings::default()).unwrap_err();
        assert!(e.contains("cam_depth_optical") && e.contains("cam_optical") && e.contains("not in the tree"), "{e}");
        // No depth calibration: an error.
        let mut f = facts(&d, &c);
        f.depth_calib = None;
        assert!(DepthStream::decide(&f, &DepthSettings::default())
            .unwrap_err()
            .contains("no calibration of the depth"));
        // `never` takes it as it is.
        let never = DepthSettings { register: RegisterDepth::Never, ..DepthSettings::default() };
        assert!(!DepthStream::decide(&facts(&d, &c), &never).unwrap().register);
    }

    #[test]
    fn units_from_the_recording_or_a_setting_and_never_rescaled_silently() {
        let c = calib(2, 1, 50.0);
        let mut f = facts(&c, &c);
        f.encoding = PixelEncoding::Mono16;
        f.unit_topic = Some(("/device_0/sensor_0/option/Depth Units/value", f32_decimal(0.000_1)));
        let s = DepthStream::decide(&f, &DepthSettings::default()).unwrap();
        assert_eq!((s.unit_m, s.unit_from.as_str()), (0.000_1, "/device_0/sensor_0/option/Depth Units/value"));
        assert!(!s.passes_through());
        let img = donkit_schemas::msg::RawImage {
            width: 2,
            height: 1,
            encoding: "mono16".into(),
            step: 4,
            data: vec![0x10, 0x27, 0, 0].into(),
            ..Default::default()
        };
        let v = donkit_schemas::image::RawImageView::new(&img).unwrap().require_depth().unwrap();
        let d = s.colour_depth(&v, None).unwrap().unwrap();
        assert_eq!(d.at(0, 0), Some(f64::from(1.0_f32)), "10000 units of 0.1 mm = 1 m");
        assert_eq!(d.at(1, 0), None);
        // The setting wins over the recording; a recorded 1 mm passes through.
        let set = DepthSettings { unit_m: Some(0.002), ..DepthSettings::default() };
        assert_eq!(DepthStream::decide(&f, &set).unwrap().unit_from, "setting");
        f.unit_topic = Some(("/device_0/sensor_0/option/Depth Units/value", f32_decimal(0.001)));
        let s = DepthStream::decide(&f, &DepthSettings::default()).unwrap();
        assert!(s.passes_through() && s.record().is_some(), "the unit's source is recorded");
    }
}
