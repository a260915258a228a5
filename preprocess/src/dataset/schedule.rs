//! Running the units of a plan: two workers, one unit each at a time,
//! results in unit order whatever the scheduling.

use super::frames::write_frames;
use super::manifest::verify_outputs;
use super::partition::Draft;
use super::shard::write_shard;
use super::tables::write_tables;
use crate::error::PreprocessError;
use crate::mcapread::McapFile;
use crate::plan::{Plan, UnitKind};
use crate::progress::progress;
use crate::scanned::ScannedScene;
use crate::settings::ShardSettings;
use donkit_format::manifest::{Manifest, UnitRecord};
use std::path::Path;

/// Run the units of the plan that `owned` selects; reuse what the previous
/// manifest has for an unchanged scene when its files still verify.
#[allow(clippy::too_many_arguments, reason = "the run's context, passed once")]
pub fn execute(
    out: &Path,
    scanned: &[ScannedScene],
    plan: &Plan,
    draft: &Draft,
    s: &ShardSettings,
    previous: Option<&Manifest>,
    owned: &dyn Fn(usize) -> bool,
    progress_on: bool,
) -> Result<(Vec<(usize, UnitRecord)>, usize), PreprocessError> {
    let units = plan.units();
    let total_frames: u64 = units
        .iter()
        .enumerate()
        .filter(|(i, _)| owned(*i))
        .map(|(_, (sc, u))| match u {
            UnitKind::Shard(n) => plan.scenes[*sc].shards[*n].len() as u64,
            _ => 0,
        })
        .sum();
    let pb = progress(progress_on, total_frames, "writing");
    let mine: Vec<(usize, UnitKind)> = units.iter().enumerate().filter(|(i, _)| owned(*i)).map(|(_, u)| *u).collect();
    // One unit at a time per worker, `UNIT_WORKERS` workers: one unit's reads
    // and writes overlap another's compute (which runs on the rayon pool), and
    // at most that many units hold a batch in memory. Results go to their
    // unit's slot, so the order of the output does not depend on scheduling.
    let results: Vec<UnitSlot> = (0..mine.len()).map(|_| std::sync::Mutex::new(None)).collect();
    // A scene's tables read its depth from its shards when this run owns
    // every shard unit of the scene, once those are done (written, or
    // verified and reused); otherwise from the recordings. The bytes are
    // the same either way. A tables unit comes after its scene's shard
    // units in `mine`, so when it waits, they have all been started and
    // never wait themselves.
    let mut shards_left = vec![0usize; scanned.len()];
    let mut all_owned = vec![true; scanned.len()];
    for (i, (si, u)) in units.iter().enumerate() {
        if let UnitKind::Shard(_) = u {
            if owned(i) {
                shards_left[*si] += 1;
            } else {
                all_owned[*si] = false;
            }
        }
    }
    let shards_left = std::sync::Mutex::new(shards_left);
    let shards_done = std::sync::Condvar::new();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let failed = std::sync::atomic::AtomicBool::new(false);
    let run_unit = |si: usize, unit: UnitKind| -> Result<(UnitRecord, bool), PreprocessError> {
        let sc = &scanned[si];
        let header = &draft.scenes[si];
        let name = unit.name();
        let prev = previous
            .and_then(|m| m.scenes.iter().find(|e| e.id == header.id && e.fingerprint == header.fingerprint))
            .and_then(|e| e.units.iter().find(|r| r.unit == name))
            .filter(|r| verify_outputs(out, &r.outputs));
        if let Some(r) = prev {
            if let UnitKind::Shard(n) = unit {
                pb.inc(plan.scenes[si].shards[n].len() as u64);
            }
            return Ok((r.clone(), true));
        }
        let sp = &plan.scenes[si];
        let rec = match unit {
            UnitKind::Shard(n) => {
                let mut files: Vec<McapFile> =
                    sc.scene.files.iter().map(|f| McapFile::open(&f.path)).collect::<Result<_, _>>()?;
                write_shard(out, sc, &sp.shards[n], n, &mut files, s, draft.pairs_per_frame, &pb)?
            }
            UnitKind::Frames => write_frames(out, sc, sp)?,
            UnitKind::Tables => {
                let from_shards = all_owned[si] && {
                    let mut left = shards_left.lock().expect("shard counts");
                    while left[si] > 0 {
                        left = shards_done.wait(left).expect("shard counts");
                    }
                    !failed.load(std::sync::atomic::Ordering::Relaxed)
                };
                write_tables(out, sc, sp, s, from_shards)?
            }
        };
        Ok((rec, false))
    };
    let workers = UNIT_WORKERS.min(mine.len()).max(1);
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| loop {
                let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if k >= mine.len() || failed.load(std::sync::atomic::Ordering::Relaxed) {
                    break;
                }
                let (si, unit) = mine[k];
                let r = run_unit(si, unit);
                if r.is_err() {
                    failed.store(true, std::sync::atomic::Ordering::Relaxed);
                }
                if let UnitKind::Shard(_) = unit {
                    shards_left.lock().expect("shard counts")[si] -= 1;
                    shards_done.notify_all();
                }
                *results[k].lock().expect("unit slot") = Some(r);
            });
        }
    });
    pb.finish_and_clear();
    let mut done = Vec::with_capacity(mine.len());
    let mut reused = 0;
    for ((si, _), slot) in mine.iter().zip(results) {
        match slot.into_inner().expect("unit slot") {
            Some(Ok((rec, was_reused))) => {
                reused += usize::from(was_reused);
                done.push((*si, rec));
            }
            Some(Err(e)) => return Err(e),
            // Not started because an earlier unit failed; that error is returned above or below.
            None => {}
        }
    }
    if done.len() < mine.len() {
        return Err(PreprocessError::Settings { reason: "a unit failed without an error (internal)".into() });
    }
    Ok((done, reused))
}

/// What one unit's worker left: its record and whether it was reused, or its error.
type UnitSlot = std::sync::Mutex<Option<Result<(UnitRecord, bool), PreprocessError>>>;

/// Units in flight at once (see `execute`).
const UNIT_WORKERS: usize = 2;
