//! A camera's calibration as a recording states it (its CameraInfo or
//! CameraCalibration), for the scan, the registration and the tables.

use donkit_schemas::calib::Intrinsics;
use donkit_schemas::msg;

/// A calibration of a camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Calib {
    /// Stamp of the calibration message.
    pub stamp_ns: u64,
    /// K (row-major) and size.
    pub k: [f64; 9],
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Lens model name (`plumb_bob`, `rational_polynomial`).
    pub model: String,
    /// Image size.
    pub width: u32,
    /// Image size.
    pub height: u32,
}

impl Calib {
    /// The same calibration, whatever the stamps.
    #[must_use]
    pub fn same_as(&self, other: &Self) -> bool {
        self.k == other.k
            && self.d == other.d
            && self.model == other.model
            && self.width == other.width
            && self.height == other.height
    }

    /// Pinhole intrinsics with the lens model, or why not.
    pub fn intrinsics(&self) -> Result<Intrinsics, donkit_schemas::calib::CalibError> {
        Intrinsics::from_calibration(&msg::CameraCalibration {
            width: self.width,
            height: self.height,
            k: self.k.to_vec(),
            d: self.d.clone(),
            distortion_model: self.model.clone(),
            ..Default::default()
        })
    }
}
