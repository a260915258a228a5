//! Rigid transforms and their naming convention.
//!
//! A [`Pose`] named `a_from_b` maps coordinates of a point in frame `b` to
//! its coordinates in frame `a`: `p_a = a_from_b * p_b`. Composition reads
//! right to left: `a_from_c = a_from_b * b_from_c`.
//!
//! A `foxglove.FrameTransform` with `parent_frame_id = P` and
//! `child_frame_id = C` is the pose of `C` in `P`, i.e. `P_from_C`.
//! Camera optical frames are x right, y down, z forward.

#[cfg(feature = "messages")]
use foxglove::messages::{FrameTransform, Quaternion, Vector3};
use std::ops::Mul;

/// A unit quaternion, Hamilton convention, `w` the scalar part.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quat {
    /// Scalar part.
    pub w: f64,
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

impl Quat {
    /// The identity rotation.
    pub const IDENTITY: Self = Self { w: 1.0, x: 0.0, y: 0.0, z: 0.0 };

    /// Rotation of `angle_rad` about a (not necessarily unit) `axis`.
    #[must_use]
    pub fn from_axis_angle(axis: [f64; 3], angle_rad: f64) -> Self {
        let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
        if n == 0.0 {
            return Self::IDENTITY;
        }
        let (s, c) = (angle_rad / 2.0).sin_cos();
        Self { w: c, x: s * axis[0] / n, y: s * axis[1] / n, z: s * axis[2] / n }
    }

    /// Scaled to unit norm.
    #[must_use]
    pub fn normalized(self) -> Self {
        let n = (self.w * self.w + self.x * self.x + self.y * self.y + self.z * self.z).sqrt();
        Self { w: self.w / n, x: self.x / n, y: self.y / n, z: self.z / n }
    }

    /// The inverse of a unit quaternion.
    #[must_use]
    pub fn conjugate(self) -> Self {
        Self { w: self.w, x: -self.x, y: -self.y, z: -self.z }
    }

    /// Dot product of the 4-vectors.
    #[must_use]
    #[inline]
    pub fn dot(self, o: Self) -> f64 {
        self.w * o.w + self.x * o.x + self.y * o.y + self.z * o.z
    }

    /// Rotate a vector.
    #[must_use]
    #[inline]
    pub fn rotate(self, v: [f64; 3]) -> [f64; 3] {
        let m = self.to_matrix();
        mat3_mul_vec(&m, v)
    }

    /// The 3×3 rotation matrix, row-major.
    #[must_use]
    #[inline]
    pub fn to_matrix(self) -> [[f64; 3]; 3] {
        let Self { w, x, y, z } = self;
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
        ]
    }

    /// The quaternion of a rotation matrix (row-major), with `w ≥ 0`.
    #[must_use]
    pub fn from_matrix(m: &[[f64; 3]; 3]) -> Self {
        // Shepperd's method: pick the largest diagonal term for stability.
        let tr = m[0][0] + m[1][1] + m[2][2];
        let q = if tr > 0.0 {
            let s = (tr + 1.0).sqrt() * 2.0;
            Self { w: 0.25 * s, x: (m[2][1] - m[1][2]) / s, y: (m[0][2] - m[2][0]) / s, z: (m[1][0] - m[0][1]) / s }
        } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
            let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
            Self { w: (m[2][1] - m[1][2]) / s, x: 0.25 * s, y: (m[0][1] + m[1][0]) / s, z: (m[0][2] + m[2][0]) / s }
        } else if m[1][1] > m[2][2] {
            let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
            Self { w: (m[0][2] - m[2][0]) / s, x: (m[0][1] + m[1][0]) / s, y: 0.25 * s, z: (m[1][2] + m[2][1]) / s }
        } else {
            let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
            Self { w: (m[1][0] - m[0][1]) / s, x: (m[0][2] + m[2][0]) / s, y: (m[1][2] + m[2][1]) / s, z: 0.25 * s }
        };
        let q = q.normalized();
        if q.w < 0.0 {
            Self { w: -q.w, x: -q.x, y: -q.y, z: -q.z }
        } else {
            q
        }
    }

    /// Spherical linear interpolation, shortest path, `t` in [0, 1].
    #[must_use]
    pub fn slerp(self, mut o: Self, t: f64) -> Self {
        let mut d = self.dot(o);
        if d < 0.0 {
            o = Self { w: -o.w, x: -o.x, y: -o.y, z: -o.z };
            d = -d;
        }
        if d > 0.999_999_5 {
            // Nearly identical: normalized lerp is exact to rounding.
            return Self {
                w: self.w + t * (o.w - self.w),
                x: self.x + t * (o.x - self.x),
                y: self.y + t * (o.y - self.y),
                z: self.z + t * (o.z - self.z),
            }
            .normalized();
        }
        let theta = d.acos();
        let s = theta.sin();
        let a = ((1.0 - t) * theta).sin() / s;
        let b = (t * theta).sin() / s;
        Self { w: a * self.w + b * o.w, x: a * self.x + b * o.x, y: a * self.y + b * o.y, z: a * self.z + b * o.z }
            .normalized()
    }

    /// Rotation angle in radians, in [0, π].
    #[must_use]
    pub fn angle_rad(self) -> f64 {
        2.0 * self.w.abs().min(1.0).acos()
    }
}

impl Mul for Quat {
    type Output = Self;
    fn mul(self, o: Self) -> Self {
        Self {
            w: self.w * o.w - self.x * o.x - self.y * o.y - self.z * o.z,
            x: self.w * o.x + self.x * o.w + self.y * o.z - self.z * o.y,
            y: self.w * o.y - self.x * o.z + self.y * o.w + self.z * o.x,
            z: self.w * o.z + self.x * o.y - self.y * o.x + self.z * o.w,
        }
    }
}

/// 3×3 matrix times vector.
#[must_use]
#[inline]
pub fn mat3_mul_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// A rigid transform `a_from_b`: rotation then translation,
/// `p_a = R p_b + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Rotation.
    pub rotation: Quat,
    /// Translation in metres (the origin of `b` expressed in `a`).
    pub translation: [f64; 3],
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Pose {
    /// The identity.
    pub const IDENTITY: Self = Self { rotation: Quat::IDENTITY, translation: [0.0; 3] };

    /// From parts.
    #[must_use]
    pub fn new(rotation: Quat, translation: [f64; 3]) -> Self {
        Self { rotation, translation }
    }

    /// Map a point of `b` into `a`.
    #[must_use]
    #[inline]
    pub fn transform_point(&self, p: [f64; 3]) -> [f64; 3] {
        let r = self.rotation.rotate(p);
        [r[0] + self.translation[0], r[1] + self.translation[1], r[2] + self.translation[2]]
    }

    /// Map a direction of `b` into `a` (rotation only).
    #[must_use]
    #[inline]
    pub fn transform_vector(&self, v: [f64; 3]) -> [f64; 3] {
        self.rotation.rotate(v)
    }

    /// `b_from_a` of `a_from_b`.
    #[must_use]
    pub fn inverse(&self) -> Self {
        let ri = self.rotation.conjugate();
        let t = ri.rotate(self.translation);
        Self { rotation: ri, translation: [-t[0], -t[1], -t[2]] }
    }

    /// The 4×4 homogeneous matrix, row-major.
    #[must_use]
    pub fn to_matrix(&self) -> [[f64; 4]; 4] {
        let r = self.rotation.to_matrix();
        let t = self.translation;
        [
            [r[0][0], r[0][1], r[0][2], t[0]],
            [r[1][0], r[1][1], r[1][2], t[1]],
            [r[2][0], r[2][1], r[2][2], t[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    /// From a 4×4 homogeneous matrix (row-major) whose upper-left block is a rotation.
    #[must_use]
    pub fn from_matrix(m: &[[f64; 4]; 4]) -> Self {
        let r = [[m[0][0], m[0][1], m[0][2]], [m[1][0], m[1][1], m[1][2]], [m[2][0], m[2][1], m[2][2]]];
        Self { rotation: Quat::from_matrix(&r), translation: [m[0][3], m[1][3], m[2][3]] }
    }

    /// Interpolate between `self` (at t = 0) and `o` (at t = 1): linear in
    /// translation, slerp in rotation.
    #[must_use]
    pub fn interpolate(&self, o: &Self, t: f64) -> Self {
        let tr = std::array::from_fn(|i| self.translation[i] + t * (o.translation[i] - self.translation[i]));
        Self { rotation: self.rotation.slerp(o.rotation, t), translation: tr }
    }

    #[cfg(feature = "messages")]
    /// The `parent_from_child` pose of a Foxglove transform (missing
    /// translation or rotation fields read as zero and identity).
    #[must_use]
    pub fn from_frame_transform(t: &FrameTransform) -> Self {
        let tr = t.translation.as_ref().map_or([0.0; 3], |v| [v.x, v.y, v.z]);
        let q = t.rotation.as_ref().map_or(Quat::IDENTITY, |q| Quat { w: q.w, x: q.x, y: q.y, z: q.z });
        Self { rotation: q, translation: tr }
    }

    #[cfg(feature = "messages")]
    /// A Foxglove transform saying this pose is `parent_from_child`.
    #[must_use]
    pub fn to_frame_transform(&self, parent: &str, child: &str, stamp_ns: u64) -> FrameTransform {
        FrameTransform {
            timestamp: Some(crate::timestamp_from_ns(stamp_ns)),
            parent_frame_id: parent.to_owned(),
            child_frame_id: child.to_owned(),
            translation: Some(Vector3 { x: self.translation[0], y: self.translation[1], z: self.translation[2] }),
            rotation: Some(Quaternion {
                x: self.rotation.x,
                y: self.rotation.y,
                z: self.rotation.z,
                w: self.rotation.w,
            }),
        }
    }

    /// A pose looking from `eye` at `target`, as `world_from_camera` of an
    /// optical frame (z forward, x right, y down), with `up` the world
    /// direction that appears upwards in the image.
    #[must_use]
    pub fn look_at(eye: [f64; 3], target: [f64; 3], up: [f64; 3]) -> Self {
        let z = normalize(sub(target, eye));
        let x = normalize(cross(z, up)); // right = forward × up (y down)
        let y = cross(z, x);
        let r = [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]];
        Self { rotation: Quat::from_matrix(&r), translation: eye }
    }
}

impl Mul for Pose {
    type Output = Self;
    /// `a_from_b * b_from_c = a_from_c`.
    fn mul(self, o: Self) -> Self {
        Self { rotation: (self.rotation * o.rotation).normalized(), translation: self.transform_point(o.translation) }
    }
}

/// a − b.
#[must_use]
#[inline]
pub fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// a × b.
#[must_use]
#[inline]
pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// a · b.
#[must_use]
#[inline]
pub fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// a / |a|.
#[must_use]
#[inline]
pub fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() < tol)
    }

    #[test]
    fn composition_order_matters_and_is_right_to_left() {
        let a_from_b = Pose::new(Quat::from_axis_angle([0.0, 0.0, 1.0], std::f64::consts::FRAC_PI_2), [1.0, 0.0, 0.0]);
        let b_from_c = Pose::new(Quat::IDENTITY, [0.0, 2.0, 0.0]);
        let p_c = [0.0, 0.0, 0.0];
        let a_from_c = a_from_b * b_from_c;
        // p_b = (0,2,0); rotate 90° about z -> (-2,0,0); + (1,0,0) -> (-1,0,0).
        assert!(close(a_from_c.transform_point(p_c), [-1.0, 0.0, 0.0], 1e-12));
        // The wrong order gives a different point.
        let wrong = b_from_c * a_from_b;
        assert!(!close(wrong.transform_point(p_c), [-1.0, 0.0, 0.0], 1e-3));
    }

    #[test]
    fn inverse_and_matrix_roundtrip() {
        let p = Pose::new(Quat::from_axis_angle([1.0, 2.0, 3.0], 0.7), [0.3, -0.2, 1.5]);
        let x = [0.1, 0.2, 0.3];
        assert!(close(p.inverse().transform_point(p.transform_point(x)), x, 1e-12));
        let back = Pose::from_matrix(&p.to_matrix());
        assert!(close(back.transform_point(x), p.transform_point(x), 1e-12));
    }

    #[test]
    fn slerp_halfway_is_half_the_angle() {
        let a = Quat::IDENTITY;
        let b = Quat::from_axis_angle([0.0, 1.0, 0.0], 1.0);
        let h = a.slerp(b, 0.5);
        assert!((h.angle_rad() - 0.5).abs() < 1e-12);
        let p = Pose::new(a, [0.0; 3]).interpolate(&Pose::new(b, [2.0, 0.0, 0.0]), 0.25);
        assert!(close(p.translation, [0.5, 0.0, 0.0], 1e-12));
        assert!((p.rotation.angle_rad() - 0.25).abs() < 1e-12);
    }

    #[test]
    #[cfg(feature = "messages")]
    fn frame_transform_is_parent_from_child() {
        let world_from_flange = Pose::new(Quat::from_axis_angle([0.0, 0.0, 1.0], 0.3), [0.5, 0.1, 0.8]);
        let msg = world_from_flange.to_frame_transform("world", "flange", 5);
        assert_eq!(msg.parent_frame_id, "world");
        let back = Pose::from_frame_transform(&msg);
        assert!(close(
            back.transform_point([1.0, 0.0, 0.0]),
            world_from_flange.transform_point([1.0, 0.0, 0.0]),
            1e-12
        ));
    }

    #[test]
    fn look_at_points_the_optical_axis() {
        let p = Pose::look_at([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        // Camera z (forward) is world -z; camera y (down in image) is world -y.
        assert!(close(p.transform_vector([0.0, 0.0, 1.0]), [0.0, 0.0, -1.0], 1e-12));
        assert!(close(p.transform_vector([0.0, 1.0, 0.0]), [0.0, -1.0, 0.0], 1e-12));
        assert!(close(p.transform_vector([1.0, 0.0, 0.0]), [1.0, 0.0, 0.0], 1e-12));
    }
}
