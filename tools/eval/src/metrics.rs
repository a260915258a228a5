//! The method's error statistics (geometry.md, "Metrics"): mean, median,
//! the 75/90/95 % quantiles with numpy's default linear interpolation,
//! PCK@k (fraction of keypoints with error < k px) and the AUC of PCK@1…100;
//! and the camera-motion bins the invariance study groups by.

use serde::{Deserialize, Serialize};

/// The PCK thresholds of the method's table, px.
pub const PCK_THRESHOLDS_PX: [u32; 5] = [3, 5, 10, 25, 50];
/// The AUC runs over PCK@1…`AUC_MAX_PX`.
pub const AUC_MAX_PX: u32 = 100;

/// Linear-interpolation quantile of sorted values (numpy's default
/// `method="linear"`): `h = (n − 1)·q`, `x[⌊h⌋] + (h − ⌊h⌋)·(x[⌊h⌋+1] − x[⌊h⌋])`.
/// NaN for no values.
#[must_use]
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let h = (sorted.len() - 1) as f64 * q.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    let t = h - lo as f64;
    // numpy's `_lerp`: a + t·(b − a), switched to b − (1 − t)·(b − a) for t ≥ 0.5.
    let (a, b) = (sorted[lo], sorted[hi]);
    let diff = b - a;
    if t >= 0.5 {
        b - diff * (1.0 - t)
    } else {
        a + diff * t
    }
}

/// Fraction of `sorted` values strictly below `k`.
#[must_use]
pub fn pck_sorted(sorted: &[f64], k: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted.partition_point(|&e| e < k) as f64 / sorted.len() as f64
}

/// The statistics of one group of keypoint errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Number of keypoints (valid entries).
    pub count: usize,
    /// Mean error, px (null when empty).
    pub mean_px: Option<f64>,
    /// Median error, px.
    pub median_px: Option<f64>,
    /// 75 % quantile, px.
    pub q75_px: Option<f64>,
    /// 90 % quantile, px.
    pub q90_px: Option<f64>,
    /// 95 % quantile, px.
    pub q95_px: Option<f64>,
    /// PCK@k for k in [`PCK_THRESHOLDS_PX`], as `(k, fraction)`.
    pub pck: Vec<(u32, f64)>,
    /// AUC = (1/100)·Σ_{k=1..100} PCK@k.
    pub auc: Option<f64>,
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

impl Summary {
    /// The statistics of `errors_px` (any order; NaN is not allowed).
    #[must_use]
    pub fn of(errors_px: &[f64]) -> Self {
        let mut sorted = errors_px.to_vec();
        sorted.sort_unstable_by(f64::total_cmp);
        Self::of_sorted(&sorted)
    }

    /// The statistics of already sorted errors.
    #[must_use]
    pub fn of_sorted(sorted: &[f64]) -> Self {
        let n = sorted.len();
        // Fixed summation order (sorted) → identical bytes for any thread count.
        let mean = if n == 0 { f64::NAN } else { sorted.iter().sum::<f64>() / n as f64 };
        let auc = if n == 0 {
            f64::NAN
        } else {
            (1..=AUC_MAX_PX).map(|k| pck_sorted(sorted, f64::from(k))).sum::<f64>() / f64::from(AUC_MAX_PX)
        };
        Self {
            count: n,
            mean_px: finite(mean),
            median_px: finite(quantile_sorted(sorted, 0.5)),
            q75_px: finite(quantile_sorted(sorted, 0.75)),
            q90_px: finite(quantile_sorted(sorted, 0.90)),
            q95_px: finite(quantile_sorted(sorted, 0.95)),
            pck: if n == 0 {
                Vec::new()
            } else {
                PCK_THRESHOLDS_PX.iter().map(|&k| (k, pck_sorted(sorted, f64::from(k)))).collect()
            },
            auc: finite(auc),
        }
    }

    /// PCK at threshold `k` px if it is one of the reported thresholds.
    #[must_use]
    pub fn pck_at(&self, k: u32) -> Option<f64> {
        self.pck.iter().find(|(t, _)| *t == k).map(|&(_, f)| f)
    }
}

/// PCK@1…`max_px` of sorted errors (the PCK curve).
#[must_use]
pub fn pck_curve(sorted: &[f64], max_px: u32) -> Vec<f64> {
    (1..=max_px).map(|k| pck_sorted(sorted, f64::from(k))).collect()
}

/// Which camera motion a bin set groups by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Motion {
    /// |twist_deg|: rotation about the optical axis (binned by magnitude).
    Twist,
    /// tilt_deg: angle between the optical axes.
    Tilt,
    /// zoom = median Z_a / Z_b.
    Zoom,
}

impl Motion {
    /// All three, in table order.
    pub const ALL: [Self; 3] = [Self::Twist, Self::Tilt, Self::Zoom];

    /// Column of the `motion` array (twist_deg, tilt_deg, zoom).
    #[must_use]
    pub fn column(self) -> usize {
        self as usize
    }

    /// Name as in JSON and plot file names.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Twist => "twist",
            Self::Tilt => "tilt",
            Self::Zoom => "zoom",
        }
    }

    /// The value binned for a pair's motion row: |twist|, tilt, zoom.
    #[must_use]
    pub fn value(self, motion: [f64; 3]) -> f64 {
        match self {
            Self::Twist => motion[0].abs(),
            Self::Tilt => motion[1],
            Self::Zoom => motion[2],
        }
    }

    /// Axis label with unit.
    #[must_use]
    pub fn label(self) -> &'static str {
        match self {
            Self::Twist => "|TWIST| DEG",
            Self::Tilt => "TILT DEG",
            Self::Zoom => "ZOOM ZA/ZB",
        }
    }
}

/// Bin edges per motion: bin i is `[edges[i], edges[i+1])`, the last bin
/// closed on the right; values outside all bins are counted apart.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MotionBins {
    /// |twist_deg| edges.
    pub twist_deg: Vec<f64>,
    /// tilt_deg edges.
    pub tilt_deg: Vec<f64>,
    /// zoom edges.
    pub zoom: Vec<f64>,
}

impl Default for MotionBins {
    fn default() -> Self {
        Self {
            twist_deg: vec![0.0, 15.0, 30.0, 45.0, 90.0, 135.0, 180.0],
            tilt_deg: vec![0.0, 5.0, 10.0, 15.0, 20.0, 30.0, 45.0, 90.0],
            zoom: vec![0.0, 0.5, 0.67, 0.8, 0.91, 1.1, 1.25, 1.5, 2.0, f64::INFINITY],
        }
    }
}

/// Bin edges that are not strictly increasing.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{motion} bin edges {edges}: need at least two strictly increasing, non-NaN edges")]
pub struct BinEdgesError {
    /// Which motion.
    pub motion: &'static str,
    /// The edges as given.
    pub edges: String,
}

impl MotionBins {
    /// The edges of `m`.
    #[must_use]
    pub fn edges(&self, m: Motion) -> &[f64] {
        match m {
            Motion::Twist => &self.twist_deg,
            Motion::Tilt => &self.tilt_deg,
            Motion::Zoom => &self.zoom,
        }
    }

    /// Check every edge list.
    pub fn validate(&self) -> Result<(), BinEdgesError> {
        for m in Motion::ALL {
            let e = self.edges(m);
            if e.len() < 2 || e.iter().any(|x| x.is_nan()) || e.windows(2).any(|w| w[0] >= w[1]) {
                return Err(BinEdgesError { motion: m.name(), edges: format!("{e:?}") });
            }
        }
        Ok(())
    }

    /// The bin of `value` for motion `m`, or None outside the edges (or NaN).
    #[must_use]
    pub fn bin_of(&self, m: Motion, value: f64) -> Option<usize> {
        bin_index(self.edges(m), value)
    }
}

/// The bin of `value` among `edges` (`[e_i, e_{i+1})`, the last bin closed).
#[must_use]
pub fn bin_index(edges: &[f64], value: f64) -> Option<usize> {
    let n = edges.len();
    if n < 2 || value.is_nan() || value < edges[0] || value > edges[n - 1] {
        return None;
    }
    // Number of edges ≤ value, minus one; the last edge belongs to the last bin.
    let i = edges.partition_point(|&e| e <= value);
    Some((i - 1).min(n - 2))
}

/// Parse comma-separated bin edges (`inf` allowed).
pub fn parse_edges(motion: &'static str, s: &str) -> Result<Vec<f64>, BinEdgesError> {
    let bad = || BinEdgesError { motion, edges: s.to_owned() };
    s.split(',')
        .map(|x| match x.trim() {
            "inf" | "+inf" => Ok(f64::INFINITY),
            t => t.parse::<f64>().map_err(|_| bad()),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_numpy_linear() {
        // numpy.quantile([1, 2, 3, 4], [.5, .75, .9, .95]) = 2.5, 3.25, 3.7, 3.85
        let x = [4.0, 1.0, 3.0, 2.0];
        let s = Summary::of(&x);
        assert_eq!(s.median_px, Some(2.5));
        assert_eq!(s.q75_px, Some(3.25));
        assert!((s.q90_px.unwrap() - 3.7).abs() < 1e-12);
        assert!((s.q95_px.unwrap() - 3.85).abs() < 1e-12);
        assert_eq!(s.mean_px, Some(2.5));
        // Odd count: the median is the middle value.
        assert_eq!(Summary::of(&[7.0, 1.0, 100.0]).median_px, Some(7.0));
        // One value: every quantile is that value.
        let one = Summary::of(&[5.0]);
        assert_eq!((one.median_px, one.q95_px), (Some(5.0), Some(5.0)));
    }

    #[test]
    fn pck_is_strictly_below_and_auc_sums_the_curve() {
        // Errors 0, 2.9, 3 (not < 3), 4.99, 10, 60.
        let e = [0.0, 2.9, 3.0, 4.99, 10.0, 60.0];
        let s = Summary::of(&e);
        assert_eq!(s.pck_at(3), Some(2.0 / 6.0));
        assert_eq!(s.pck_at(5), Some(4.0 / 6.0));
        assert_eq!(s.pck_at(10), Some(4.0 / 6.0));
        assert_eq!(s.pck_at(25), Some(5.0 / 6.0));
        assert_eq!(s.pck_at(50), Some(5.0 / 6.0));
        // AUC by hand: PCK@k for k = 1..100:
        // 0 < k for all k → 1 (100 terms); 2.9 < k for k ≥ 3 → 98; 3 < k for k ≥ 4 → 97;
        // 4.99 < k for k ≥ 5 → 96; 10 < k for k ≥ 11 → 90; 60 < k for k ≥ 61 → 40.
        let want = f64::from(100 + 98 + 97 + 96 + 90 + 40) / 6.0 / 100.0;
        assert!((s.auc.unwrap() - want).abs() < 1e-12, "{:?} vs {want}", s.auc);
        // All zero errors: AUC 1, every PCK 1.
        let z = Summary::of(&[0.0; 10]);
        assert_eq!(z.auc, Some(1.0));
        assert!(z.pck.iter().all(|&(_, f)| f == 1.0));
    }

    #[test]
    fn paper_like_figures_from_squared_integer_errors() {
        // Errors √0 … √19: median (√9 + √10)/2, q75 and q90 by hand.
        let e: Vec<f64> = (0..20).map(|i| f64::from(i).sqrt()).collect();
        let s = Summary::of(&e);
        assert!((s.median_px.unwrap() - f64::midpoint(3.0, 10f64.sqrt())).abs() < 1e-12);
        // h = 19·0.75 = 14.25 → √14 + 0.25·(√15 − √14).
        assert!((s.q75_px.unwrap() - (14f64.sqrt() + 0.25 * (15f64.sqrt() - 14f64.sqrt()))).abs() < 1e-12);
        // PCK@3: √i < 3 ⇔ i < 9 → 9 of 20.
        assert_eq!(s.pck_at(3), Some(0.45));
    }

    #[test]
    fn empty_groups_have_no_figures() {
        let s = Summary::of(&[]);
        assert_eq!(s.count, 0);
        assert!(s.mean_px.is_none() && s.median_px.is_none() && s.auc.is_none() && s.pck.is_empty());
    }

    #[test]
    fn motion_binning() {
        let b = MotionBins::default();
        b.validate().unwrap();
        assert_eq!(b.bin_of(Motion::Twist, Motion::Twist.value([-20.0, 0.0, 1.0])), Some(1));
        assert_eq!(b.bin_of(Motion::Twist, 0.0), Some(0));
        assert_eq!(b.bin_of(Motion::Twist, 15.0), Some(1), "left-closed");
        assert_eq!(b.bin_of(Motion::Twist, 180.0), Some(5), "last bin closed on the right");
        assert_eq!(b.bin_of(Motion::Tilt, 95.0), None);
        assert_eq!(b.bin_of(Motion::Tilt, f64::NAN), None);
        assert_eq!(b.bin_of(Motion::Zoom, 1.0), Some(4));
        assert_eq!(b.bin_of(Motion::Zoom, 7.0), Some(8));
        assert_eq!(parse_edges("zoom", "0, 1,inf").unwrap(), [0.0, 1.0, f64::INFINITY]);
        assert!(parse_edges("zoom", "0,x").is_err());
        let bad = MotionBins { tilt_deg: vec![0.0, 5.0, 5.0], ..MotionBins::default() };
        assert_eq!(bad.validate().unwrap_err().motion, "tilt");
    }
}
