//! One sample (one frame): its colour, depth, `meta.json`, the synthetic
//! pairs (`corr.npy`, `vfo.npy`, `aug.json`) and, with `--render-views`,
//! the rendered views.

use crate::scan::{Calib, ColorStore, FrameRec};
use crate::settings::ShardSettings;
use bytes::Bytes;
use donkit_format::layout::{member, member_name, sample_key, view_member};
use donkit_format::npy::{npy_header, ArrayRef, Dtype};
use donkit_format::params::PairParams;
use donkit_format::sample::{aug_to_json, SampleMeta};
use donkit_schemas::image::{DepthUnit, RawImageView};
use donkit_views::aug::{sample_pair, Pair};
use donkit_views::rng::PairRng;

/// Why a frame's messages cannot become a sample.
#[derive(Debug, thiserror::Error)]
pub enum SampleError {
    /// A message that does not decode or validate.
    #[error("{what}: {reason}")]
    Message {
        /// Which message (colour, depth).
        what: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// Registered depth of another size than the colour image.
    #[error(
        "registered depth is {depth_w}x{depth_h} but the colour image is {width}x{height} (depth.register = never, \
         or a colour calibration of another size than its images)"
    )]
    DepthSize {
        /// Depth width.
        depth_w: u32,
        /// Depth height.
        depth_h: u32,
        /// Colour width.
        width: u32,
        /// Colour height.
        height: u32,
    },
}

thread_local! {
    /// The renderer of this thread's previous frame, kept for the next one
    /// (one atlas per worker thread: bounded by the thread count).
    static SPARE_RENDERER: std::cell::Cell<Option<donkit_views::render::ViewRenderer>> = const { std::cell::Cell::new(None) };
}

fn bad(what: &'static str) -> impl Fn(String) -> SampleError {
    move |reason| SampleError::Message { what, reason }
}

/// One tar member: its name and its bytes, `head` then `body` (so that
/// a `.npy` of a message's samples is its header and a slice of the
/// message, not a copy).
pub struct Member {
    /// Member name.
    pub name: String,
    /// The first bytes (often empty).
    pub head: Bytes,
    /// The rest.
    pub body: Bytes,
}

impl Member {
    fn whole(name: String, body: impl Into<Bytes>) -> Self {
        Self { name, head: Bytes::new(), body: body.into() }
    }
}

/// A sample's members, in order, and its pair counts.
pub struct BuiltSample {
    /// Members in writing order (passed-through colour and packed depth
    /// are slices of their chunk).
    pub members: Vec<Member>,
    /// Pairs.
    pub pairs: u64,
    /// Pairs with fewer correspondences than asked.
    pub shortfalls: u64,
}

/// What a sample is built from.
pub struct FrameInput<'a> {
    /// Scene id.
    pub scene: &'a str,
    /// Frame index.
    pub index: usize,
    /// The frame's scan record.
    pub rec: &'a FrameRec,
    /// Its colour message (a slice of its chunk).
    pub color: Bytes,
    /// Its depth message.
    pub depth: Option<Bytes>,
    /// The depth's stream (its unit and registration).
    pub depth_stream: Option<&'a crate::depthstream::DepthStream>,
    /// The calibration in force.
    pub calib: Option<&'a Calib>,
    /// Its input file, relative.
    pub source_file: &'a str,
}

/// Build the sample of one frame with `p` pairs.
pub fn build_sample(fi: &FrameInput<'_>, s: &ShardSettings, p: u32) -> Result<BuiltSample, SampleError> {
    let rec = fi.rec;
    let key = sample_key(fi.scene, fi.index);
    let mut members = Vec::new();
    // Colour: compressed bytes pass through; raw pixels become PNG.
    let (rgb_name, rgb_bytes, pixels): (&str, Bytes, Option<Vec<u8>>) = match rec.store {
        ColorStore::Raw => {
            let img = crate::msgs::raw_image(rec.codec, &fi.color).map_err(|e| bad("colour")(e.to_string()))?;
            let v = RawImageView::new(&img).map_err(|e| bad("colour")(e.to_string()))?;
            // Packed rgb8 is encoded in place; the pixels are kept only to render views.
            let rgb = v.rgb8();
            let png = donkit_views::render::encode_view_png(v.width, v.height, &rgb);
            (member::RGB_PNG, png.into(), s.render_views.then(|| rgb.into_owned()))
        }
        ColorStore::Compressed(fmt) => {
            let img = crate::msgs::compressed_image(rec.codec, &fi.color).map_err(|e| bad("colour")(e.to_string()))?;
            let name = if fmt.extension() == "png" { member::RGB_PNG } else { member::RGB_JPG };
            let pixels = if s.render_views {
                let dynimg =
                    image::load_from_memory(&img.data).map_err(|e| bad("colour")(format!("undecodable image: {e}")))?;
                Some(dynimg.to_rgb8().into_raw())
            } else {
                None
            };
            (name, img.data, pixels)
        }
    };
    members.push(Member::whole(member_name(&key, rgb_name), rgb_bytes));
    let mut depth_unit = None;
    if let Some(d) = &fi.depth {
        let codec = rec.depth.map_or(rec.codec, |d| d.codec);
        let img = crate::msgs::raw_image(codec, d).map_err(|e| bad("depth")(e.to_string()))?;
        let dv =
            RawImageView::new(&img).and_then(RawImageView::require_depth).map_err(|e| bad("depth")(e.to_string()))?;
        let stream = fi.depth_stream.ok_or_else(|| bad("depth")("no depth stream (internal)".into()))?;
        let colour = stream.colour_depth(&dv, fi.calib).map_err(bad("depth"))?;
        let (w, h) = colour.as_ref().map_or((dv.width(), dv.height()), |c| (c.width, c.height));
        if (w, h) != (rec.width, rec.height) {
            return Err(SampleError::DepthSize { depth_w: w, depth_h: h, width: rec.width, height: rec.height });
        }
        let (unit, head_body) = match colour {
            // Unpadded samples are the message's own bytes: a slice, not a copy.
            None => (
                dv.unit,
                match dv.packed() {
                    std::borrow::Cow::Borrowed(_) => img.data.clone(),
                    std::borrow::Cow::Owned(v) => v.into(),
                },
            ),
            Some(colour) => {
                let (unit, bytes) = crate::depthstream::packed_samples(&colour);
                (unit, bytes.into())
            }
        };
        let dtype = match unit {
            DepthUnit::Millimetres => Dtype::U16,
            DepthUnit::Metres => Dtype::F32,
        };
        depth_unit = Some(unit.as_str());
        let head = npy_header(dtype, &[rec.height as usize, rec.width as usize]);
        members.push(Member { name: member_name(&key, member::DEPTH), head: head.into(), body: head_body });
    }
    let meta = SampleMeta {
        scene: fi.scene.to_owned(),
        frame_index: fi.index,
        key: key.clone(),
        hash: blake3::Hash::from(rec.hash).to_hex().to_string(),
        stamp_ns: rec.stamp_ns,
        source_file: fi.source_file.to_owned(),
        log_time_ns: rec.log_time_ns,
        topic: rec.topic.clone(),
        camera: rec.camera.clone(),
        frame_id: rec.frame_id.clone(),
        width: rec.width,
        height: rec.height,
        k: fi.calib.map(|c| c.k.to_vec()),
        d: fi.calib.map(|c| c.d.clone()),
        world_from_camera: rec.world_from_camera.map(|m| m.iter().flatten().copied().collect()),
        depth_unit: depth_unit.map(str::to_owned),
        config: rec.config.clone(),
    };
    members.push(Member::whole(member_name(&key, member::META), meta.to_json()));
    // Pairs.
    let n = s.correspondences;
    let mut corr = vec![f32::NAN; p as usize * n * 6];
    let mut vfo = Vec::with_capacity(p as usize * 18);
    let mut aug = Vec::with_capacity(p as usize);
    let mut shortfalls = 0;
    let mut rendered = Vec::new();
    // One renderer per frame (its level-of-detail atlas), shared by the P
    // pairs: the thread's renderer of its previous frame, reset (its buffers
    // reused, so no page faults), or a new one.
    let renderer = if s.render_views {
        pixels.as_ref().map(|px| {
            donkit_views::render::ViewRenderer::reuse(
                SPARE_RENDERER.with(std::cell::Cell::take),
                rec.width,
                rec.height,
                px,
            )
        })
    } else {
        None
    };
    let mut view_buf = Vec::new();
    for i in 0..p {
        let mut rng = PairRng::new(s.seed, fi.scene, &rec.hash, i);
        let pair: Pair = sample_pair(&mut rng, &s.aug, rec.width, rec.height, n, s.view_tries);
        let count = pair.corr.rows.len();
        if count < n {
            shortfalls += 1;
        }
        for (j, r) in pair.corr.rows.iter().enumerate() {
            corr[(i as usize * n + j) * 6..(i as usize * n + j) * 6 + 6].copy_from_slice(r);
        }
        for g in [&pair.geom1, &pair.geom2] {
            vfo.extend(g.view_from_orig_idx().iter().flatten().copied());
        }
        aug.push(PairParams { view1: pair.view1.clone(), view2: pair.view2.clone(), count, tries: pair.corr.tries });
        if let Some(r) = &renderer {
            for (second, v, g) in [(false, &pair.view1, &pair.geom1), (true, &pair.view2, &pair.geom2)] {
                // One warp of the composed matrix; the jitter (in float, with the
                // original's contrast mean) on each warped sample: docs/DATASET_FORMAT.md.
                r.render_into(&v.jitter, g, &mut view_buf);
                let png = donkit_views::render::encode_view_png_with(g.output[0], g.output[1], &view_buf, s.view_png);
                rendered.push(Member::whole(member_name(&key, &view_member(i as usize, second)), png));
            }
        }
    }
    if let Some(r) = renderer {
        SPARE_RENDERER.with(|c| c.set(Some(r)));
    }
    members.push(Member::whole(member_name(&key, member::CORR), ArrayRef::f32(&[p as usize, n, 6], &corr).to_npy()));
    members.push(Member::whole(member_name(&key, member::VFO), ArrayRef::f64(&[p as usize, 2, 3, 3], &vfo).to_npy()));
    members.push(Member::whole(member_name(&key, member::AUG), aug_to_json(&aug)));
    members.extend(rendered);
    Ok(BuiltSample { members, pairs: u64::from(p), shortfalls })
}
