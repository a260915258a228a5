//! Camera paths of the wrist camera and the robot's transform tree.
//!
//! The tree is `world → robot_base` (static), `robot_base → flange`
//! (dynamic, the robot's pose at 100 Hz) and `flange → <camera optical
//! frame>` (static, the hand-eye calibration). The camera pose is therefore
//! only available through the tree, as in a real cell.

use donkit_schemas::geom::{Pose, Quat};

/// Frame names of the cell.
pub mod frames {
    /// Fixed world frame (root of the tree).
    pub const WORLD: &str = "world";
    /// Robot base.
    pub const BASE: &str = "robot_base";
    /// Robot flange.
    pub const FLANGE: &str = "flange";
    /// Wrist camera optical frame (x right, y down, z forward).
    pub const WRIST_OPTICAL: &str = "wrist_camera_color_optical_frame";
    /// Bin camera optical frame.
    pub const BIN_OPTICAL: &str = "bin_camera_color_optical_frame";
}

/// How the wrist camera moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PathKind {
    /// Orbit around the bin, looking at it, with height and roll changes.
    Orbit,
    /// Rotation about the optical axis above the bin (invariance: twist).
    Twist,
    /// Motion along the optical axis (invariance: zoom).
    Zoom,
    /// Tilting the optical axis on a sphere around the bin centre (invariance: tilt).
    Tilt,
}

impl PathKind {
    /// Parse `orbit`, `twist`, `zoom`, `tilt`.
    #[must_use]
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "orbit" => Self::Orbit,
            "twist" => Self::Twist,
            "zoom" => Self::Zoom,
            "tilt" => Self::Tilt,
            _ => return None,
        })
    }
    /// The name.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Orbit => "orbit",
            Self::Twist => "twist",
            Self::Zoom => "zoom",
            Self::Tilt => "tilt",
        }
    }
}

/// A wrist-camera path over a duration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WristPath {
    /// Kind of motion.
    pub kind: PathKind,
    /// Duration of the path, seconds.
    pub duration_s: f64,
    /// Phase offset (radians) so scenes differ.
    pub phase: f64,
    /// Point the camera looks at (bin centre).
    pub target: [f64; 3],
}

fn rot_about_axis(pose: Pose, angle: f64) -> Pose {
    // Rotate the camera about its own optical axis (z): world_from_camera * Rz.
    pose * Pose::new(Quat::from_axis_angle([0.0, 0.0, 1.0], angle), [0.0; 3])
}

impl WristPath {
    /// `world_from_camera` (optical frame) at time `t_s` from the path start.
    #[must_use]
    pub fn world_from_camera(&self, t_s: f64) -> Pose {
        let s = (t_s / self.duration_s).clamp(0.0, 1.0);
        let tg = self.target;
        match self.kind {
            PathKind::Orbit => {
                let az = self.phase + s * std::f64::consts::PI * 1.2;
                let r = 0.32 + 0.06 * (s * 5.0 + self.phase).sin();
                let z = 0.5 + 0.1 * (s * 3.0 + 2.0 * self.phase).sin();
                let eye = [tg[0] + r * az.cos(), tg[1] + r * az.sin(), z];
                let look = [tg[0] + 0.05 * (s * 7.0).sin(), tg[1] + 0.04 * (s * 4.0).cos(), tg[2]];
                let base = Pose::look_at(eye, look, [0.0, 0.0, 1.0]);
                rot_about_axis(base, 0.35 * (s * 4.0 + self.phase).sin())
            }
            PathKind::Twist => {
                // Straight down from 0.55 m, slightly off-centre to keep the
                // look-at well defined, rotating up to 180° about the axis.
                let eye = [tg[0], tg[1] + 1e-3, 0.55];
                let base = Pose::look_at(eye, tg, [0.0, 1.0, 0.0]);
                rot_about_axis(base, self.phase + s * std::f64::consts::PI)
            }
            PathKind::Zoom => {
                let dir = [0.25f64, -0.2, 0.95];
                let n = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
                let d = 0.75 - 0.4 * s;
                let eye = [tg[0] + d * dir[0] / n, tg[1] + d * dir[1] / n, tg[2] + d * dir[2] / n];
                Pose::look_at(eye, tg, [0.0, 0.0, 1.0])
            }
            PathKind::Tilt => {
                // Elevation from 85° down to 40°.
                let el = (85.0 - 45.0 * s).to_radians();
                let az = self.phase;
                let r = 0.55;
                let eye = [tg[0] + r * el.cos() * az.cos(), tg[1] + r * el.cos() * az.sin(), tg[2] + r * el.sin()];
                Pose::look_at(eye, tg, [0.0, 0.0, 1.0])
            }
        }
    }
}

/// The static parts of the robot's transform tree.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Robot {
    /// `world_from_base`.
    pub world_from_base: Pose,
    /// `flange_from_camera`: the hand-eye calibration.
    pub flange_from_camera: Pose,
}

impl Default for Robot {
    fn default() -> Self {
        Self {
            world_from_base: Pose::new(Quat::from_axis_angle([0.0, 0.0, 1.0], 0.5), [0.1, -0.55, -0.02]),
            flange_from_camera: Pose::new(Quat::from_axis_angle([0.3, 0.1, 1.0], 0.2), [0.032, -0.045, 0.061]),
        }
    }
}

impl Robot {
    /// `base_from_flange` that puts the camera at `world_from_camera`.
    #[must_use]
    pub fn base_from_flange(&self, world_from_camera: &Pose) -> Pose {
        self.world_from_base.inverse() * *world_from_camera * self.flange_from_camera.inverse()
    }
    /// `world_from_camera` from the flange pose (what a consumer of the tree computes).
    #[must_use]
    pub fn world_from_camera(&self, base_from_flange: &Pose) -> Pose {
        self.world_from_base * *base_from_flange * self.flange_from_camera
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tree_roundtrip_and_wrong_order_differs() {
        let robot = Robot::default();
        let path = WristPath { kind: PathKind::Orbit, duration_s: 4.0, phase: 0.3, target: [0.0, 0.0, 0.05] };
        let cam = path.world_from_camera(1.3);
        let flange = robot.base_from_flange(&cam);
        let back = robot.world_from_camera(&flange);
        let x = [0.1, 0.2, 0.3];
        let (a, b) = (cam.transform_point(x), back.transform_point(x));
        assert!((0..3).all(|i| (a[i] - b[i]).abs() < 1e-12));
        // Composing the chain in the wrong order gives a different camera.
        let wrong = robot.flange_from_camera * flange * robot.world_from_base;
        let c = wrong.transform_point(x);
        assert!((0..3).any(|i| (a[i] - c[i]).abs() > 1e-3));
    }

    #[test]
    fn paths_look_at_the_bin() {
        for kind in [PathKind::Orbit, PathKind::Twist, PathKind::Zoom, PathKind::Tilt] {
            let p = WristPath { kind, duration_s: 2.0, phase: 0.0, target: [0.0, 0.0, 0.05] };
            for i in 0..=10 {
                let cam = p.world_from_camera(f64::from(i) * 0.2);
                let z = cam.transform_vector([0.0, 0.0, 1.0]);
                assert!(z[2] < -0.3, "{kind:?} camera looks down");
            }
        }
    }
}
