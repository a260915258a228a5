//! One sample: its members, `meta.json`, `depth.npy`, the pairs
//! (`aug.json`, `vfo.npy`, `corr.npy`) and rendered views.

use super::frames::FrameRow;
use super::problems::{Problem, Problems};
use super::tables::RANGE_TOL_PX;

/// Tolerance of `vfo · (u, v)` against the stored view coordinates, px.
const MAP_TOL_PX: f64 = 0.05;
use donkit_format::layout::{key_index, member, view_member};
use donkit_format::npy::{parse_npy, Array, Dtype};
use donkit_format::params::PairParams;
use donkit_format::sample::SampleMeta;
use donkit_views::aug::{ViewGeometry, ViewParams};
use std::collections::{BTreeMap, BTreeSet};

/// Settings every sample is checked against.
pub struct SampleRules<'a> {
    /// Scene id.
    pub scene: &'a str,
    /// Pairs per frame.
    pub pairs: usize,
    /// Correspondences per pair.
    pub correspondences: usize,
    /// Views are rendered.
    pub render_views: bool,
}

/// The members of one sample read so far.
#[derive(Default)]
pub struct SampleAcc {
    /// Sample key.
    pub key: String,
    /// Member suffixes in order.
    pub suffixes: Vec<String>,
    /// Size of the rgb member.
    pub rgb_dims: Option<(u32, u32)>,
    /// Depth dtype and shape.
    pub depth: Option<(Dtype, Vec<usize>)>,
    /// `meta.json`.
    pub meta: Option<SampleMeta>,
    /// `corr.npy`.
    pub corr: Option<Array>,
    /// `vfo.npy`.
    pub vfo: Option<Array>,
    /// `aug.json`.
    pub aug: Option<Vec<PairParams>>,
    /// Rendered views by suffix, with their sizes.
    pub views: BTreeMap<String, (u32, u32)>,
}

/// What a shard pass found, for the scene-level checks.
#[derive(Default)]
pub struct ShardOutcome {
    /// Problems found.
    pub problems: Vec<Problem>,
    /// Samples read.
    pub samples: u64,
    /// Pairs checked.
    pub pairs: u64,
    /// Valid correspondence rows checked.
    pub correspondences: u64,
    /// Pairs with fewer rows than asked.
    pub shortfalls: u64,
    /// Bytes read.
    pub bytes: u64,
    /// The shard could be opened.
    pub read: bool,
    /// (frame index, width, height) of every sample with a readable meta.json.
    pub dims: Vec<(usize, u32, u32)>,
}

/// Width and height of an encoded image.
pub fn image_dims(bytes: &[u8]) -> Result<(u32, u32), image::ImageError> {
    image::ImageReader::new(std::io::Cursor::new(bytes)).with_guessed_format()?.into_dimensions()
}

/// Check one rgb member against the frame table's hash; returns its size.
pub fn check_rgb(
    file: &str,
    item: &str,
    bytes: &[u8],
    want_hash: Option<&str>,
    pr: &mut Problems,
) -> Option<(u32, u32)> {
    let dims = match image_dims(bytes) {
        Ok(d) => d,
        Err(e) => {
            pr.add(file, item, format!("not a readable image: {e}"));
            return None;
        }
    };
    let Some(want) = want_hash else { return Some(dims) };
    if blake3::hash(bytes).to_hex().as_str() == want {
        return Some(dims);
    }
    // Raw input is stored as PNG: its hash is over (width, height, rgb8).
    match image::load_from_memory(bytes) {
        Ok(img) => {
            let rgb = img.to_rgb8();
            let mut h = blake3::Hasher::new();
            h.update(&rgb.width().to_le_bytes());
            h.update(&rgb.height().to_le_bytes());
            h.update(rgb.as_raw());
            if h.finalize().to_hex().as_str() != want {
                pr.add(file, item, format!("neither the bytes nor the pixels hash to the frame table's {want}"));
            }
        }
        Err(e) => pr.add(file, item, format!("does not decode: {e}")),
    }
    Some(dims)
}

fn finite_all(v: Option<&Vec<f64>>, n: usize) -> bool {
    v.is_none_or(|a| a.len() == n && a.iter().all(|x| x.is_finite()))
}

fn check_meta(
    file: &str,
    acc: &SampleAcc,
    index: usize,
    want_hash: Option<&str>,
    rules: &SampleRules<'_>,
    pr: &mut Problems,
) {
    let item = format!("{}.meta.json", acc.key);
    let Some(m) = &acc.meta else { return };
    if m.scene != rules.scene {
        pr.add(file, &item, format!("scene is `{}`, expected `{}`", m.scene, rules.scene));
    }
    if m.frame_index != index {
        pr.add(file, &item, format!("frame_index is {}, the key says {index}", m.frame_index));
    }
    if m.key != acc.key {
        pr.add(file, &item, format!("key is `{}`, the member is `{}`", m.key, acc.key));
    }
    if let Some(h) = want_hash {
        if m.hash != h {
            pr.add(file, &item, format!("hash is {}, the frame table says {h}", m.hash));
        }
    }
    if !finite_all(m.k.as_ref(), 9) {
        pr.add(file, &item, "K is neither null nor 9 finite numbers");
    }
    if !finite_all(m.world_from_camera.as_ref(), 16) {
        pr.add(file, &item, "world_from_camera is neither null nor 16 finite numbers");
    }
    let (w, h) = (m.width, m.height);
    if let Some((rw, rh)) = acc.rgb_dims {
        if (rw, rh) != (w, h) {
            pr.add(file, format!("{}.rgb", acc.key), format!("image is {rw}x{rh}, meta.json says {w}x{h}"));
        }
    }
    let unit = m.depth_unit.as_deref();
    let ditem = format!("{}.depth.npy", acc.key);
    match (&acc.depth, unit) {
        (None, None) => {}
        (None, Some(u)) => pr.add(file, &ditem, format!("missing although meta.json says depth_unit `{u}`")),
        (Some(_), None) => pr.add(file, &ditem, "present although meta.json says depth_unit null"),
        (Some((dt, shape)), Some(u)) => {
            let want = match u {
                "mm" => Some(Dtype::U16),
                "m" => Some(Dtype::F32),
                _ => None,
            };
            match want {
                None => pr.add(file, &item, format!("depth_unit `{u}` is not `mm` or `m`")),
                Some(d) if d != *dt => {
                    pr.add(file, &ditem, format!("dtype {} but depth_unit `{u}` needs {}", dt.descr(), d.descr()));
                }
                Some(_) => {}
            }
            if shape.as_slice() != [h as usize, w as usize] {
                pr.add(file, &ditem, format!("shape {shape:?}, the frame is {h}x{w} (H, W)"));
            }
        }
    }
}

fn apply(m: &[f64], u: f64, v: f64) -> (f64, f64) {
    let z = m[6] * u + m[7] * v + m[8];
    ((m[0] * u + m[1] * v + m[2]) / z, (m[3] * u + m[4] * v + m[5]) / z)
}

/// A view's parameters with its output size (W, H).
type SizedView = (ViewParams, [u32; 2]);

/// Pair-level checks; returns (pairs, valid rows, shortfalls).
fn check_pairs(file: &str, acc: &SampleAcc, rules: &SampleRules<'_>, pr: &mut Problems) -> (u64, u64, u64) {
    let key = &acc.key;
    let (p, n) = (rules.pairs, rules.correspondences);
    let Some(meta) = &acc.meta else { return (0, 0, 0) };
    let (w, h) = (meta.width, meta.height);
    // aug.json: P entries with both views' parameters and the count.
    let aitem = format!("{key}.aug.json");
    let mut views: Vec<Option<[SizedView; 2]>> = Vec::new();
    let mut counts: Vec<Option<usize>> = Vec::new();
    if let Some(list) = &acc.aug {
        if list.len() != p {
            pr.add(file, &aitem, format!("{} entries, pairs_per_frame is {p}", list.len()));
        }
        for (i, e) in list.iter().enumerate() {
            let (a, b) = (&e.view1, &e.view2);
            let (sa, sb) = ([a.crop.size[1], a.crop.size[0]], [b.crop.size[1], b.crop.size[0]]);
            views.push(Some([(a.clone(), sa), (b.clone(), sb)]));
            if e.count > n {
                pr.add(file, &aitem, format!("pair {i}: count {} > {n} correspondences", e.count));
            }
            if e.tries == 0 {
                pr.add(file, &aitem, format!("pair {i}: tries is 0"));
            }
            counts.push(Some(e.count).filter(|&c| c <= n));
        }
    }
    // Rendered views.
    for (i, pv) in views.iter().enumerate() {
        for j in 0..2 {
            let suffix = view_member(i, j == 1);
            match (acc.views.get(&suffix), pv) {
                (Some(&(vw, vh)), Some(pv)) if [vw, vh] != pv[j].1 => pr.add(
                    file,
                    format!("{key}.{suffix}"),
                    format!("is {vw}x{vh}, aug.json says {}x{}", pv[j].1[0], pv[j].1[1]),
                ),
                (None, _) if rules.render_views => {
                    pr.add(file, format!("{key}.{suffix}"), "missing (the dataset renders views)");
                }
                _ => {}
            }
        }
    }
    // vfo.npy.
    let vitem = format!("{key}.vfo.npy");
    let mut vfo: Option<Vec<f64>> = None;
    if let Some(a) = &acc.vfo {
        if a.dtype != Dtype::F64 || a.shape != [p, 2, 3, 3] {
            pr.add(file, &vitem, format!("{} {:?}, expected <f8 [{p}, 2, 3, 3]", a.dtype.descr(), a.shape));
        } else {
            let m = a.to_f64();
            for i in 0..p {
                for j in 0..2 {
                    let mm = &m[(i * 2 + j) * 9..(i * 2 + j) * 9 + 9];
                    if !mm.iter().all(|x| x.is_finite()) || (mm[8] - 1.0).abs() > 1e-12 {
                        pr.add(file, &vitem, format!("pair {i} view {}: not finite or M[2,2] = {} ≠ 1", j + 1, mm[8]));
                        continue;
                    }
                    if let Some(Some(pv)) = views.get(i) {
                        match ViewGeometry::new(&pv[j].0, w, h) {
                            None => pr.add(file, &aitem, format!("pair {i} view {}: degenerate geometry", j + 1)),
                            Some(g) => {
                                let want: Vec<f64> = g.view_from_orig_idx().iter().flatten().copied().collect();
                                let worst = want
                                    .iter()
                                    .zip(mm)
                                    .map(|(a, b)| (a - b).abs() / (1.0 + a.abs()))
                                    .fold(0.0, f64::max);
                                if worst > 1e-9 {
                                    pr.add(
                                        file,
                                        &vitem,
                                        format!(
                                            "pair {i} view {}: differs from the aug.json parameters by {worst:.3e}",
                                            j + 1
                                        ),
                                    );
                                }
                            }
                        }
                    }
                }
            }
            vfo = Some(m);
        }
    }
    // corr.npy.
    let citem = format!("{key}.corr.npy");
    let (mut valid_rows, mut shortfalls) = (0u64, 0u64);
    if let Some(a) = &acc.corr {
        if a.dtype != Dtype::F32 || a.shape != [p, n, 6] {
            pr.add(file, &citem, format!("{} {:?}, expected <f4 [{p}, {n}, 6]", a.dtype.descr(), a.shape));
        } else {
            let c = a.to_f64();
            for i in 0..p {
                let Some(Some(count)) = counts.get(i).copied() else { continue };
                if count < n {
                    shortfalls += 1;
                }
                let sizes = views.get(i).and_then(Option::as_ref).map(|pv| [pv[0].1, pv[1].1]);
                let mut bad: BTreeMap<&str, (usize, usize)> = BTreeMap::new();
                let mut note = |what: &'static str, row: usize| {
                    bad.entry(what).or_insert((row, 0)).1 += 1;
                };
                for r in 0..n {
                    let row = &c[(i * n + r) * 6..(i * n + r) * 6 + 6];
                    if r >= count {
                        if !row.iter().all(|x| x.is_nan()) {
                            note("rows past count are not NaN", r);
                        }
                        continue;
                    }
                    if !row.iter().all(|x| x.is_finite()) {
                        note("rows within count are not finite", r);
                        continue;
                    }
                    valid_rows += 1;
                    let inside = |u: f64, v: f64, [sw, sh]: [u32; 2]| {
                        u >= -RANGE_TOL_PX
                            && v >= -RANGE_TOL_PX
                            && u <= f64::from(sw) - 1.0 + RANGE_TOL_PX
                            && v <= f64::from(sh) - 1.0 + RANGE_TOL_PX
                    };
                    if !inside(row[4], row[5], [w, h]) {
                        note("original (u, v) outside the original image", r);
                    }
                    if row[0].fract() != 0.0 || row[1].fract() != 0.0 {
                        note("view-1 (u′, v′) not integer", r);
                    }
                    if let Some([s1, s2]) = sizes {
                        if !inside(row[0], row[1], s1) {
                            note("view-1 (u′, v′) outside view 1", r);
                        }
                        if !inside(row[2], row[3], s2) {
                            note("view-2 (u″, v″) outside view 2", r);
                        }
                    }
                    if let Some(m) = &vfo {
                        let (m1, m2) = (&m[i * 18..i * 18 + 9], &m[i * 18 + 9..i * 18 + 18]);
                        let (a1, b1) = apply(m1, row[4], row[5]);
                        let (a2, b2) = apply(m2, row[4], row[5]);
                        if (a1 - row[0]).hypot(b1 - row[1]) > MAP_TOL_PX {
                            note("vfo.npy view 1 does not map (u, v) to (u′, v′)", r);
                        }
                        if (a2 - row[2]).hypot(b2 - row[3]) > MAP_TOL_PX {
                            note("vfo.npy view 2 does not map (u, v) to (u″, v″)", r);
                        }
                    }
                }
                for (what, (first, k)) in bad {
                    pr.add(file, &citem, format!("pair {i}: {what} ({k} row(s), first row {first}; count {count})"));
                }
            }
        }
    }
    (counts.len() as u64, valid_rows, shortfalls)
}

/// Check one finished sample.
pub fn finish_sample(
    file: &str,
    acc: &SampleAcc,
    rows: &BTreeMap<&str, &FrameRow>,
    rules: &SampleRules<'_>,
    out: &mut ShardOutcome,
    pr: &mut Problems,
) {
    let key = &acc.key;
    let Some(index) = key_index(rules.scene, key) else {
        pr.add(file, key.as_str(), format!("sample key is not `{}-NNNNNN`", rules.scene));
        return;
    };
    let want_hash = rows.get(key.as_str()).map(|r| r.hash.as_str());
    let has = |s: &str| acc.suffixes.iter().any(|x| x == s);
    let rgb = usize::from(has(member::RGB_PNG)) + usize::from(has(member::RGB_JPG));
    if rgb != 1 {
        pr.add(file, key.as_str(), format!("{rgb} rgb members (exactly one of rgb.png / rgb.jpg expected)"));
    }
    for req in member::REQUIRED {
        if !has(req) {
            pr.add(file, format!("{key}.{req}"), "missing");
        }
    }
    let mut seen = BTreeSet::new();
    for s in &acc.suffixes {
        if !seen.insert(s) {
            pr.add(file, format!("{key}.{s}"), "appears twice in the sample");
        }
    }
    check_meta(file, acc, index, want_hash, rules, pr);
    if let Some(m) = &acc.meta {
        out.dims.push((index, m.width, m.height));
    }
    let (pairs, rows_ok, shortfalls) = check_pairs(file, acc, rules, pr);
    out.samples += 1;
    out.pairs += pairs;
    out.correspondences += rows_ok;
    out.shortfalls += shortfalls;
}

/// Parse a JSON member as its type, noting the problem if it does not.
pub fn parse_json_member<T: serde::de::DeserializeOwned>(
    file: &str,
    item: &str,
    data: &[u8],
    pr: &mut Problems,
) -> Option<T> {
    match donkit_format::json::from_slice(data) {
        Ok(v) => Some(v),
        Err(e) => {
            pr.add(file, item, format!("does not parse: {e}"));
            None
        }
    }
}

/// Parse an `.npy` member, noting the problem if it does not.
pub fn parse_npy_member(file: &str, item: &str, data: &[u8], pr: &mut Problems) -> Option<Array> {
    match parse_npy(data) {
        Ok(a) => Some(a),
        Err(e) => {
            pr.add(file, item, e.to_string());
            None
        }
    }
}
