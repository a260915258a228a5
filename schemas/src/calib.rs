//! Camera intrinsics from `foxglove.CameraCalibration` (or ROS 2
//! `sensor_msgs/CameraInfo`), in the idx pixel convention (pixel (u, v) has
//! its centre at integer (u, v); u = column), with the lens models ROS and
//! OpenCV use: `plumb_bob` (k1, k2, p1, p2, k3) and `rational_polynomial`
//! (k1, k2, p1, p2, k3, k4, k5, k6).
//!
//! Coordinates are always those of the raw (distorted) image: [`Intrinsics::project`]
//! distorts, [`Intrinsics::back_project`] undistorts (Newton's method to
//! machine precision), so code that goes pixel → ray → pixel never sees the
//! lens model.

use foxglove::messages::CameraCalibration;
use thiserror::Error;

/// A calibration message that cannot be used.
#[derive(Debug, Error, PartialEq)]
pub enum CalibError {
    /// `K` is not 9 numbers.
    #[error("field `K`: {len} values, expected 9 (3x3 row-major)")]
    KLength {
        /// Number of values.
        len: usize,
    },
    /// `K` is not an upper-triangular intrinsic matrix with positive focal lengths.
    #[error("field `K`: {k:?} is not [fx 0 cx; 0 fy cy; 0 0 1] with fx, fy > 0")]
    KShape {
        /// The values.
        k: Vec<f64>,
    },
    /// Zero width or height.
    #[error("field `width`/`height`: calibration size {width}x{height} is empty")]
    Empty {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// A lens model we do not implement, with non-zero coefficients.
    #[error("field `distortion_model`: unknown model `{model}` with D = {d:?} (known: plumb_bob, which librealsense calls `Brown Conrady`, and rational_polynomial; all-zero D is accepted under any name)")]
    UnknownModel {
        /// The coefficients.
        d: Vec<f64>,
        /// The model name.
        model: String,
    },
    /// A model whose name we know and whose non-zero coefficients we do not
    /// apply (librealsense's inverse and modified Brown–Conrady, fisheye).
    #[error("field `distortion_model`: `{model}` with D = {d:?} is not supported: {why}")]
    UnsupportedModel {
        /// The coefficients.
        d: Vec<f64>,
        /// The model name.
        model: String,
        /// Why.
        why: &'static str,
    },
    /// The number of coefficients does not fit the model.
    #[error("field `D`: {len} coefficients for model `{model}` (expected {expected})")]
    DLength {
        /// The model name.
        model: String,
        /// Number of values.
        len: usize,
        /// What the model takes.
        expected: &'static str,
    },
    /// A coefficient is NaN or infinite.
    #[error("field `D`: {d:?} has a non-finite coefficient")]
    DNotFinite {
        /// The coefficients.
        d: Vec<f64>,
    },
}

/// A lens distortion model (OpenCV's and ROS's conventions), acting on
/// normalised image coordinates (x, y) = (X/Z, Y/Z).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Distortion {
    /// No distortion.
    #[default]
    None,
    /// `plumb_bob`: D = [k1, k2, p1, p2, k3] (Brown–Conrady).
    PlumbBob([f64; 5]),
    /// `rational_polynomial`: D = [k1, k2, p1, p2, k3, k4, k5, k6].
    Rational([f64; 8]),
}

impl Distortion {
    /// Name of the model as ROS writes it (`plumb_bob` for none).
    #[must_use]
    pub fn model(&self) -> &'static str {
        match self {
            Self::None | Self::PlumbBob(_) => "plumb_bob",
            Self::Rational(_) => "rational_polynomial",
        }
    }

    /// The coefficients as ROS and OpenCV order them.
    #[must_use]
    pub fn coefficients(&self) -> Vec<f64> {
        match self {
            Self::None => vec![0.0; 5],
            Self::PlumbBob(d) => d.to_vec(),
            Self::Rational(d) => d.to_vec(),
        }
    }

    /// Parse a model name and coefficients. All-zero (or empty) D is
    /// [`Distortion::None`] under any model name.
    pub fn parse(model: &str, d: &[f64]) -> Result<Self, CalibError> {
        if d.iter().any(|x| !x.is_finite()) {
            return Err(CalibError::DNotFinite { d: d.to_vec() });
        }
        if d.iter().all(|&x| x == 0.0) {
            return Ok(Self::None);
        }
        let take = |n: usize| {
            let mut out = [0.0; 8];
            out[..d.len().min(n)].copy_from_slice(&d[..d.len().min(n)]);
            out
        };
        match model {
            // OpenCV takes 4 or 5 plumb-bob coefficients (k3 = 0 when absent).
            // librealsense's `Brown Conrady` (RS2_DISTORTION_BROWN_CONRADY)
            // is the same model with the same coefficient order.
            "plumb_bob" | "Brown Conrady" => match d.len() {
                4 | 5 => {
                    let c = take(5);
                    Ok(Self::PlumbBob([c[0], c[1], c[2], c[3], c[4]]))
                }
                len => Err(CalibError::DLength { model: model.to_owned(), len, expected: "4 or 5" }),
            },
            "rational_polynomial" => match d.len() {
                8 => Ok(Self::Rational(take(8))),
                len => Err(CalibError::DLength { model: model.to_owned(), len, expected: "8" }),
            },
            "Inverse Brown Conrady" => Err(CalibError::UnsupportedModel {
                d: d.to_vec(),
                model: model.to_owned(),
                why: "librealsense's inverse model maps distorted pixels to undistorted ones, the other direction \
                      from plumb_bob; its coefficients cannot be used as plumb_bob's",
            }),
            "Modified Brown Conrady" => Err(CalibError::UnsupportedModel {
                d: d.to_vec(),
                model: model.to_owned(),
                why: "librealsense's modified model applies the tangential terms to radially distorted points, \
                      which plumb_bob does not",
            }),
            "Kannala Brandt4" | "Ftheta" => Err(CalibError::UnsupportedModel {
                d: d.to_vec(),
                model: model.to_owned(),
                why: "fisheye models are not implemented",
            }),
            _ => Err(CalibError::UnknownModel { d: d.to_vec(), model: model.to_owned() }),
        }
    }

    /// True for [`Distortion::None`].
    #[must_use]
    pub fn is_none(&self) -> bool {
        matches!(self, Self::None)
    }

    /// Distorted normalised coordinates of (x, y), and the Jacobian
    /// `[[dxd/dx, dxd/dy], [dyd/dx, dyd/dy]]`.
    #[must_use]
    pub fn distort_with_jacobian(&self, x: f64, y: f64) -> ([f64; 2], [[f64; 2]; 2]) {
        let (k1, k2, p1, p2, k3, k4, k5, k6) = match *self {
            Self::None => return ([x, y], [[1.0, 0.0], [0.0, 1.0]]),
            Self::PlumbBob([k1, k2, p1, p2, k3]) => (k1, k2, p1, p2, k3, 0.0, 0.0, 0.0),
            Self::Rational([k1, k2, p1, p2, k3, k4, k5, k6]) => (k1, k2, p1, p2, k3, k4, k5, k6),
        };
        let r2 = x * x + y * y;
        let (r4, r6) = (r2 * r2, r2 * r2 * r2);
        let num = 1.0 + k1 * r2 + k2 * r4 + k3 * r6;
        let den = 1.0 + k4 * r2 + k5 * r4 + k6 * r6;
        let radial = num / den;
        // d(radial)/d(r2)
        let dnum = k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4;
        let dden = k4 + 2.0 * k5 * r2 + 3.0 * k6 * r4;
        let drad = (dnum * den - num * dden) / (den * den);
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        // d(r2)/dx = 2x, d(r2)/dy = 2y.
        let j00 = radial + x * drad * 2.0 * x + 2.0 * p1 * y + p2 * 6.0 * x;
        let j01 = x * drad * 2.0 * y + 2.0 * p1 * x + p2 * 2.0 * y;
        let j10 = y * drad * 2.0 * x + p1 * 2.0 * x + 2.0 * p2 * y;
        let j11 = radial + y * drad * 2.0 * y + p1 * 6.0 * y + 2.0 * p2 * x;
        ([xd, yd], [[j00, j01], [j10, j11]])
    }

    /// True where the lens model does not fold over at a point with
    /// Jacobian `j`: orientation kept and each axis still increasing. The
    /// one test of validity for both directions (projection and undistortion).
    #[must_use]
    pub fn unfolded(j: &[[f64; 2]; 2]) -> bool {
        let [[a, b], [c, d]] = *j;
        a * d - b * c > 0.0 && a > 0.0 && d > 0.0
    }

    /// Distorted normalised coordinates of (x, y).
    #[must_use]
    pub fn distort(&self, x: f64, y: f64) -> [f64; 2] {
        self.distort_with_jacobian(x, y).0
    }

    /// The undistorted (x, y) whose distortion is (xd, yd): Newton's method
    /// from (xd, yd), to a residual below 1e-14 (about 1e-11 px). `None`
    /// where it does not converge (outside the lens model's valid region).
    #[must_use]
    pub fn undistort(&self, xd: f64, yd: f64) -> Option<[f64; 2]> {
        if self.is_none() {
            return Some([xd, yd]);
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..50 {
            let ([fx, fy], [[a, b], [c, d]]) = self.distort_with_jacobian(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            if ex.abs() < 1e-14 && ey.abs() < 1e-14 {
                return Self::unfolded(&[[a, b], [c, d]]).then_some([x, y]);
            }
            let det = a * d - b * c;
            if !det.is_finite() || det.abs() < 1e-12 {
                return None;
            }
            x -= (d * ex - b * ey) / det;
            y -= (a * ey - c * ex) / det;
            if !(x.is_finite() && y.is_finite()) {
                return None;
            }
        }
        None
    }
}

/// Pinhole intrinsics and the lens model of a raw image.
#[derive(Debug, Clone, PartialEq)]
pub struct Intrinsics {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u, idx convention.
    pub cx: f64,
    /// Principal point v, idx convention.
    pub cy: f64,
    /// Skew term `K[0][1]` (0 for every real camera here).
    pub skew: f64,
    /// Lens distortion (of the normalised coordinates).
    pub distortion: Distortion,
}

impl Intrinsics {
    /// A pinhole camera without skew.
    #[must_use]
    pub fn new(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self { width, height, fx, fy, cx, cy, skew: 0.0, distortion: Distortion::None }
    }

    /// The same camera with lens distortion `d`.
    #[must_use]
    pub fn with_distortion(mut self, d: Distortion) -> Self {
        self.distortion = d;
        self
    }

    /// Read and validate a calibration message (`plumb_bob` and
    /// `rational_polynomial` lens models; any model with all-zero D).
    pub fn from_calibration(c: &CameraCalibration) -> Result<Self, CalibError> {
        if c.width == 0 || c.height == 0 {
            return Err(CalibError::Empty { width: c.width, height: c.height });
        }
        if c.k.len() != 9 {
            return Err(CalibError::KLength { len: c.k.len() });
        }
        let k = &c.k;
        let ok = k[0] > 0.0
            && k[4] > 0.0
            && k[3] == 0.0
            && k[6] == 0.0
            && k[7] == 0.0
            && (k[8] - 1.0).abs() < 1e-12
            && k.iter().all(|x| x.is_finite());
        if !ok {
            return Err(CalibError::KShape { k: k.clone() });
        }
        let distortion = Distortion::parse(&c.distortion_model, &c.d)?;
        Ok(Self { width: c.width, height: c.height, fx: k[0], fy: k[4], cx: k[2], cy: k[5], skew: k[1], distortion })
    }

    /// `K` row-major.
    #[must_use]
    pub fn k(&self) -> [f64; 9] {
        [self.fx, self.skew, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0]
    }

    /// The calibration message of these intrinsics (the lens model's name
    /// and D, R = identity, P = [K | 0]).
    #[must_use]
    pub fn to_calibration(&self, frame_id: &str, stamp_ns: u64) -> CameraCalibration {
        let k = self.k();
        CameraCalibration {
            timestamp: Some(crate::timestamp_from_ns(stamp_ns)),
            frame_id: frame_id.to_owned(),
            width: self.width,
            height: self.height,
            distortion_model: self.distortion.model().into(),
            d: self.distortion.coefficients(),
            k: k.to_vec(),
            r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: vec![k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0],
        }
    }

    /// Project a point in the camera's optical frame to idx pixel
    /// coordinates of the raw image (through the lens model); `None` if it is
    /// not in front of the camera, or lies where the lens model folds back
    /// (its Jacobian is not positive), so that no far-off point lands in the
    /// image.
    #[must_use]
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        if p[2] <= 0.0 {
            return None;
        }
        let (x, y) = (p[0] / p[2], p[1] / p[2]);
        let [x, y] = if self.distortion.is_none() {
            [x, y]
        } else {
            let ([xd, yd], j) = self.distortion.distort_with_jacobian(x, y);
            if !Distortion::unfolded(&j) {
                return None;
            }
            [xd, yd]
        };
        Some([self.fx * x + self.skew * y + self.cx, self.fy * y + self.cy])
    }

    /// Normalised undistorted coordinates (X/Z, Y/Z) of the ray through
    /// raw pixel (u, v); `None` outside the lens model's valid region.
    #[must_use]
    pub fn ray(&self, u: f64, v: f64) -> Option<[f64; 2]> {
        let y = (v - self.cy) / self.fy;
        let x = (u - self.cx - self.skew * y) / self.fx;
        self.distortion.undistort(x, y)
    }

    /// The point at depth `z_m` (along the optical axis) behind raw pixel
    /// (u, v). Outside the lens model's valid region (where undistortion
    /// does not converge) every coordinate is NaN, which no check accepts.
    #[must_use]
    pub fn back_project(&self, u: f64, v: f64, z_m: f64) -> [f64; 3] {
        match self.ray(u, v) {
            Some([x, y]) => [x * z_m, y * z_m, z_m],
            None => [f64::NAN; 3],
        }
    }

    /// Scale to an image resized by `factor` (idx convention: pixel centres
    /// move as (u + 0.5)·f − 0.5).
    #[must_use]
    pub fn scaled(&self, factor: f64, width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            fx: self.fx * factor,
            fy: self.fy * factor,
            cx: (self.cx + 0.5) * factor - 0.5,
            cy: (self.cy + 0.5) * factor - 0.5,
            skew: self.skew * factor,
            distortion: self.distortion,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roundtrip_and_projection() {
        let i = Intrinsics::new(640, 480, 525.0, 525.0, 319.5, 239.5);
        let back = Intrinsics::from_calibration(&i.to_calibration("cam", 0)).unwrap();
        assert_eq!(back, i);
        let p = i.back_project(100.0, 50.0, 2.0);
        let uv = i.project(p).unwrap();
        assert!((uv[0] - 100.0).abs() < 1e-12 && (uv[1] - 50.0).abs() < 1e-12);
        assert!(i.project([0.0, 0.0, -1.0]).is_none());
    }

    #[test]
    fn librealsense_model_names() {
        let d = [0.1, -0.05, 0.001, -0.002, 0.01];
        assert_eq!(Distortion::parse("Brown Conrady", &d).unwrap(), Distortion::parse("plumb_bob", &d).unwrap());
        let e = Distortion::parse("Inverse Brown Conrady", &d).unwrap_err().to_string();
        assert!(e.contains("`Inverse Brown Conrady`") && e.contains("not supported"), "{e}");
        // librealsense writes zero coefficients under these names too: no distortion.
        assert_eq!(Distortion::parse("Inverse Brown Conrady", &[0.0; 5]).unwrap(), Distortion::None);
        assert_eq!(Distortion::parse("None", &[0.0; 5]).unwrap(), Distortion::None);
        assert!(Distortion::parse("Modified Brown Conrady", &d).is_err());
    }

    #[test]
    fn bad_calibrations_name_the_field() {
        let i = Intrinsics::new(640, 480, 525.0, 525.0, 319.5, 239.5);
        let mut c = i.to_calibration("cam", 0);
        c.d[0] = 0.1;
        c.distortion_model = "equidistant".into();
        let e = Intrinsics::from_calibration(&c).unwrap_err();
        assert!(e.to_string().contains("unknown model `equidistant`"), "{e}");
        c.distortion_model = "rational_polynomial".into();
        let e = Intrinsics::from_calibration(&c).unwrap_err();
        assert!(e.to_string().contains("field `D`: 5 coefficients"), "{e}");
        c.d = vec![f64::NAN; 5];
        assert!(matches!(Intrinsics::from_calibration(&c), Err(CalibError::DNotFinite { .. })));
        let mut c = i.to_calibration("cam", 0);
        c.k.pop();
        assert_eq!(Intrinsics::from_calibration(&c).unwrap_err(), CalibError::KLength { len: 8 });
        let mut c = i.to_calibration("cam", 0);
        c.k[0] = 0.0;
        assert!(matches!(Intrinsics::from_calibration(&c), Err(CalibError::KShape { .. })));
    }

    #[test]
    fn distortion_roundtrips_and_matches_finite_differences() {
        let models = [
            Distortion::PlumbBob([-0.28, 0.09, 1.2e-3, -8e-4, -0.015]),
            Distortion::Rational([0.9, -0.3, 5e-4, 7e-4, 0.05, 1.25, -0.12, 0.08]),
        ];
        for d in models {
            let i = Intrinsics::new(640, 480, 520.0, 521.0, 318.2, 241.7).with_distortion(d);
            let back = Intrinsics::from_calibration(&i.to_calibration("cam", 0)).unwrap();
            assert_eq!(back, i);
            for &(u, v) in &[(0.0, 0.0), (639.0, 479.0), (320.0, 240.0), (12.5, 400.25)] {
                let p = i.back_project(u, v, 1.7);
                let uv = i.project(p).unwrap();
                assert!((uv[0] - u).abs() < 1e-9 && (uv[1] - v).abs() < 1e-9, "{d:?} {uv:?} vs ({u},{v})");
            }
            let (x, y, h) = (0.31, -0.22, 1e-7);
            let (_, j) = d.distort_with_jacobian(x, y);
            let fd = |dx: f64, dy: f64| d.distort(x + dx, y + dy);
            let (px, mx, py, my) = (fd(h, 0.0), fd(-h, 0.0), fd(0.0, h), fd(0.0, -h));
            let num = [
                [(px[0] - mx[0]) / (2.0 * h), (py[0] - my[0]) / (2.0 * h)],
                [(px[1] - mx[1]) / (2.0 * h), (py[1] - my[1]) / (2.0 * h)],
            ];
            for r in 0..2 {
                for c in 0..2 {
                    assert!((num[r][c] - j[r][c]).abs() < 1e-6, "{d:?} J[{r}][{c}] {} vs {}", j[r][c], num[r][c]);
                }
            }
        }
        // Far outside the image the plumb-bob polynomial folds back: not projected.
        let i = Intrinsics::new(640, 480, 520.0, 521.0, 318.2, 241.7).with_distortion(models[0]);
        assert!(i.project([3.0, 0.0, 1.0]).is_none());
    }

    #[test]
    fn scaling_keeps_pixel_centres() {
        // A 4-pixel-wide image halved: idx 0.5 (the edge between pixels 0 and 1)
        // maps to idx 0 of the half image... check through a projection.
        let i = Intrinsics::new(4, 4, 2.0, 2.0, 1.5, 1.5);
        let h = i.scaled(0.5, 2, 2);
        assert!((h.cx - 0.5).abs() < 1e-12);
        assert!((h.fx - 1.0).abs() < 1e-12);
    }
}
