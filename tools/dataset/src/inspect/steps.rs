//! The steps of an inspection, read from the dataset's own files: the
//! members of the selected samples (streamed from their shards), the
//! original, the two views and their correspondences of each pair, and the
//! rows of the tables, as pictures with their points.

use super::draw;
use super::draw::{Rgb8, Shown};
use super::options::{ds_err, InspectError, InspectOptions, Step};
use donkit_format::frames::FramesTable;
use donkit_format::manifest::SceneEntry;
use donkit_format::npy::{parse_npy, parse_npz, Array};
use donkit_format::sample::{aug_from_json, SampleMeta};
use donkit_format::tar::{split_member, TarReader};
use donkit_views::aug::{ViewGeometry, ViewParams};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

pub(super) fn decode(file: &str, item: &str, bytes: &[u8]) -> Result<Rgb8, InspectError> {
    let img = image::load_from_memory(bytes).map_err(|e| ds_err(file, item, format!("undecodable image: {e}")))?;
    let rgb = img.to_rgb8();
    Ok(Rgb8 { width: rgb.width(), height: rgb.height(), data: rgb.into_raw() })
}

/// The members of one sample that inspection reads.
#[derive(Default)]
pub(super) struct Sample {
    pub(super) members: BTreeMap<String, Vec<u8>>,
}

/// Stream the shards of `rows` and return, per wanted key, the members
/// whose suffix `keep` accepts (one member in memory at a time besides the
/// kept ones).
pub(super) fn read_samples(
    root: &Path,
    wanted: &BTreeMap<String, String>,
    keep: &dyn Fn(&str) -> bool,
) -> Result<BTreeMap<String, Sample>, InspectError> {
    let mut by_shard: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    for (key, shard) in wanted {
        by_shard.entry(shard.as_str()).or_default().insert(key.as_str());
    }
    let mut out: BTreeMap<String, Sample> = BTreeMap::new();
    for (shard, keys) in by_shard {
        let path = root.join(shard);
        let f = std::fs::File::open(&path).map_err(|source| InspectError::Io { path: path.clone(), source })?;
        // Samples are contiguous: stop at the first sample after the last wanted one.
        let mut remaining = keys.len();
        let mut current = String::new();
        for m in TarReader::new(std::io::BufReader::new(f)) {
            let m = m.map_err(|e| ds_err(shard, "", e.to_string()))?;
            let Some((key, suffix)) = split_member(&m.name) else { continue };
            if key != current {
                if remaining == 0 {
                    break;
                }
                key.clone_into(&mut current);
                if keys.contains(key) {
                    remaining -= 1;
                }
            }
            if keys.contains(key) && keep(suffix) {
                out.entry(key.to_owned()).or_default().members.insert(suffix.to_owned(), m.data);
            }
        }
        for k in keys {
            if !out.contains_key(k) {
                return Err(ds_err(shard, k, "sample not found in its shard"));
            }
        }
    }
    Ok(out)
}

pub(super) fn frame_rows(root: &Path, scene: &SceneEntry) -> Result<Vec<(String, String)>, InspectError> {
    let rel = donkit_format::layout::frames_table(&scene.id);
    let path = root.join(&rel);
    let b = std::fs::read(&path).map_err(|source| InspectError::Io { path, source })?;
    let t = FramesTable::from_json(&b).map_err(|e| ds_err(&rel, "", e.to_string()))?;
    Ok(t.frames.into_iter().map(|r| (r.key, r.shard)).collect())
}

pub(super) fn member<'a>(s: &'a Sample, file: &str, key: &str, suffix: &str) -> Result<&'a [u8], InspectError> {
    s.members.get(suffix).map(Vec::as_slice).ok_or_else(|| ds_err(file, &format!("{key}.{suffix}"), "missing"))
}

pub(super) fn rgb_member<'a>(
    s: &'a Sample,
    file: &str,
    key: &str,
) -> Result<(&'a [u8], &'static str, &'static str), InspectError> {
    if let Some(b) = s.members.get("rgb.png") {
        return Ok((b, "png", "rgb.png"));
    }
    if let Some(b) = s.members.get("rgb.jpg") {
        return Ok((b, "jpeg", "rgb.jpg"));
    }
    Err(ds_err(file, &format!("{key}.rgb"), "missing"))
}

/// The pictures of one step, in the order they are drawn side by side.
pub(super) struct StepPictures {
    pub(super) step: Step,
    /// Topic prefix and picture for the separate images.
    pub(super) singles: Vec<(String, String, Shown)>,
    /// Side-by-side topic prefix and the two pictures linked by lines.
    pub(super) linked: (String, [usize; 2]),
    /// Sheet row: indices into `singles`.
    pub(super) sheet: Vec<usize>,
    /// Line pairs: (colour index, idx point in linked[0], idx point in linked[1]).
    pub(super) lines: Vec<(usize, [f64; 2], [f64; 2])>,
    pub(super) frame_id: String,
}

/// Build the pair steps of one frame.
pub(super) fn pair_steps(
    file: &str,
    key: &str,
    s: &Sample,
    pairs: &[usize],
    p_total: usize,
    opts: &InspectOptions,
) -> Result<Vec<StepPictures>, InspectError> {
    let meta = SampleMeta::from_json(member(s, file, key, "meta.json")?)
        .map_err(|e| ds_err(file, &format!("{key}.meta.json"), e.to_string()))?;
    let (rgb, format, _) = rgb_member(s, file, key)?;
    let orig = decode(file, &format!("{key}.rgb"), rgb)?;
    let (w, h) = (orig.width, orig.height);
    let corr_item = format!("{key}.corr.npy");
    let corr = parse_npy(member(s, file, key, "corr.npy")?).map_err(|e| ds_err(file, &corr_item, e.to_string()))?;
    if corr.shape.len() != 3 || corr.shape[0] != p_total || corr.shape[2] != 6 {
        return Err(ds_err(file, &corr_item, format!("shape {:?}, expected [{p_total}, N, 6]", corr.shape)));
    }
    let n = corr.shape[1];
    let corr = corr.to_f64();
    let vfo_item = format!("{key}.vfo.npy");
    let vfo = parse_npy(member(s, file, key, "vfo.npy")?).map_err(|e| ds_err(file, &vfo_item, e.to_string()))?;
    if vfo.shape != [p_total, 2, 3, 3] {
        return Err(ds_err(file, &vfo_item, format!("shape {:?}, expected [{p_total}, 2, 3, 3]", vfo.shape)));
    }
    let vfo = vfo.to_f64();
    let aug_item = format!("{key}.aug.json");
    let aug = aug_from_json(member(s, file, key, "aug.json")?).map_err(|e| ds_err(file, &aug_item, e.to_string()))?;
    let camera = meta.camera.clone();
    let frame_id = meta.frame_id.clone();
    let mut renderer = None;
    let mut out = Vec::new();
    for &p in pairs {
        let entry = aug.get(p).ok_or_else(|| ds_err(file, &aug_item, format!("no pair {p}")))?;
        let count = entry.count;
        let shown = count.min(n).min(opts.points);
        let rows: Vec<&[f64]> = (0..shown).map(|r| &corr[(p * n + r) * 6..(p * n + r) * 6 + 6]).collect();
        let mut views = Vec::new();
        let mut stored = true;
        for (j, (tag, vk)) in [("a", "view1"), ("b", "view2")].into_iter().enumerate() {
            let suffix = format!("v{p}{tag}.png");
            if let Some(b) = s.members.get(&suffix) {
                views.push((decode(file, &format!("{key}.{suffix}"), b)?, b.clone()));
                continue;
            }
            stored = false;
            let params: &ViewParams = if j == 0 { &entry.view1 } else { &entry.view2 };
            let g = ViewGeometry::new(params, w, h)
                .ok_or_else(|| ds_err(file, &aug_item, format!("pair {p} {vk}: degenerate geometry")))?;
            let want: Vec<f64> = g.view_from_orig_idx().iter().flatten().copied().collect();
            let stored_m = &vfo[(p * 2 + j) * 9..(p * 2 + j) * 9 + 9];
            let worst = want.iter().zip(stored_m).map(|(a, b)| (a - b).abs() / (1.0 + a.abs())).fold(0.0, f64::max);
            if worst > 1e-9 {
                return Err(ds_err(
                    file,
                    &vfo_item,
                    format!("pair {p} view {}: differs from the aug.json parameters by {worst:.3e}", j + 1),
                ));
            }
            // The pipeline's own renderer, so what is shown is what `--render-views` stores.
            let r = renderer.get_or_insert_with(|| donkit_views::render::ViewRenderer::new(w, h, &orig.data));
            let px = r.render(&params.jitter, &g);
            let img = Rgb8 { width: g.output[0], height: g.output[1], data: px };
            let png = draw::png(&img, false);
            views.push((img, png));
        }
        let [(v1, b1), (v2, b2)]: [(Rgb8, Vec<u8>); 2] = views.try_into().expect("two views");
        let pts = |c: usize| rows.iter().enumerate().map(|(i, r)| (i, [r[c], r[c + 1]])).collect::<Vec<_>>();
        let singles = vec![
            (
                format!("/{camera}/color"),
                frame_id.clone(),
                Shown { image: orig.clone(), encoded: rgb.to_vec(), format, points: pts(4) },
            ),
            (
                "/inspect/view1".to_owned(),
                "inspect_view1".to_owned(),
                Shown { image: v1, encoded: b1, format: "png", points: pts(0) },
            ),
            (
                "/inspect/view2".to_owned(),
                "inspect_view2".to_owned(),
                Shown { image: v2, encoded: b2, format: "png", points: pts(2) },
            ),
        ];
        let lines: Vec<(usize, [f64; 2], [f64; 2])> =
            rows.iter().take(opts.lines).enumerate().map(|(i, r)| (i, [r[0], r[1]], [r[2], r[3]])).collect();
        out.push(StepPictures {
            step: Step {
                kind: "pair".into(),
                keys: vec![key.to_owned()],
                index: p,
                time_ns: 0,
                points: shown,
                lines: lines.len(),
                stored_views: stored,
            },
            singles,
            linked: ("/inspect/pair".into(), [1, 2]),
            sheet: vec![0, 1, 2],
            lines,
            frame_id: frame_id.clone(),
        });
    }
    Ok(out)
}

/// Rows of a table to show: (frame_a, frame_b, colour-indexed point pairs).
type TableRow = (usize, usize, Vec<(usize, [f64; 2], [f64; 2])>);

pub(super) fn table_rows(
    file: &str,
    bytes: &[u8],
    geometric: bool,
    rows: usize,
    points: usize,
) -> Result<Vec<TableRow>, InspectError> {
    let arrays: BTreeMap<String, Array> =
        parse_npz(bytes).map_err(|e| ds_err(file, "", e.to_string()))?.into_iter().collect();
    let get = |name: &str| arrays.get(name).ok_or_else(|| ds_err(file, name, "missing"));
    let (fa, fb, ua, ub) = (get("frame_a")?, get("frame_b")?, get("uv_a")?, get("uv_b")?);
    if ua.shape.len() != 3 || ua.shape != ub.shape || fa.shape != [ua.shape[0]] || fb.shape != fa.shape {
        return Err(ds_err(file, "uv_a", format!("inconsistent shapes {:?} {:?} {:?}", fa.shape, ua.shape, ub.shape)));
    }
    let (m, k) = (ua.shape[0], ua.shape[1]);
    let (fa, fb, ua, ub) = (fa.to_f64(), fb.to_f64(), ua.to_f64(), ub.to_f64());
    let ok: Vec<bool> = if geometric {
        let c = get("count")?.to_f64();
        (0..m * k).map(|i| (i % k) < c.get(i / k).copied().unwrap_or(0.0) as usize).collect()
    } else {
        get("valid")?.to_f64().into_iter().map(|v| v != 0.0).collect()
    };
    if ok.len() != m * k {
        return Err(ds_err(file, if geometric { "count" } else { "valid" }, "shape does not match uv_a"));
    }
    let mut out = Vec::new();
    for r in 0..m.min(rows) {
        let pts: Vec<(usize, [f64; 2], [f64; 2])> = (0..k)
            .filter(|&j| ok[r * k + j])
            .take(points)
            .enumerate()
            .map(|(i, j)| {
                let q = (r * k + j) * 2;
                (i, [ua[q], ua[q + 1]], [ub[q], ub[q + 1]])
            })
            .collect();
        out.push((fa[r] as usize, fb[r] as usize, pts));
    }
    Ok(out)
}
