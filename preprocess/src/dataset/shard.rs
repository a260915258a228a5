//! One shard unit: its frames' messages fetched chunk by chunk, samples
//! built in parallel, appended in order to a tar written under a
//! temporary name and hashed as it goes.

use super::output::OutputWriter;
use super::sample::{build_sample, BuiltSample, FrameInput, Member, SampleError};
use crate::error::{InputError, PreprocessError};
use crate::plan::UnitKind;
use crate::recording::Recording;
use crate::scanned::ScannedScene;
use crate::settings::ShardSettings;
use donkit_format::layout::shard_name;
use donkit_format::manifest::{OutputFile, UnitRecord};
use donkit_format::tar;
use rayon::prelude::*;
use std::path::Path;

/// A tar being written, hashed as it goes.
struct ShardWriter {
    file: OutputWriter,
    samples: usize,
}

impl ShardWriter {
    fn create(out: &Path, rel: &str) -> Result<Self, PreprocessError> {
        Ok(Self { file: OutputWriter::create(out, rel)?, samples: 0 })
    }

    fn append(&mut self, members: &[Member]) -> Result<(), PreprocessError> {
        for m in members {
            tar::append_parts(&mut self.file, &m.name, &[&m.head, &m.body])
                .map_err(|source| PreprocessError::Shard { path: self.file.path().to_owned(), source })?;
        }
        self.samples += 1;
        Ok(())
    }

    fn finish(mut self) -> Result<(OutputFile, usize), PreprocessError> {
        tar::finish(&mut self.file)
            .map_err(|source| PreprocessError::Shard { path: self.file.path().to_owned(), source })?;
        Ok((self.file.finish()?, self.samples))
    }
}

fn fetch_messages(files: &mut [Recording], locs: &[crate::scan::Loc]) -> Result<Vec<bytes::Bytes>, PreprocessError> {
    let mut out: Vec<Option<bytes::Bytes>> = vec![None; locs.len()];
    for (fi, file) in files.iter_mut().enumerate() {
        let (wanted, slots): (Vec<(u64, u32)>, Vec<usize>) =
            locs.iter().enumerate().filter(|(_, l)| l.file == fi).map(|(k, l)| ((l.chunk, l.ordinal), k)).unzip();
        if wanted.is_empty() {
            continue;
        }
        for (m, k) in file.fetch(&wanted)?.into_iter().zip(slots) {
            out[k] = Some(m.data);
        }
    }
    Ok(out.into_iter().map(|m| m.expect("fetched")).collect())
}

#[allow(clippy::too_many_arguments, reason = "one shard's context, passed once from `execute`")]
/// Write shard `n` of a scene: its frames, in order, as samples.
pub fn write_shard(
    out: &Path,
    sc: &ScannedScene,
    frames_of_shard: &[usize],
    n: usize,
    files: &mut [Recording],
    s: &ShardSettings,
    p: u32,
    pb: &indicatif::ProgressBar,
) -> Result<UnitRecord, PreprocessError> {
    let scene = &sc.scene;
    let id = scene.id.as_str();
    let frames = &sc.scan.frames;
    let batch = (rayon::current_num_threads() * 4).max(8);
    let mut writer = ShardWriter::create(out, &shard_name(id, n))?;
    let (mut pairs, mut shortfalls) = (0u64, 0u64);
    for chunk in frames_of_shard.chunks(batch) {
        // Colour and depth of this batch, each chunk of each file read once.
        let mut locs = Vec::new();
        for &i in chunk {
            locs.push(frames[i].loc);
            if let Some(d) = frames[i].depth {
                locs.push(d.loc);
            }
        }
        let mut msgs = fetch_messages(files, &locs)?.into_iter();
        let inputs: Vec<FrameInput<'_>> = chunk
            .iter()
            .map(|&i| {
                let rec = &frames[i];
                FrameInput {
                    scene: id,
                    index: i,
                    rec,
                    color: msgs.next().expect("colour"),
                    depth: rec.depth.map(|_| msgs.next().expect("depth")),
                    depth_stream: rec.depth.map(|d| &sc.scan.depth_streams[usize::from(d.stream)]),
                    calib: rec.calib.and_then(|c| sc.scan.calibs.get(&rec.camera).map(|l| &l[c])),
                    source_file: &scene.files[rec.loc.file].rel,
                }
            })
            .collect();
        let built: Vec<Result<BuiltSample, SampleError>> = inputs.par_iter().map(|fi| build_sample(fi, s, p)).collect();
        for (fi, b) in inputs.iter().zip(built) {
            let b = b.map_err(|e| InputError::BadMessage {
                path: scene.files[fi.rec.loc.file].path.clone(),
                topic: fi.rec.topic.clone(),
                log_time_ns: fi.rec.log_time_ns,
                reason: format!("frame {}: {e}", fi.index),
            })?;
            writer.append(&b.members)?;
            pairs += b.pairs;
            shortfalls += b.shortfalls;
            pb.inc(1);
        }
    }
    let (o, _) = writer.finish()?;
    Ok(UnitRecord { pairs, shortfalls, ..UnitRecord::new(UnitKind::Shard(n).name(), vec![o]) })
}
