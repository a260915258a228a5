//! The parameters of one augmented view (`aug.json`), torchvision's
//! argument names: what a replay needs to redo a view exactly.

use serde::{Deserialize, Serialize};

/// Affine parameters, torchvision argument names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Affine {
    /// Applied?
    pub applied: bool,
    /// Degrees.
    pub angle: f64,
    /// Pixels (integers).
    pub translate: [i64; 2],
    /// Scale factor.
    pub scale: f64,
    /// Degrees (x, y).
    pub shear: [f64; 2],
}

/// Perspective parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Perspective {
    /// Applied?
    pub applied: bool,
    /// Start points TL, TR, BR, BL (x, y).
    pub startpoints: [[i64; 2]; 4],
    /// End points TL, TR, BR, BL (x, y).
    pub endpoints: [[i64; 2]; 4],
}

/// Resized-crop parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Crop {
    /// Applied?
    pub applied: bool,
    /// Top row.
    pub top: i64,
    /// Left column.
    pub left: i64,
    /// Crop height.
    pub height: i64,
    /// Crop width.
    pub width: i64,
    /// Output size [H, W].
    pub size: [u32; 2],
}

/// Colour-jitter parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Jitter {
    /// Applied?
    pub applied: bool,
    /// Order of application: 0 brightness, 1 contrast, 2 saturation, 3 hue.
    pub order: [u8; 4],
    /// Brightness factor.
    pub brightness: f64,
    /// Contrast factor.
    pub contrast: f64,
    /// Saturation factor.
    pub saturation: f64,
    /// Hue shift.
    pub hue: f64,
}

impl Jitter {
    /// No colour change (not applied; factors 1, hue 0, the identity order).
    #[must_use]
    pub fn none() -> Self {
        Self { applied: false, order: [0, 1, 2, 3], brightness: 1.0, contrast: 1.0, saturation: 1.0, hue: 0.0 }
    }
}

/// All parameters of one view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewParams {
    /// Colour jitter (applied first, on the original).
    pub jitter: Jitter,
    /// RandomAffine.
    pub affine: Affine,
    /// RandomPerspective.
    pub perspective: Perspective,
    /// RandomResizedCrop.
    pub crop: Crop,
}

impl ViewParams {
    /// These parameters with another colour jitter.
    #[must_use]
    pub fn clone_with_jitter(&self, j: &Jitter) -> Self {
        Self { jitter: j.clone(), ..self.clone() }
    }
}

/// One pair of `aug.json`: both views, the valid rows of `corr.npy`, and
/// the view draws it took.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairParams {
    /// View 1.
    pub view1: ViewParams,
    /// View 2.
    pub view2: ViewParams,
    /// Valid rows of the pair's `corr.npy` slice.
    pub count: usize,
    /// View draws needed (≥ 1).
    pub tries: u32,
}
