//! Grasp preference heatmaps (geometry.md, "Grasp preference heatmap"):
//! a keypoint database of clicked pixels (a JSON list of `{image, u, v}`),
//! the descriptors `d_j` read at those pixels, and per descriptor image
//! `I_d` the fused map `h(u, v) = (1/J) Σ_j exp(−dist(I_d(u, v), d_j) / η)`
//! with `dist = 1 − cos` of the normalised descriptors, so `h ∈ [0, 1]`.
//! Written as float32 H×W `.npy` and as a colour-mapped PNG, optionally
//! blended over the RGB frame.

use donkit_eval::desc::{self, DescError, DescImage};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Why a heatmap cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum HeatmapError {
    /// The keypoint database cannot be read.
    #[error("keypoint database {path}: {reason}")]
    Database {
        /// The JSON file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A click outside its image.
    #[error("keypoint database entry {entry} ({image}): pixel ({u}, {v}) is outside the {width}×{height} image")]
    OutOfRange {
        /// Entry index.
        entry: usize,
        /// The image.
        image: String,
        /// u as given.
        u: f64,
        /// v as given.
        v: f64,
        /// Image width.
        width: usize,
        /// Image height.
        height: usize,
    },
    /// Descriptors of different dimensions.
    #[error("{path}: descriptor dimension {got}, the keypoint database has {want}")]
    Dimension {
        /// The image.
        path: PathBuf,
        /// Its D.
        got: usize,
        /// The database's D.
        want: usize,
    },
    /// A descriptor image.
    #[error(transparent)]
    Desc(#[from] DescError),
    /// An output file.
    #[error("writing {path}: {reason}")]
    Output {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
}

/// One clicked pixel.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
pub struct Click {
    /// A sample key (`<scene>-NNNNNN`, looked up as `DESC/<key>.npy`) or a path to an `.npy`.
    pub image: String,
    /// Column (idx convention, rounded to the nearest pixel).
    pub u: f64,
    /// Row.
    pub v: f64,
}

/// Read the keypoint database (a JSON list of clicks).
pub fn read_clicks(path: &Path) -> Result<Vec<Click>, HeatmapError> {
    let fail = |reason: String| HeatmapError::Database { path: path.to_owned(), reason };
    let b = std::fs::read(path).map_err(|e| fail(e.to_string()))?;
    let clicks: Vec<Click> = serde_json::from_slice(&b).map_err(|e| fail(e.to_string()))?;
    if clicks.is_empty() {
        return Err(fail("no entries".into()));
    }
    Ok(clicks)
}

/// The descriptor file of `image`: an `.npy` path as given (relative to
/// `base`), else `desc_dir/<key>.npy`.
#[must_use]
pub fn resolve(image: &str, desc_dir: &Path, base: &Path) -> PathBuf {
    if Path::new(image).extension().is_some_and(|e| e == "npy") {
        base.join(image)
    } else {
        desc_dir.join(format!("{image}.npy"))
    }
}

fn normalised(d: &[f32]) -> Vec<f32> {
    let n = d.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>().sqrt();
    if n > 0.0 {
        d.iter().map(|&x| (f64::from(x) / n) as f32).collect()
    } else {
        vec![0.0; d.len()]
    }
}

/// The normalised descriptors `d_j` at the clicks, reading each image once;
/// `path_of` maps an entry's `image` to its descriptor file.
pub fn keypoint_descriptors(
    clicks: &[Click],
    path_of: &dyn Fn(&str) -> PathBuf,
) -> Result<Vec<Vec<f32>>, HeatmapError> {
    let mut by_image: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, c) in clicks.iter().enumerate() {
        by_image.entry(c.image.as_str()).or_default().push(i);
    }
    let mut out: Vec<Option<Vec<f32>>> = vec![None; clicks.len()];
    let mut dim = None;
    for (image, entries) in by_image {
        let path = path_of(image);
        let img = desc::read_desc(&path)?;
        if *dim.get_or_insert(img.dim) != img.dim {
            return Err(HeatmapError::Dimension { path, got: img.dim, want: dim.unwrap_or(0) });
        }
        for i in entries {
            let c = &clicks[i];
            let (x, y) = (c.u.round(), c.v.round());
            if !(x >= 0.0 && y >= 0.0 && (x as usize) < img.width && (y as usize) < img.height) {
                return Err(HeatmapError::OutOfRange {
                    entry: i,
                    image: c.image.clone(),
                    u: c.u,
                    v: c.v,
                    width: img.width,
                    height: img.height,
                });
            }
            out[i] = Some(normalised(img.at(x as usize, y as usize)));
        }
    }
    Ok(out.into_iter().map(|d| d.expect("every entry filled")).collect())
}

/// The fused heatmap of `img` for the normalised keypoint descriptors `keys`
/// with temperature `eta`: H·W values in [0, 1], row-major.
#[must_use]
pub fn heatmap(img: &DescImage, keys: &[Vec<f32>], eta: f64) -> Vec<f32> {
    let d = img.dim;
    let j = keys.len().max(1) as f64;
    img.data
        .par_chunks(d)
        .map(|p| {
            let n = normalised(p);
            let sum: f64 = keys
                .iter()
                .map(|k| {
                    let cos = n.iter().zip(k).map(|(&a, &b)| f64::from(a) * f64::from(b)).sum::<f64>().clamp(-1.0, 1.0);
                    (-(1.0 - cos) / eta).exp()
                })
                .sum();
            ((sum / j) as f32).clamp(0.0, 1.0)
        })
        .collect()
}

/// The colour of `t ∈ [0, 1]` on a dark-to-bright perceptual ramp (inferno-like).
#[must_use]
pub fn colormap(t: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 5] =
        [[0.0, 0.0, 4.0], [87.0, 16.0, 110.0], [188.0, 55.0, 84.0], [249.0, 142.0, 9.0], [252.0, 255.0, 164.0]];
    let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 } * 4.0;
    let i = (t.floor() as usize).min(3);
    let f = t - i as f32;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    [0, 1, 2].map(|c| (a[c] + f * (b[c] - a[c])).round() as u8)
}

/// How the heatmap is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderSettings {
    /// Opacity of the colour map at t = 1 over the RGB frame; a pixel's
    /// opacity is `alpha · t`, so cold regions leave the frame visible.
    pub alpha: f32,
    /// Map [min h, max h] of the image (instead of [0, 1]) onto the colour ramp.
    pub stretch: bool,
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self { alpha: 0.8, stretch: false }
    }
}

/// The heatmap as a colour image, blended over `rgb` when given (and of the same size).
#[must_use]
pub fn render(
    h: &[f32],
    width: usize,
    height: usize,
    rgb: Option<&image::RgbImage>,
    s: RenderSettings,
) -> image::RgbImage {
    let (lo, hi) = if s.stretch {
        h.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)))
    } else {
        (0.0, 1.0)
    };
    let span = if hi > lo { hi - lo } else { 1.0 };
    image::RgbImage::from_fn(width as u32, height as u32, |x, y| {
        let t = ((h[y as usize * width + x as usize] - lo) / span).clamp(0.0, 1.0);
        let c = colormap(t);
        match rgb.filter(|r| r.width() as usize == width && r.height() as usize == height) {
            Some(r) => {
                let p = r.get_pixel(x, y).0;
                let a = s.alpha * t;
                image::Rgb([0, 1, 2].map(|i| (a * f32::from(c[i]) + (1.0 - a) * f32::from(p[i])).round() as u8))
            }
            None => image::Rgb(c),
        }
    })
}

/// Write `<out>/<name>.heat.npy` (float32 H×W) and `<out>/<name>.heat.png`.
pub fn write_outputs(
    out: &Path,
    name: &str,
    h: &[f32],
    width: usize,
    height: usize,
    rgb: Option<&image::RgbImage>,
    look: RenderSettings,
) -> Result<(PathBuf, PathBuf), HeatmapError> {
    std::fs::create_dir_all(out).map_err(|e| HeatmapError::Output { path: out.to_owned(), reason: e.to_string() })?;
    let npy = out.join(format!("{name}.heat.npy"));
    let png = out.join(format!("{name}.heat.png"));
    let arr = donkit_format::npy::Array::f32(&[height, width], h);
    std::fs::write(&npy, arr.to_npy())
        .map_err(|e| HeatmapError::Output { path: npy.clone(), reason: e.to_string() })?;
    render(h, width, height, rgb, look)
        .save_with_format(&png, image::ImageFormat::Png)
        .map_err(|e| HeatmapError::Output { path: png.clone(), reason: e.to_string() })?;
    Ok((npy, png))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(data: Vec<f32>, w: usize, h: usize, d: usize) -> DescImage {
        DescImage { width: w, height: h, dim: d, data }
    }

    #[test]
    fn hand_computed_values() {
        // Pixels: (1, 0) = the key, (0, 1) orthogonal, (−1, 0) opposite, (2, 0) same direction.
        let im = img(vec![1.0, 0.0, 0.0, 1.0, -1.0, 0.0, 2.0, 0.0], 4, 1, 2);
        let keys = vec![normalised(&[3.0, 0.0])];
        let h = heatmap(&im, &keys, 0.5);
        let want = [1.0, (-1.0f64 / 0.5).exp(), (-2.0f64 / 0.5).exp(), 1.0];
        for (a, b) in h.iter().zip(want) {
            assert!((f64::from(*a) - b).abs() < 1e-6, "{h:?} vs {want:?}");
        }
        // Two keys: the mean of the two terms. Pixel (0, 1) against keys (1, 0) and (0, 1):
        // (exp(−1/η) + 1) / 2.
        let keys2 = vec![normalised(&[1.0, 0.0]), normalised(&[0.0, 5.0])];
        let h2 = heatmap(&im, &keys2, 0.25);
        assert!((f64::from(h2[1]) - f64::midpoint((-4.0f64).exp(), 1.0)).abs() < 1e-6);
        assert!(h2.iter().all(|v| (0.0..=1.0).contains(v)));
    }

    #[test]
    fn values_lie_in_unit_interval_for_any_descriptors() {
        let mut s = 17u64;
        let data: Vec<f32> = (0..30 * 20 * 8)
            .map(|_| {
                s = s.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                (s >> 40) as f32 / 8.0e6 - 1.0
            })
            .collect();
        let mut im = img(data, 30, 20, 8);
        im.data[..8].fill(0.0); // a zero descriptor: cos = 0
        let keys: Vec<Vec<f32>> = (0..5).map(|i| normalised(im.at(i * 3 + 1, i))).collect();
        for eta in [0.01, 0.1, 1.0, 10.0] {
            let h = heatmap(&im, &keys, eta);
            assert!(h.iter().all(|v| (0.0..=1.0).contains(v)), "eta {eta}");
            // The clicked pixels score at least 1/J (their own term is exp(0) = 1).
            assert!(h[30 + 4] >= 0.2 - 1e-6);
        }
        assert!((heatmap(&im, &keys, 1.0)[0] - (-1.0f32).exp()).abs() < 1e-6, "zero descriptor: dist 1");
    }

    #[test]
    fn database_clicks_are_read_and_checked() {
        let dir = tempfile::tempdir().unwrap();
        let im = img(vec![1.0, 0.0, 0.0, 1.0, 0.5, 0.5, 0.0, 2.0], 2, 2, 2);
        std::fs::write(dir.path().join("s-000000.npy"), im.to_npy()).unwrap();
        let db = dir.path().join("clicks.json");
        std::fs::write(&db, r#"[{"image": "s-000000", "u": 1, "v": 0}, {"image": "s-000000", "u": 0.2, "v": 1.4}]"#)
            .unwrap();
        let clicks = read_clicks(&db).unwrap();
        let ddir = dir.path().to_owned();
        let keys = keypoint_descriptors(&clicks, &|i| resolve(i, &ddir, &ddir)).unwrap();
        assert_eq!(keys, [vec![0.0, 1.0], normalised(&[0.5, 0.5])]);
        let bad = vec![Click { image: "s-000000".into(), u: 2.0, v: 0.0 }];
        let e = keypoint_descriptors(&bad, &|i| resolve(i, &ddir, &ddir)).unwrap_err().to_string();
        assert!(e.contains("outside the 2×2"), "{e}");
        let h = heatmap(&im, &keys, 0.1);
        let (npy, png) = write_outputs(dir.path(), "s-000000", &h, 2, 2, None, RenderSettings::default()).unwrap();
        let back = donkit_format::npy::parse_npy(&std::fs::read(npy).unwrap()).unwrap();
        assert_eq!(back.shape, [2, 2]);
        assert_eq!(image::open(png).unwrap().to_rgb8().get_pixel(1, 0).0, colormap(h[1]));
        assert_eq!(colormap(0.0), [0, 0, 4]);
        assert_eq!(colormap(1.0), [252, 255, 164]);
        // Blending: opacity alpha·t over the frame; t = 0 leaves the frame as it is.
        let frame = image::RgbImage::from_pixel(2, 1, image::Rgb([100, 100, 100]));
        let look = RenderSettings { alpha: 0.5, stretch: false };
        let b = render(&[0.0, 1.0], 2, 1, Some(&frame), look);
        assert_eq!(b.get_pixel(0, 0).0, [100, 100, 100]);
        assert_eq!(b.get_pixel(1, 0).0, [176, 178, 132]); // (252 + 100) / 2, (255 + 100) / 2, (164 + 100) / 2
        let st = render(&[0.2, 0.4], 2, 1, None, RenderSettings { alpha: 1.0, stretch: true });
        assert_eq!((st.get_pixel(0, 0).0, st.get_pixel(1, 0).0), (colormap(0.0), colormap(1.0)));
    }
}
