//! One shard unit: its frames' messages fetched chunk by chunk, samples
//! built in parallel, appended in order to a tar written under a
//! temporary name and hashed as it goes.

use super::sample::{build_sample, BuiltSample, FrameInput, SampleError};
use crate::error::{InputError, PreprocessError};
use crate::mcapread::McapFile;
use crate::plan::UnitKind;
use crate::scanned::ScannedScene;
use crate::settings::ShardSettings;
use donkit_format::layout::{shard_name, temporary};
use donkit_format::manifest::{OutputFile, UnitRecord};
use donkit_format::tar;
use rayon::prelude::*;
use std::io::Write;
use std::path::{Path, PathBuf};

/// A tar being written, hashed as it goes.
struct ShardWriter {
    rel: String,
    tmp: PathBuf,
    path: PathBuf,
    w: std::io::BufWriter<std::fs::File>,
    hasher: blake3::Hasher,
    size: u64,
    samples: usize,
}

struct HashingWrite<'a>(&'a mut ShardWriter);

impl Write for HashingWrite<'_> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.0.w.write(buf)?;
        self.0.hasher.update(&buf[..n]);
        self.0.size += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.0.w.flush()
    }
}

impl ShardWriter {
    fn create(out: &Path, rel: String) -> Result<Self, PreprocessError> {
        let path = out.join(&rel);
        let tmp = temporary(&path);
        let err = |source| PreprocessError::Output { path: path.clone(), source };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(err)?;
        }
        let f = std::fs::File::create(&tmp).map_err(err)?;
        Ok(Self {
            rel,
            tmp,
            path,
            w: std::io::BufWriter::with_capacity(1 << 20, f),
            hasher: blake3::Hasher::new(),
            size: 0,
            samples: 0,
        })
    }

    fn append(&mut self, members: &[(String, bytes::Bytes)]) -> Result<(), PreprocessError> {
        let path = self.path.clone();
        for (name, data) in members {
            tar::append(&mut HashingWrite(self), name, data)
                .map_err(|source| PreprocessError::Shard { path: path.clone(), source })?;
        }
        self.samples += 1;
        Ok(())
    }

    fn finish(mut self) -> Result<(OutputFile, usize), PreprocessError> {
        let path = self.path.clone();
        let err = |source| PreprocessError::Output { path: path.clone(), source };
        tar::finish(&mut HashingWrite(&mut self))
            .map_err(|source| PreprocessError::Shard { path: path.clone(), source })?;
        let f = self.w.into_inner().map_err(|e| err(e.into_error()))?;
        f.sync_all().map_err(err)?;
        drop(f);
        std::fs::rename(&self.tmp, &self.path).map_err(err)?;
        Ok((
            OutputFile { path: self.rel, size: self.size, blake3: self.hasher.finalize().to_hex().to_string() },
            self.samples,
        ))
    }
}

fn fetch_messages(files: &mut [McapFile], locs: &[crate::scan::Loc]) -> Result<Vec<bytes::Bytes>, PreprocessError> {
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
    files: &mut [McapFile],
    s: &ShardSettings,
    p: u32,
    pb: &indicatif::ProgressBar,
) -> Result<UnitRecord, PreprocessError> {
    let scene = &sc.scene;
    let id = scene.id.as_str();
    let frames = &sc.scan.frames;
    let batch = (rayon::current_num_threads() * 4).max(8);
    let mut writer = ShardWriter::create(out, shard_name(id, n))?;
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
