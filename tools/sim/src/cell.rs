//! The simulated cell: scenes of the wrist camera (RGB-D sequences with the
//! robot's transform tree) and of the fixed bin camera (unordered stills of
//! re-shuffled heaps), as a time-ordered stream of messages in the
//! recording conventions, plus the exact ground truth of every frame.

use crate::motion::{frames, PathKind, Robot, WristPath};
use crate::render::{render, RenderedFrame};
use crate::scene::{ObjectFamily, Scene, SceneConfig};
use donkit_schemas::calib::Intrinsics;
use donkit_schemas::geom::Pose;
use donkit_schemas::meta::{SceneId, SceneKind, SceneRecord, SceneRole};
use donkit_schemas::msg::{self, CompressedImage, FrameTransforms, MessageKind, RawImage};
use donkit_schemas::topics::{self, CameraTopics};
use std::collections::VecDeque;

/// A camera of the cell.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSpec {
    /// Camera name (first topic segment).
    pub name: String,
    /// Optical frame id.
    pub frame_id: String,
    /// Intrinsics (undistorted).
    pub intrinsics: Intrinsics,
    /// Frame rate (sequences) or still rate (stills), Hz.
    pub rate_hz: f64,
    /// A depth sensor of its own (a RealSense's stereo module): its depth
    /// is published unregistered, in its own frame, as realsense-ros
    /// without alignment does. `None`: depth registered to colour.
    pub depth_sensor: Option<DepthSensor>,
}

/// A hand-eye error of `mm` millimetres and `deg` degrees, for the
/// `hand_eye_error` fault (`--hand-eye-error MM,DEG`): the translation
/// along (0.60, −0.69, 0.40) and the rotation about (0.18, 0.92, 0.28),
/// both in the camera frame (fixed directions, so a report can be held to
/// them).
#[must_use]
pub fn hand_eye_error(mm: f64, deg: f64) -> Pose {
    let t: [f64; 3] = [0.0012, -0.0014, 0.0008];
    let n = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
    Pose::new(
        donkit_schemas::geom::Quat::from_axis_angle([0.2, 1.0, 0.3], deg.to_radians()),
        t.map(|x| x / n * mm * 1e-3),
    )
}

/// A depth sensor beside the colour camera (sensors.md).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthSensor {
    /// Its optical frame id (`…_depth_optical_frame`).
    pub frame_id: String,
    /// Its own intrinsics and size.
    pub intrinsics: Intrinsics,
    /// A point p in the depth frame is `color_from_depth · p` in the colour frame.
    pub color_from_depth: Pose,
}

impl DepthSensor {
    /// A D435-like stereo module for a colour camera of `width`: a 90°
    /// lens at 848×480 scaled to the colour image's width ratio of 640
    /// (424×240 for 320×240 colour), 14.7 mm along x and 0.6° off.
    #[must_use]
    pub fn d435_like(color_width: u32, camera: &str) -> Self {
        let f = f64::from(color_width) / 640.0;
        let (w, h) = ((848.0 * f).round() as u32, (480.0 * f).round() as u32);
        Self {
            frame_id: format!("{camera}_depth_optical_frame"),
            intrinsics: Intrinsics::new(w, h, 424.5 * f, 424.5 * f, 423.6 * f, 239.2 * f),
            color_from_depth: Pose {
                rotation: donkit_schemas::geom::Quat::from_axis_angle([0.3, 1.0, -0.2], 0.0105),
                translation: [0.0147, 0.0001, 0.0003],
            },
        }
    }
}

impl CameraSpec {
    /// A RealSense-D435-like wrist camera, 640×480 at 30 Hz.
    #[must_use]
    pub fn wrist_default() -> Self {
        Self {
            name: topics::WRIST_CAMERA.into(),
            frame_id: frames::WRIST_OPTICAL.into(),
            intrinsics: Intrinsics::new(640, 480, 615.3, 615.9, 322.4, 238.1),
            rate_hz: 30.0,
            depth_sensor: None,
        }
    }
    /// A Zivid-2-like bin camera: 1944×1200 scaled by `1/downscale`.
    #[must_use]
    pub fn bin_default(downscale: u32) -> Self {
        let full = Intrinsics::new(1944, 1200, 1781.0, 1780.5, 971.2, 601.3);
        let f = 1.0 / f64::from(downscale.max(1));
        let (w, h) = (1944 / downscale.max(1), 1200 / downscale.max(1));
        Self {
            name: topics::BIN_CAMERA.into(),
            frame_id: frames::BIN_OPTICAL.into(),
            intrinsics: full.scaled(f, w, h),
            rate_hz: 2.0,
            depth_sensor: None,
        }
    }
}

/// Settings of the whole simulated cell.
#[derive(Debug, Clone, PartialEq)]
pub struct CellSettings {
    /// Master seed.
    pub seed: u64,
    /// Time of the first message of the first scene, ns since the epoch.
    pub start_ns: u64,
    /// Rate of the robot's flange pose on `/tf`, Hz.
    pub tf_rate_hz: f64,
    /// Scene layout settings.
    pub scene: SceneConfig,
    /// The wrist camera.
    pub wrist: CameraSpec,
    /// The bin camera.
    pub bin: CameraSpec,
    /// Publish stills as PNG `CompressedImage` instead of `rgb8` `RawImage`.
    pub compress_stills: bool,
    /// Depth noise of the published depth images: Gaussian with
    /// σ = `depth_noise_per_m` · Z² (metres, Z in metres), as a stereo or
    /// structured-light sensor's error grows with the square of the range
    /// (about 0.004 for a RealSense D435-class camera); seeded per frame.
    /// 0 = exact depth (the ground truth is always exact).
    pub depth_noise_per_m: f64,
    /// A camera clock that is not the robot's: every image (and its
    /// calibration) is stamped this much after the instant it shows
    /// (ns; negative = before). `/tf` keeps the true time. 0 = one clock.
    pub clock_offset_ns: i64,
    /// A hand-eye calibration that is wrong: the `/tf_static`
    /// `flange → camera` the cell publishes is the true one times this
    /// (`flange_from_camera · error`). `None` = the true calibration.
    pub hand_eye_error: Option<Pose>,
    /// Motion blur: the wrist camera's colour exposure, ms. Its published
    /// image is the mean of renders over the exposure (centred on the
    /// frame's instant; the ground truth stays the instant's). 0 = none.
    pub exposure_ms: f64,
}

impl Default for CellSettings {
    fn default() -> Self {
        Self {
            seed: 7,
            start_ns: 1_765_000_000_000_000_000,
            tf_rate_hz: 100.0,
            scene: SceneConfig::default(),
            wrist: CameraSpec::wrist_default(),
            bin: CameraSpec::bin_default(3),
            compress_stills: false,
            depth_noise_per_m: 0.0,
            clock_offset_ns: 0,
            hand_eye_error: None,
            exposure_ms: 0.0,
        }
    }
}

/// One scene to simulate.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneSpec {
    /// Scene id.
    pub id: SceneId,
    /// Sequence (wrist camera) or stills (bin camera).
    pub kind: SceneKind,
    /// Evaluation role.
    pub role: SceneRole,
    /// Wrist path (sequences).
    pub path: PathKind,
    /// Number of frames (sequence) or bin configurations (stills).
    pub frames: u32,
    /// Scene seed (objects and layout).
    pub seed: u64,
    /// The family of the heap's objects.
    pub objects: ObjectFamily,
    /// Stills: every n-th configuration is captured twice (an exact
    /// duplicate, as a double trigger would give); 0 = never.
    pub repeat_every: u32,
    /// Offset of this scene's clock from the cell start, ns.
    pub offset_ns: u64,
}

impl SceneSpec {
    /// A sequence scene.
    #[must_use]
    pub fn sequence(id: &str, path: PathKind, frames: u32, seed: u64) -> Self {
        Self {
            id: SceneId::parse(id).expect("valid scene id"),
            kind: SceneKind::Sequence,
            role: SceneRole::Fold,
            path,
            frames,
            seed,
            objects: ObjectFamily::Standard,
            repeat_every: 0,
            offset_ns: 0,
        }
    }
    /// A stills scene.
    #[must_use]
    pub fn stills(id: &str, configs: u32, seed: u64) -> Self {
        Self {
            kind: SceneKind::Stills,
            path: PathKind::Orbit,
            frames: configs,
            ..Self::sequence(id, PathKind::Orbit, 0, seed)
        }
    }
}

/// How a simulated message is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Payload {
    /// Protobuf of a Foxglove type.
    Protobuf(MessageKind),
    /// JSON without schema.
    Json,
}

/// One message of the cell, as it goes on the wire and into MCAP.
#[derive(Debug, Clone, PartialEq)]
pub struct SimMessage {
    /// MCAP topic (`/wrist_camera/color/image`).
    pub topic: String,
    /// Encoding.
    pub payload: Payload,
    /// The message's own timestamp, ns.
    pub stamp_ns: u64,
    /// Encoded bytes.
    pub data: Vec<u8>,
}

/// The exact ground truth of one frame.
#[derive(Debug, Clone)]
pub struct FrameTruth {
    /// Image timestamp, ns.
    pub stamp_ns: u64,
    /// Exact pose of the optical frame.
    pub world_from_camera: Pose,
    /// Exact intrinsics.
    pub intrinsics: Intrinsics,
    /// Stills: the bin configuration.
    pub config: Option<u32>,
    /// Colour, depth, world points, object ids.
    pub frame: RenderedFrame,
}

/// A simulated scene.
#[derive(Debug, Clone)]
pub struct SimScene {
    /// Cell settings.
    pub settings: CellSettings,
    /// The scene.
    pub spec: SceneSpec,
    /// The robot (sequences).
    pub robot: Robot,
    /// The wrist path (sequences).
    pub path: WristPath,
    /// The heap (sequences; stills re-shuffle per configuration).
    pub scene: Scene,
}

/// Pose of the fixed bin camera: 1 m above the bin floor, slightly tilted.
#[must_use]
pub fn bin_camera_pose() -> Pose {
    Pose::look_at([0.03, -0.08, 1.0], [0.0, 0.0, 0.03], [0.0, 1.0, 0.0])
}

const FIRST_FRAME_OFFSET_NS: u64 = 5_000_000;
/// Shortest duration of a wrist path (an orbit of 1.2π rad at about 10 cm/s).
pub const PATH_SECONDS: f64 = 12.0;

impl SimScene {
    /// Set up a scene.
    #[must_use]
    pub fn new(settings: &CellSettings, spec: &SceneSpec) -> Self {
        let seed = spec.seed ^ settings.seed.rotate_left(32);
        // Paths take at least `PATH_SECONDS` at realistic robot speeds; longer
        // sequences move more slowly over the same path.
        let duration_s = (f64::from(spec.frames.max(1)) / settings.wrist.rate_hz).max(PATH_SECONDS);
        let phase = (seed % 628) as f64 / 100.0;
        Self {
            settings: settings.clone(),
            spec: spec.clone(),
            robot: Robot::default(),
            path: WristPath { kind: spec.path, duration_s, phase, target: [0.0, 0.0, settings.scene.floor_z_m + 0.03] },
            scene: Scene::heap_of(&settings.scene, spec.objects, seed, seed),
        }
    }

    /// The `scene` metadata record of this scene.
    #[must_use]
    pub fn scene_record(&self) -> SceneRecord {
        let mut r = SceneRecord::new(self.spec.id.clone(), self.spec.kind);
        r.role = self.spec.role;
        r.extra.insert("source".into(), "donkit-sim".into());
        if self.spec.kind == SceneKind::Sequence {
            r.extra.insert("path".into(), self.spec.path.as_str().into());
        }
        r
    }

    fn base_ns(&self) -> u64 {
        self.settings.start_ns + self.spec.offset_ns
    }

    fn camera(&self) -> &CameraSpec {
        match self.spec.kind {
            SceneKind::Sequence => &self.settings.wrist,
            SceneKind::Stills => &self.settings.bin,
        }
    }

    /// Number of frames (sequence) or configurations (stills).
    #[must_use]
    pub fn frame_count(&self) -> u32 {
        self.spec.frames
    }

    /// Timestamp of frame (or configuration) `i`, ns.
    #[must_use]
    pub fn frame_stamp_ns(&self, i: u32) -> u64 {
        self.base_ns() + FIRST_FRAME_OFFSET_NS + (f64::from(i) * 1e9 / self.camera().rate_hz).round() as u64
    }

    fn seconds_since_start(&self, stamp_ns: u64) -> f64 {
        (stamp_ns - self.base_ns()) as f64 * 1e-9
    }

    /// The heap seen in configuration `c` of a stills scene.
    #[must_use]
    pub fn still_scene(&self, c: u32) -> Scene {
        let seed = self.spec.seed ^ self.settings.seed.rotate_left(32);
        Scene::heap_of(
            &self.settings.scene,
            self.spec.objects,
            seed,
            seed.wrapping_add(1 + u64::from(c)).wrapping_mul(0x9e37_79b9),
        )
    }

    /// Exact ground truth of frame `i` (renders it).
    #[must_use]
    pub fn truth(&self, i: u32) -> FrameTruth {
        let stamp_ns = self.frame_stamp_ns(i);
        let cam = self.camera();
        match self.spec.kind {
            SceneKind::Sequence => {
                let pose = self.path.world_from_camera(self.seconds_since_start(stamp_ns));
                FrameTruth {
                    stamp_ns,
                    world_from_camera: pose,
                    intrinsics: cam.intrinsics.clone(),
                    config: None,
                    frame: render(&self.scene, &cam.intrinsics, &pose),
                }
            }
            SceneKind::Stills => {
                let pose = bin_camera_pose();
                FrameTruth {
                    stamp_ns,
                    world_from_camera: pose,
                    intrinsics: cam.intrinsics.clone(),
                    config: Some(i),
                    frame: render(&self.still_scene(i), &cam.intrinsics, &pose),
                }
            }
        }
    }

    /// The flange pose sample `k` of `/tf` (sequences): stamp and `base_from_flange`.
    #[must_use]
    pub fn tf_sample(&self, k: u64) -> (u64, Pose) {
        let stamp_ns = self.base_ns() + (k as f64 * 1e9 / self.settings.tf_rate_hz).round() as u64;
        let cam = self.path.world_from_camera(self.seconds_since_start(stamp_ns));
        (stamp_ns, self.robot.base_from_flange(&cam))
    }

    fn tf_count(&self) -> u64 {
        // Cover the last frame with one sample after it.
        let last_ns = self.frame_stamp_ns(self.spec.frames.saturating_sub(1)) - self.base_ns();
        (last_ns as f64 * 1e-9 * self.settings.tf_rate_hz).ceil() as u64 + 2
    }

    /// The static transforms of this scene (one `FrameTransforms`).
    #[must_use]
    pub fn static_transforms(&self) -> FrameTransforms {
        let t0 = self.base_ns();
        let transforms = match self.spec.kind {
            SceneKind::Sequence => {
                let cam = self.camera();
                let mut v = vec![
                    self.robot.world_from_base.to_frame_transform(frames::WORLD, frames::BASE, t0),
                    self.published_flange_from_camera().to_frame_transform(frames::FLANGE, &cam.frame_id, t0),
                ];
                if let Some(d) = &cam.depth_sensor {
                    v.push(d.color_from_depth.to_frame_transform(&cam.frame_id, &d.frame_id, t0));
                }
                v
            }
            SceneKind::Stills => vec![bin_camera_pose().to_frame_transform(frames::WORLD, &self.camera().frame_id, t0)],
        };
        FrameTransforms { transforms }
    }

    /// The hand-eye transform the cell publishes: the true one, times the
    /// injected error if any.
    #[must_use]
    pub fn published_flange_from_camera(&self) -> Pose {
        let t = self.robot.flange_from_camera;
        self.settings.hand_eye_error.map_or(t, |e| t * e)
    }

    /// The wrist camera's true pose `dt_s` seconds after the true instant
    /// `stamp_ns` (sequences).
    #[must_use]
    pub fn world_from_camera_at(&self, stamp_ns: u64, dt_s: f64) -> Pose {
        self.path.world_from_camera(self.seconds_since_start(stamp_ns) + dt_s)
    }

    /// Sub-frames a blurred image averages (`exposure_ms` > 0).
    pub const BLUR_SUBFRAMES: u32 = 9;

    /// The colour image the camera publishes for `truth`: the instant's
    /// render, or with an exposure (sequences) the mean of
    /// [`Self::BLUR_SUBFRAMES`] renders evenly over it.
    #[must_use]
    pub fn published_rgb<'a>(&self, truth: &'a FrameTruth) -> std::borrow::Cow<'a, [u8]> {
        let e_s = self.settings.exposure_ms * 1e-3;
        if e_s <= 0.0 || self.spec.kind != SceneKind::Sequence {
            return std::borrow::Cow::Borrowed(&truth.frame.rgb);
        }
        let t = self.seconds_since_start(truth.stamp_ns);
        let n = Self::BLUR_SUBFRAMES;
        let mut sum = vec![0u32; truth.frame.rgb.len()];
        for k in 0..n {
            let tk = t + e_s * ((f64::from(k) + 0.5) / f64::from(n) - 0.5);
            let f = render(&self.scene, &truth.intrinsics, &self.path.world_from_camera(tk));
            for (s, &c) in sum.iter_mut().zip(&f.rgb) {
                *s += u32::from(c);
            }
        }
        #[allow(clippy::cast_possible_truncation, reason = "a mean of u8 values")]
        std::borrow::Cow::Owned(sum.iter().map(|&s| ((s + n / 2) / n) as u8).collect())
    }

    /// The stamp an image of true instant `stamp_ns` carries (the camera's clock).
    #[must_use]
    pub fn camera_stamp_ns(&self, stamp_ns: u64) -> u64 {
        stamp_ns.saturating_add_signed(self.settings.clock_offset_ns)
    }

    /// The calibration message of the scene's camera at `stamp_ns`.
    #[must_use]
    pub fn calibration(&self, stamp_ns: u64) -> msg::CameraCalibration {
        let cam = self.camera();
        cam.intrinsics.to_calibration(&cam.frame_id, stamp_ns)
    }

    /// The messages of this scene in publish order (frames are rendered lazily).
    #[must_use]
    pub fn messages(&self) -> MessageIter<'_> {
        let mut events = Vec::new();
        events.push((self.base_ns(), 0u8, Event::Static));
        if self.spec.kind == SceneKind::Sequence {
            for k in 0..self.tf_count() {
                events.push((self.tf_sample(k).0, 1, Event::Tf(k)));
            }
        }
        for i in 0..self.spec.frames {
            events.push((self.frame_stamp_ns(i), 2, Event::Frame(i)));
            if self.spec.kind == SceneKind::Stills && self.spec.repeat_every > 0 && i % self.spec.repeat_every == 0 {
                events.push((self.frame_stamp_ns(i) + 100_000_000, 2, Event::Repeat(i)));
            }
        }
        events.sort_by_key(|e| (e.0, e.1));
        MessageIter {
            sim: self,
            events: events.into_iter().map(|e| e.2).collect(),
            pending: VecDeque::new(),
            last_still: None,
        }
    }

    /// The exact ground truth of what the depth sensor of frame `i` sees
    /// (its own intrinsics and pose), if the camera has a depth sensor of
    /// its own; the colour camera's otherwise.
    #[must_use]
    pub fn depth_truth(&self, i: u32) -> FrameTruth {
        let t = self.truth(i);
        self.sensor_truth(&t).unwrap_or(t)
    }

    /// What the camera's own depth sensor sees at the colour frame `truth`.
    fn sensor_truth(&self, truth: &FrameTruth) -> Option<FrameTruth> {
        let d = self.camera().depth_sensor.as_ref()?;
        let world_from_depth = truth.world_from_camera * d.color_from_depth;
        let frame = match self.spec.kind {
            SceneKind::Sequence => render(&self.scene, &d.intrinsics, &world_from_depth),
            SceneKind::Stills => render(&self.still_scene(truth.config.unwrap_or(0)), &d.intrinsics, &world_from_depth),
        };
        Some(FrameTruth {
            stamp_ns: truth.stamp_ns,
            world_from_camera: world_from_depth,
            intrinsics: d.intrinsics.clone(),
            config: truth.config,
            frame,
        })
    }

    /// The depth the camera publishes for `truth`, metres (NaN = no return):
    /// the exact depth plus the cell's depth noise, the same for the same
    /// frame every time (seeded by the scene and the frame's own stamp).
    #[must_use]
    pub fn measured_depth_m(&self, truth: &FrameTruth) -> Vec<f64> {
        let k = self.settings.depth_noise_per_m;
        if k <= 0.0 {
            return truth.frame.depth_m.clone();
        }
        let seed = (self.spec.seed ^ self.settings.seed.rotate_left(32)) ^ truth.stamp_ns.rotate_left(7);
        let mut rng = crate::rng::SimRng::new(seed, "depth-noise");
        truth
            .frame
            .depth_m
            .iter()
            .map(|&z| {
                // Box–Muller: one standard normal per pixel (the sine half is dropped).
                let (u1, u2) = (1.0 - rng.unit(), rng.unit());
                let n = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                if z.is_finite() && z > 0.0 {
                    (z + k * z * z * n).max(1e-3)
                } else {
                    z
                }
            })
            .collect()
    }

    fn image_messages(&self, truth: &FrameTruth, true_stamp_ns: u64) -> Vec<SimMessage> {
        let stamp_ns = self.camera_stamp_ns(true_stamp_ns);
        let cam = self.camera();
        let t = CameraTopics::new(&cam.name);
        let ts = Some(donkit_schemas::timestamp_from_ns(stamp_ns));
        let f = &truth.frame;
        let calib = msg::encode(&self.calibration(stamp_ns));
        let depth_calib = cam
            .depth_sensor
            .as_ref()
            .map_or_else(|| calib.clone(), |d| msg::encode(&d.intrinsics.to_calibration(&d.frame_id, stamp_ns)));
        let mut out = Vec::new();
        let mk = |topic: String, kind, data| SimMessage { topic, payload: Payload::Protobuf(kind), stamp_ns, data };
        if let Some(c) = truth.config {
            let trig = serde_json::json!({ "config": c, "stamp_ns": stamp_ns });
            out.push(SimMessage {
                topic: t.trigger(),
                payload: Payload::Json,
                stamp_ns,
                data: trig.to_string().into_bytes(),
            });
        }
        out.push(mk(t.color_info(), MessageKind::CameraCalibration, calib.clone()));
        out.push(mk(t.depth_info(), MessageKind::CameraCalibration, depth_calib));
        if self.spec.kind == SceneKind::Stills && self.settings.compress_stills {
            let png = encode_png_rgb8(f.width, f.height, &f.rgb);
            let m = CompressedImage {
                timestamp: ts,
                frame_id: cam.frame_id.clone(),
                data: png.into(),
                format: "png".into(),
            };
            out.push(mk(t.color_image(), MessageKind::CompressedImage, msg::encode(&m)));
        } else {
            let m = RawImage {
                timestamp: ts,
                frame_id: cam.frame_id.clone(),
                width: f.width,
                height: f.height,
                encoding: "rgb8".into(),
                step: f.width * 3,
                data: self.published_rgb(truth).into_owned().into(),
            };
            out.push(mk(t.color_image(), MessageKind::RawImage, msg::encode(&m)));
        }
        // A depth sensor of its own sees the scene from its own pose.
        let own = self.sensor_truth(truth);
        let depth_truth = own.as_ref().unwrap_or(truth);
        let f = &depth_truth.frame;
        let noisy = (self.settings.depth_noise_per_m > 0.0).then(|| self.measured_depth_m(depth_truth));
        let depth_m = noisy.as_deref().unwrap_or(&f.depth_m);
        let (encoding, step, data): (&str, u32, Vec<u8>) = match self.spec.kind {
            SceneKind::Sequence => {
                ("16UC1", f.width * 2, crate::render::depth_mm(depth_m).iter().flat_map(|d| d.to_le_bytes()).collect())
            }
            SceneKind::Stills => {
                ("32FC1", f.width * 4, depth_m.iter().flat_map(|&d| (d as f32).to_le_bytes()).collect())
            }
        };
        let (frame_id, topic) = match &cam.depth_sensor {
            // realsense-ros without alignment: `…/depth/image_rect_raw`.
            Some(d) => (d.frame_id.clone(), format!("/{}/depth/image_rect_raw", cam.name)),
            None => (cam.frame_id.clone(), t.depth_image()),
        };
        let m = RawImage {
            timestamp: ts,
            frame_id,
            width: f.width,
            height: f.height,
            encoding: encoding.into(),
            step,
            data: data.into(),
        };
        out.push(mk(topic, MessageKind::RawImage, msg::encode(&m)));
        out
    }
}

#[derive(Debug, Clone, Copy)]
enum Event {
    Static,
    Tf(u64),
    Frame(u32),
    Repeat(u32),
}

/// Iterator over a scene's messages; renders one frame at a time.
pub struct MessageIter<'a> {
    sim: &'a SimScene,
    events: VecDeque<Event>,
    pending: VecDeque<SimMessage>,
    last_still: Option<(u32, FrameTruth)>,
}

impl Iterator for MessageIter<'_> {
    type Item = SimMessage;
    fn next(&mut self) -> Option<SimMessage> {
        loop {
            if let Some(m) = self.pending.pop_front() {
                return Some(m);
            }
            let sim = self.sim;
            match self.events.pop_front()? {
                Event::Static => {
                    let ft = sim.static_transforms();
                    self.pending.push_back(SimMessage {
                        topic: topics::TF_STATIC.into(),
                        payload: Payload::Protobuf(MessageKind::FrameTransforms),
                        stamp_ns: sim.base_ns(),
                        data: msg::encode(&ft),
                    });
                }
                Event::Tf(k) => {
                    let (stamp_ns, base_from_flange) = sim.tf_sample(k);
                    let ft = FrameTransforms {
                        transforms: vec![base_from_flange.to_frame_transform(frames::BASE, frames::FLANGE, stamp_ns)],
                    };
                    self.pending.push_back(SimMessage {
                        topic: topics::TF.into(),
                        payload: Payload::Protobuf(MessageKind::FrameTransforms),
                        stamp_ns,
                        data: msg::encode(&ft),
                    });
                }
                Event::Frame(i) => {
                    let truth = sim.truth(i);
                    self.pending.extend(sim.image_messages(&truth, truth.stamp_ns));
                    if sim.spec.kind == SceneKind::Stills {
                        self.last_still = Some((i, truth));
                    }
                }
                Event::Repeat(i) => {
                    // The same pixels again with a later stamp: an exact duplicate still.
                    if let Some((j, truth)) = &self.last_still {
                        if *j == i {
                            let stamp = truth.stamp_ns + 100_000_000;
                            self.pending.extend(sim.image_messages(truth, stamp));
                        }
                    }
                }
            }
        }
    }
}

/// Encode packed rgb8 as PNG (deterministic: fixed filter and compression).
#[must_use]
pub fn encode_png_rgb8(width: u32, height: u32, rgb: &[u8]) -> Vec<u8> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new_with_quality(
        &mut out,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Sub,
    )
    .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
    .expect("encoding PNG into memory cannot fail for a consistent buffer");
    out
}

/// The default set of scenes of the demo: `sequences` orbit scenes of the
/// wrist camera (role fold), one stills scene of the bin camera, the three
/// invariance recordings, two novel-object scenes and a held-out scene.
#[must_use]
pub fn default_scenes(sequences: u32, frames: u32, stills: u32) -> Vec<SceneSpec> {
    let mut v = Vec::new();
    let gap = 3_600_000_000_000u64; // scenes an hour apart
    for s in 0..sequences {
        let mut spec = SceneSpec::sequence(&format!("wrist-{s:02}"), PathKind::Orbit, frames, 100 + u64::from(s));
        spec.offset_ns = u64::from(s) * gap;
        v.push(spec);
    }
    let mut st = SceneSpec::stills("bin-stills", stills, 900);
    st.repeat_every = 5;
    // The stills are their own dataset (split by bin configuration), not a
    // fold of the wrist-camera cross-validation.
    st.role = SceneRole::Holdout;
    st.offset_ns = u64::from(sequences) * gap;
    v.push(st);
    for (i, (path, axis)) in [
        (PathKind::Twist, donkit_schemas::meta::InvarianceAxis::Twist),
        (PathKind::Zoom, donkit_schemas::meta::InvarianceAxis::Zoom),
        (PathKind::Tilt, donkit_schemas::meta::InvarianceAxis::Tilt),
    ]
    .into_iter()
    .enumerate()
    {
        let mut spec = SceneSpec::sequence(&format!("inv-{}", path.as_str()), path, frames, 500 + i as u64);
        spec.role = SceneRole::Invariance(axis);
        spec.offset_ns = (u64::from(sequences) + 1 + i as u64) * gap;
        v.push(spec);
    }
    // The method's other evaluation sets: two scenes of novel objects
    // (shapes and textures no fold scene has) and a held-out scene of the
    // standard objects; all three get tables and never enter a fold.
    for (i, (id, role, objects)) in [
        ("novel-00", SceneRole::Novel, ObjectFamily::Novel),
        ("novel-01", SceneRole::Novel, ObjectFamily::Novel),
        ("holdout-00", SceneRole::Holdout, ObjectFamily::Standard),
    ]
    .into_iter()
    .enumerate()
    {
        let mut spec = SceneSpec::sequence(id, PathKind::Orbit, frames, 700 + i as u64);
        spec.role = role;
        spec.objects = objects;
        spec.offset_ns = (u64::from(sequences) + 4 + i as u64) * gap;
        v.push(spec);
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> CellSettings {
        let mut s = CellSettings::default();
        s.wrist.intrinsics = Intrinsics::new(80, 60, 77.0, 77.0, 40.1, 29.7);
        s.bin.intrinsics = Intrinsics::new(81, 50, 74.0, 74.0, 40.0, 25.0);
        s
    }

    #[test]
    fn sequence_messages_are_time_ordered_and_complete() {
        let sim = SimScene::new(&small(), &SceneSpec::sequence("s", PathKind::Orbit, 6, 1));
        let msgs: Vec<_> = sim.messages().collect();
        assert!(msgs.windows(2).all(|w| w[0].stamp_ns <= w[1].stamp_ns));
        assert_eq!(msgs[0].topic, "/tf_static");
        let count = |t: &str| msgs.iter().filter(|m| m.topic == t).count();
        assert_eq!(count("/wrist_camera/color/image"), 6);
        assert_eq!(count("/wrist_camera/depth/image"), 6);
        assert_eq!(count("/wrist_camera/color/camera_info"), 6);
        // 30 Hz frames over 6 frames: tf at 100 Hz brackets every frame.
        let tf: Vec<u64> = msgs.iter().filter(|m| m.topic == "/tf").map(|m| m.stamp_ns).collect();
        for i in 0..6 {
            let s = sim.frame_stamp_ns(i);
            assert!(tf.iter().any(|&t| t <= s) && tf.iter().any(|&t| t >= s));
        }
    }

    #[test]
    fn depth_noise_grows_with_z_squared_and_repeats_per_frame() {
        let mut s = small();
        let spec = SceneSpec::sequence("s", PathKind::Orbit, 3, 1);
        let exact = SimScene::new(&s, &spec);
        let t = exact.truth(1);
        assert_eq!(exact.measured_depth_m(&t), t.frame.depth_m, "no noise by default");
        s.depth_noise_per_m = 0.004;
        let sim = SimScene::new(&s, &spec);
        let (n1, n2) = (sim.measured_depth_m(&t), sim.measured_depth_m(&t));
        assert_eq!(n1, n2, "the same frame gets the same noise");
        assert_ne!(n1, sim.measured_depth_m(&sim.truth(2)), "another frame other noise");
        // Normalised residuals: mean ≈ 0, standard deviation ≈ 1.
        let r: Vec<f64> = t
            .frame
            .depth_m
            .iter()
            .zip(&n1)
            .filter(|(z, _)| z.is_finite())
            .map(|(z, m)| (m - z) / (0.004 * z * z))
            .collect();
        let mean = r.iter().sum::<f64>() / r.len() as f64;
        let sd = (r.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / r.len() as f64).sqrt();
        assert!(r.len() > 4000 && mean.abs() < 0.05 && (sd - 1.0).abs() < 0.05, "{} {mean} {sd}", r.len());
        // What is published is the noisy depth in millimetres.
        let msgs: Vec<_> = sim.messages().filter(|m| m.topic == "/wrist_camera/depth/image").collect();
        let img = msg::decode::<RawImage>(MessageKind::RawImage, &msgs[0].data).unwrap();
        let want: Vec<u8> = crate::render::depth_mm(&sim.measured_depth_m(&sim.truth(0)))
            .iter()
            .flat_map(|d| d.to_le_bytes())
            .collect();
        assert_eq!(img.data, want);
        assert_ne!(img.data, sim.truth(0).frame.depth_mm().iter().flat_map(|d| d.to_le_bytes()).collect::<Vec<u8>>());
    }

    #[test]
    fn stills_repeat_exact_duplicates() {
        let mut spec = SceneSpec::stills("b", 4, 3);
        spec.repeat_every = 2;
        let sim = SimScene::new(&small(), &spec);
        let imgs: Vec<_> = sim.messages().filter(|m| m.topic == "/bin_camera/color/image").collect();
        assert_eq!(imgs.len(), 6);
        let dec = |m: &SimMessage| msg::decode::<RawImage>(MessageKind::RawImage, &m.data).unwrap().data;
        assert_eq!(dec(&imgs[0]), dec(&imgs[1]));
        assert_ne!(dec(&imgs[0]), dec(&imgs[2]));
    }
}
