//! Camera intrinsics from `foxglove.CameraCalibration`, in the idx pixel
//! convention (pixel (u, v) has its centre at integer (u, v); u = column).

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
    /// Non-zero distortion: images must be undistorted until undistortion is implemented.
    #[error("field `D`: distortion {d:?} (model `{model}`) is not zero; images must be undistorted (undistortion is not implemented)")]
    Distorted {
        /// The coefficients.
        d: Vec<f64>,
        /// The model name.
        model: String,
    },
}

/// Pinhole intrinsics of an undistorted image.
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
}

impl Intrinsics {
    /// A pinhole camera without skew.
    #[must_use]
    pub fn new(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self { width, height, fx, fy, cx, cy, skew: 0.0 }
    }

    /// Read and validate a calibration message; distortion must be zero.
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
        if c.d.iter().any(|&d| d != 0.0) {
            return Err(CalibError::Distorted { d: c.d.clone(), model: c.distortion_model.clone() });
        }
        Ok(Self { width: c.width, height: c.height, fx: k[0], fy: k[4], cx: k[2], cy: k[5], skew: k[1] })
    }

    /// `K` row-major.
    #[must_use]
    pub fn k(&self) -> [f64; 9] {
        [self.fx, self.skew, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0]
    }

    /// The calibration message of these intrinsics (plumb-bob with D = 0,
    /// R = identity, P = [K | 0]).
    #[must_use]
    pub fn to_calibration(&self, frame_id: &str, stamp_ns: u64) -> CameraCalibration {
        let k = self.k();
        CameraCalibration {
            timestamp: Some(crate::timestamp_from_ns(stamp_ns)),
            frame_id: frame_id.to_owned(),
            width: self.width,
            height: self.height,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k: k.to_vec(),
            r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: vec![k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0],
        }
    }

    /// Project a point in the camera's optical frame to idx pixel
    /// coordinates; `None` if it is not in front of the camera.
    #[must_use]
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        if p[2] <= 0.0 {
            return None;
        }
        let (x, y) = (p[0] / p[2], p[1] / p[2]);
        Some([self.fx * x + self.skew * y + self.cx, self.fy * y + self.cy])
    }

    /// The point at depth `z_m` (along the optical axis) behind pixel (u, v).
    #[must_use]
    pub fn back_project(&self, u: f64, v: f64, z_m: f64) -> [f64; 3] {
        let y = (v - self.cy) / self.fy;
        let x = (u - self.cx - self.skew * y) / self.fx;
        [x * z_m, y * z_m, z_m]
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
    fn bad_calibrations_name_the_field() {
        let i = Intrinsics::new(640, 480, 525.0, 525.0, 319.5, 239.5);
        let mut c = i.to_calibration("cam", 0);
        c.d[0] = 0.1;
        let e = Intrinsics::from_calibration(&c).unwrap_err();
        assert!(e.to_string().contains("field `D`"), "{e}");
        let mut c = i.to_calibration("cam", 0);
        c.k.pop();
        assert_eq!(Intrinsics::from_calibration(&c).unwrap_err(), CalibError::KLength { len: 8 });
        let mut c = i.to_calibration("cam", 0);
        c.k[0] = 0.0;
        assert!(matches!(Intrinsics::from_calibration(&c), Err(CalibError::KShape { .. })));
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
