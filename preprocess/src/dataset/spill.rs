//! The registered depth of a scene's usable frames, spilled once to an
//! uncompressed scratch file for the tables' random access.

use crate::error::{InputError, PreprocessError};
use crate::geometric::Depth;
use crate::mcapread::McapFile;
use crate::plan::ScenePlan;
use crate::scanned::ScannedScene;
use donkit_schemas::image::RawImageView;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// The registered depth of a scene's usable frames, copied once in one
/// sequential pass into an uncompressed scratch file next to the outputs,
/// so that the tables' random access costs one read per image instead of
/// a chunk decompression (bounded memory for any scene length). Removed
/// when dropped.
pub struct DepthSpill {
    path: PathBuf,
    file: std::fs::File,
    /// Per usable frame, where its depth is.
    slots: Vec<SpillSlot>,
    /// The most recently loaded images (bounded: `SPILL_CACHE` images).
    cache: std::collections::HashMap<usize, std::sync::Arc<Depth>>,
    /// Their load order, oldest first.
    order: std::collections::VecDeque<usize>,
}

/// Depth images a scene's tables keep decoded (≈ 1.2 MB each at 640×480).
const SPILL_CACHE: usize = 64;

fn unit_bytes(u: donkit_schemas::image::DepthUnit) -> usize {
    match u {
        donkit_schemas::image::DepthUnit::Millimetres => 2,
        donkit_schemas::image::DepthUnit::Metres => 4,
    }
}

/// Where one depth image is in the scratch file.
#[derive(Debug, Clone, Copy)]
struct SpillSlot {
    offset: u64,
    len: usize,
    unit: donkit_schemas::image::DepthUnit,
    width: u32,
    height: u32,
}

impl Drop for DepthSpill {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

impl DepthSpill {
    /// Copy the depth of the scene's usable frames into the scratch file.
    pub fn build(out: &Path, sc: &ScannedScene, plan: &ScenePlan) -> Result<Self, PreprocessError> {
        use std::io::Write as _;
        let id = sc.scene.id.as_str();
        let path = out.join(format!(".spill-{id}-{}.depth.tmp", std::process::id()));
        let err = |source| PreprocessError::Output { path: path.clone(), source };
        let file =
            std::fs::OpenOptions::new().create(true).truncate(true).read(true).write(true).open(&path).map_err(err)?;
        let mut spill = Self {
            path: path.clone(),
            file,
            slots: Vec::with_capacity(plan.geo.len()),
            cache: std::collections::HashMap::new(),
            order: std::collections::VecDeque::new(),
        };
        let mut want: std::collections::HashMap<(usize, u64, u32), usize> = std::collections::HashMap::new();
        for (g, f) in plan.geo.iter().enumerate() {
            let d = sc.scan.frames[f.frame_index].depth.expect("usable frames have depth");
            want.insert((d.loc.file, d.loc.chunk, d.loc.ordinal), g);
        }
        let mut placed: Vec<Option<SpillSlot>> = vec![None; plan.geo.len()];
        let mut w = std::io::BufWriter::with_capacity(1 << 20, &spill.file);
        let mut offset = 0u64;
        for (fi, input) in sc.scene.files.iter().enumerate() {
            let mut f = McapFile::open(&input.path)?;
            f.for_each_message_where(&|c, o| want.contains_key(&(fi, c, o)), |ch, m| {
                let Some(&g) = want.get(&(fi, m.chunk_offset, m.ordinal)) else { return Ok(()) };
                let bad = |reason: String| InputError::BadMessage {
                    path: input.path.clone(),
                    topic: ch.topic.clone(),
                    log_time_ns: m.log_time,
                    reason: format!("depth of frame {}: {reason}", plan.geo[g].frame_index),
                };
                let codec = sc.scan.frames[plan.geo[g].frame_index].depth.expect("usable frames have depth").codec;
                let img = crate::msgs::raw_image(codec, &m.data).map_err(|e| bad(e.to_string()))?;
                let v =
                    RawImageView::new(&img).and_then(RawImageView::require_depth).map_err(|e| bad(e.to_string()))?;
                let bytes = v.packed_native();
                w.write_all(&bytes).map_err(|e| bad(format!("writing the depth scratch file: {e}")))?;
                placed[g] =
                    Some(SpillSlot { offset, len: bytes.len(), unit: v.unit, width: v.width(), height: v.height() });
                offset += bytes.len() as u64;
                Ok(())
            })?;
        }
        w.flush().map_err(err)?;
        drop(w);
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
        geo_pos
            .par_iter()
            .map(|&g| {
                let SpillSlot { offset: off, len, unit, width: w, height: h } = self.slots[g];
                let mut b = vec![0u8; len];
                self.file
                    .read_exact_at(&mut b, off)
                    .map_err(|source| PreprocessError::Output { path: self.path.clone(), source })?;
                let mut z_m = vec![0f32; len / unit_bytes(unit)];
                match unit {
                    donkit_schemas::image::DepthUnit::Millimetres => {
                        for (z, c) in z_m.iter_mut().zip(b.chunks_exact(2)) {
                            let mm = u16::from_le_bytes([c[0], c[1]]);
                            *z = if mm == 0 { f32::NAN } else { f32::from(mm) / 1000.0 };
                        }
                    }
                    donkit_schemas::image::DepthUnit::Metres => {
                        for (z, c) in z_m.iter_mut().zip(b.chunks_exact(4)) {
                            *z = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                        }
                    }
                }
                Ok(Depth { width: w, height: h, z_m })
            })
            .collect()
    }

    /// The depth of usable frames `geo_pos`, through the bounded cache.
    pub fn load(&mut self, geo_pos: &[usize]) -> Result<Vec<std::sync::Arc<Depth>>, PreprocessError> {
        let mut missing: Vec<usize> = geo_pos.iter().copied().filter(|g| !self.cache.contains_key(g)).collect();
        missing.sort_unstable();
        missing.dedup();
        for (g, d) in missing.iter().zip(self.read(&missing)?) {
            self.cache.insert(*g, std::sync::Arc::new(d));
            self.order.push_back(*g);
        }
        let out = geo_pos.iter().map(|g| self.cache[g].clone()).collect();
        while self.order.len() > SPILL_CACHE.max(geo_pos.len()) {
            let old = self.order.pop_front().expect("non-empty");
            self.cache.remove(&old);
        }
        Ok(out)
    }
}
