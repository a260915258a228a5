//! The registered depth of a scene's usable frames, for the tables'
//! random access: read in place from the scene's shards (their
//! `depth.npy` members are the packed samples) when this run has just
//! written or verified them, or else copied once from the recordings into
//! an uncompressed scratch file.

use crate::error::{InputError, PreprocessError};
use crate::geometric::Depth;
use crate::plan::ScenePlan;
use crate::recording::Recording;
use crate::scanned::ScannedScene;
use donkit_format::layout::{member, member_name, sample_key, shard_name};
use donkit_format::npy::{parse_npy_header, Dtype};
use donkit_schemas::image::{DepthUnit, RawImageView};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// The registered depth of a scene's usable frames, where one read per
/// image gets it without a chunk decompression (bounded memory for any
/// scene length): the members of the scene's shards, or a scratch file
/// (removed when dropped) filled in one sequential pass over the
/// recordings.
pub struct DepthSpill {
    /// The files the slots point into, with their paths (for errors).
    files: Vec<(PathBuf, std::fs::File)>,
    /// The scratch file to remove, if one was made.
    scratch: Option<PathBuf>,
    /// Per usable frame, where its depth is.
    slots: Vec<SpillSlot>,
    /// The most recently loaded images (bounded: `SPILL_CACHE_BYTES`).
    cache: std::collections::HashMap<usize, std::sync::Arc<Depth>>,
    /// Their load order, oldest first.
    order: std::collections::VecDeque<usize>,
    /// Bytes of the images in `cache`.
    cached_bytes: usize,
}

/// Bytes of depth images a scene's tables keep loaded: 128 images of
/// 640×480 millimetres (64 of metres).
const SPILL_CACHE_BYTES: usize = 128 * 640 * 480 * 2;

/// Where one depth image is: packed little-endian samples, row-major.
#[derive(Debug, Clone, Copy)]
struct SpillSlot {
    file: usize,
    offset: u64,
    len: usize,
    unit: DepthUnit,
    width: u32,
    height: u32,
    /// The depth's edge margin (registered here: `Depth::edge_margin_px`).
    edge_margin_px: u32,
}

impl Drop for DepthSpill {
    fn drop(&mut self) {
        if let Some(p) = &self.scratch {
            let _ = std::fs::remove_file(p);
        }
    }
}

impl DepthSpill {
    /// The depth of the scene's usable frames in place in its shards under
    /// `out`, which must be this run's (written, or verified against the
    /// manifest): the data of each frame's `depth.npy` member, located by
    /// the shard's member index and checked against the frame's size.
    pub fn from_shards(out: &Path, sc: &ScannedScene, plan: &ScenePlan) -> Result<Self, PreprocessError> {
        let id = sc.scene.id.as_str();
        let mut want: std::collections::HashMap<String, usize> = std::collections::HashMap::new();
        for (g, f) in plan.geo.iter().enumerate() {
            want.insert(member_name(&sample_key(id, f.frame_index), member::DEPTH), g);
        }
        let mut placed: Vec<Option<SpillSlot>> = vec![None; plan.geo.len()];
        let mut files = Vec::with_capacity(plan.shards.len());
        for n in 0..plan.shards.len() {
            let path = out.join(shard_name(id, n));
            let io = |source| PreprocessError::Output { path: path.clone(), source };
            let mut file = std::fs::File::open(&path).map_err(io)?;
            let len = file.metadata().map_err(io)?.len();
            let bad = |reason: String| PreprocessError::Output {
                path: path.clone(),
                source: std::io::Error::new(std::io::ErrorKind::InvalidData, reason),
            };
            let members = donkit_format::tar::members(&mut file, len).map_err(|e| bad(e.to_string()))?;
            for m in members {
                let Some(&g) = want.get(&m.name) else { continue };
                let f = &sc.scan.frames[plan.geo[g].frame_index];
                let mut head = vec![0u8; usize::try_from(m.size.min(4096)).unwrap_or(4096)];
                std::os::unix::fs::FileExt::read_exact_at(&file, &mut head, m.data_offset).map_err(io)?;
                let h = parse_npy_header(&head, 0).map_err(|e| bad(format!("{}: {e}", m.name)))?;
                let unit = match h.dtype {
                    Dtype::U16 => DepthUnit::Millimetres,
                    Dtype::F32 => DepthUnit::Metres,
                    other => return Err(bad(format!("{}: {other:?} depth (want <u2 or <f4)", m.name))),
                };
                let (w, hh) = (f.width as usize, f.height as usize);
                if h.shape != [hh, w] || (h.data_start + h.data_len) as u64 != m.size {
                    return Err(bad(format!("{}: shape {:?}, want ({hh}, {w}) of the frame", m.name, h.shape)));
                }
                let d = f.depth.expect("usable frames have depth");
                let calib = f.calib.and_then(|c| sc.scan.calibs.get(&f.camera).map(|l| &l[c]));
                placed[g] = Some(SpillSlot {
                    file: files.len(),
                    offset: m.data_offset + h.data_start as u64,
                    len: h.data_len,
                    unit,
                    width: f.width,
                    height: f.height,
                    edge_margin_px: sc.scan.depth_streams[usize::from(d.stream)].edge_margin_px(calib),
                });
            }
            files.push((path, file));
        }
        let slots = placed
            .into_iter()
            .enumerate()
            .map(|(g, p)| {
                p.ok_or_else(|| PreprocessError::Output {
                    path: out.join(shard_name(id, 0)),
                    source: std::io::Error::new(
                        std::io::ErrorKind::NotFound,
                        format!("no depth.npy of frame {} in the scene's shards", plan.geo[g].frame_index),
                    ),
                })
            })
            .collect::<Result<_, _>>()?;
        Ok(Self {
            files,
            scratch: None,
            slots,
            cache: std::collections::HashMap::new(),
            cached_bytes: 0,
            order: std::collections::VecDeque::new(),
        })
    }

    /// Copy the depth of the scene's usable frames from the recordings into
    /// a scratch file.
    pub fn build(out: &Path, sc: &ScannedScene, plan: &ScenePlan) -> Result<Self, PreprocessError> {
        use std::io::Write as _;
        let id = sc.scene.id.as_str();
        let path = out.join(format!(".spill-{id}-{}.depth.tmp", std::process::id()));
        let err = |source| PreprocessError::Output { path: path.clone(), source };
        let file =
            std::fs::OpenOptions::new().create(true).truncate(true).read(true).write(true).open(&path).map_err(err)?;
        let mut spill = Self {
            files: Vec::new(),
            scratch: Some(path.clone()),
            slots: Vec::with_capacity(plan.geo.len()),
            cache: std::collections::HashMap::new(),
            cached_bytes: 0,
            order: std::collections::VecDeque::new(),
        };
        let mut want: std::collections::HashMap<(usize, u64, u32), usize> = std::collections::HashMap::new();
        for (g, f) in plan.geo.iter().enumerate() {
            let d = sc.scan.frames[f.frame_index].depth.expect("usable frames have depth");
            want.insert((d.loc.file, d.loc.chunk, d.loc.ordinal), g);
        }
        let mut placed: Vec<Option<SpillSlot>> = vec![None; plan.geo.len()];
        let mut w = std::io::BufWriter::with_capacity(1 << 20, &file);
        let mut offset = 0u64;
        for (fi, input) in sc.scene.files.iter().enumerate() {
            let mut f = Recording::open(&input.path)?;
            f.for_each_message_where(&|c, o| want.contains_key(&(fi, c, o)), |ch, m| {
                let Some(&g) = want.get(&(fi, m.chunk_offset, m.ordinal)) else { return Ok(()) };
                let bad = |reason: String| InputError::BadMessage {
                    path: input.path.clone(),
                    topic: ch.topic.clone(),
                    log_time_ns: m.log_time,
                    reason: format!("depth of frame {}: {reason}", plan.geo[g].frame_index),
                };
                let frame = &sc.scan.frames[plan.geo[g].frame_index];
                let d = frame.depth.expect("usable frames have depth");
                let img = crate::msgs::raw_image(d.codec, &m.data).map_err(|e| bad(e.to_string()))?;
                let v =
                    RawImageView::new(&img).and_then(RawImageView::require_depth).map_err(|e| bad(e.to_string()))?;
                // The colour camera's depth, as the shards hold it.
                let calib = frame.calib.and_then(|c| sc.scan.calibs.get(&frame.camera).map(|l| &l[c]));
                let stream = &sc.scan.depth_streams[usize::from(d.stream)];
                let (unit, bytes, width, height, edge_margin_px) = match stream.colour_depth(&v, calib).map_err(bad)? {
                    None => (v.unit, v.packed_native(), v.width(), v.height(), 0),
                    Some(c) => {
                        let (unit, bytes) = crate::depthstream::packed_samples(&c);
                        (unit, bytes, c.width, c.height, c.edge_margin_px)
                    }
                };
                w.write_all(&bytes).map_err(|e| bad(format!("writing the depth scratch file: {e}")))?;
                placed[g] = Some(SpillSlot { file: 0, offset, len: bytes.len(), unit, width, height, edge_margin_px });
                offset += bytes.len() as u64;
                Ok(())
            })?;
        }
        w.flush().map_err(err)?;
        drop(w);
        spill.files.push((path.clone(), file));
        for (g, p) in placed.into_iter().enumerate() {
            let f = &sc.scan.frames[plan.geo[g].frame_index];
            spill.slots.push(p.ok_or_else(|| {
                PreprocessError::Input(InputError::BadMessage {
                    path: sc.scene.files[f.loc.file].path.clone(),
                    topic: f.topic.clone(),
                    log_time_ns: f.log_time_ns,
                    reason: format!(
                        "frame {}: its registered depth message is gone on the second read",
                        plan.geo[g].frame_index
                    ),
                })
            })?);
        }
        Ok(spill)
    }

    fn read(&self, geo_pos: &[usize]) -> Result<Vec<Depth>, PreprocessError> {
        use std::os::unix::fs::FileExt as _;
        thread_local! {
            // The raw bytes of the image being read, reused: a fresh zeroed
            // buffer per image cost as much as the conversion.
            static RAW: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
        }
        geo_pos
            .par_iter()
            .map(|&g| {
                let SpillSlot { file, offset: off, len, unit, width: w, height: h, edge_margin_px } = self.slots[g];
                let (path, f) = &self.files[file];
                RAW.with_borrow_mut(|b| {
                    b.resize(len, 0);
                    f.read_exact_at(b, off).map_err(|source| PreprocessError::Output { path: path.clone(), source })?;
                    // Collected, not written into a zeroed vector (no memset);
                    // millimetres stay u16, as `Depth` keeps them.
                    let mut d = match unit {
                        DepthUnit::Millimetres => Depth::millimetres(
                            w,
                            h,
                            b.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect(),
                        ),
                        DepthUnit::Metres => Depth::metres(
                            w,
                            h,
                            b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
                        ),
                    };
                    d.edge_margin_px = edge_margin_px;
                    Ok(d)
                })
            })
            .collect()
    }

    /// The depth of usable frames `geo_pos`, through the bounded cache.
    pub fn load(&mut self, geo_pos: &[usize]) -> Result<Vec<std::sync::Arc<Depth>>, PreprocessError> {
        let mut missing: Vec<usize> = geo_pos.iter().copied().filter(|g| !self.cache.contains_key(g)).collect();
        missing.sort_unstable();
        missing.dedup();
        for (g, d) in missing.iter().zip(self.read(&missing)?) {
            self.cached_bytes += d.bytes();
            self.cache.insert(*g, std::sync::Arc::new(d));
            self.order.push_back(*g);
        }
        let out = geo_pos.iter().map(|g| self.cache[g].clone()).collect();
        // Oldest first, down to the budget (never below this request's images).
        while self.order.len() > geo_pos.len() && self.cached_bytes > SPILL_CACHE_BYTES {
            let old = self.order.pop_front().expect("non-empty");
            if let Some(d) = self.cache.remove(&old) {
                self.cached_bytes -= d.bytes();
            }
        }
        Ok(out)
    }
}
