//! Running the units of a plan: two workers, one unit each at a time,
//! results in unit order whatever the scheduling.

use super::draft::Draft;
use super::frames::write_frames;
use super::reuse::verify_outputs;
use super::shard::write_shard;
use super::tables::write_tables;
use crate::error::PreprocessError;
use crate::plan::{Plan, UnitKind};
use crate::progress::progress;
use crate::recording::Recording;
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
    // the same either way. A tables unit whose shards are still being
    // written is put aside and the worker takes the next unit; it runs as
    // soon as they are done. (It comes after its scene's shard units in
    // `mine`, so they have all been started when it is put aside, and they
    // never wait themselves.)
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
    let queue = std::sync::Mutex::new(Queue { next: 0, aside: Vec::new(), shards_left });
    let shards_done = std::sync::Condvar::new();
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
                let mut files: Vec<Recording> =
                    sc.scene.files.iter().map(|f| Recording::open(&f.path)).collect::<Result<_, _>>()?;
                write_shard(out, sc, &sp.shards[n], n, &mut files, s, draft.pairs_per_frame, &pb)?
            }
            UnitKind::Frames => write_frames(out, sc, sp)?,
            UnitKind::Tables => {
                // (Taken only once its scene's shards are done: `take`.)
                let from_shards = all_owned[si] && !failed.load(std::sync::atomic::Ordering::Relaxed);
                write_tables(out, sc, sp, s, from_shards)?
            }
        };
        Ok((rec, false))
    };
    let workers = UNIT_WORKERS.min(mine.len()).max(1);
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                while let Some(k) = take(&queue, &shards_done, &mine, &all_owned, &failed) {
                    let (si, unit) = mine[k];
                    let r = run_unit(si, unit);
                    if r.is_err() {
                        failed.store(true, std::sync::atomic::Ordering::Relaxed);
                    }
                    if let UnitKind::Shard(_) = unit {
                        queue.lock().expect("unit queue").shards_left[si] -= 1;
                    }
                    // (A worker waiting for a scene's shards, or to stop.)
                    shards_done.notify_all();
                    *results[k].lock().expect("unit slot") = Some(r);
                }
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

/// The units not yet taken: the next in order, the tables units put
/// aside until their scene's shards are done, and the shard units left per
/// scene.
struct Queue {
    next: usize,
    aside: Vec<usize>,
    shards_left: Vec<usize>,
}

/// The next unit for a worker: a tables unit put aside whose shards are now
/// done, else the next in order (a tables unit whose shards are being
/// written is put aside instead), else, while units are put aside, the
/// first of them to become ready; None when nothing is left or a unit failed.
fn take(
    queue: &std::sync::Mutex<Queue>,
    shards_done: &std::sync::Condvar,
    mine: &[(usize, UnitKind)],
    all_owned: &[bool],
    failed: &std::sync::atomic::AtomicBool,
) -> Option<usize> {
    let mut q = queue.lock().expect("unit queue");
    loop {
        if failed.load(std::sync::atomic::Ordering::Relaxed) {
            return None;
        }
        if let Some(pos) = q.aside.iter().position(|&k| q.shards_left[mine[k].0] == 0) {
            return Some(q.aside.remove(pos));
        }
        if q.next < mine.len() {
            let k = q.next;
            q.next += 1;
            let (si, unit) = mine[k];
            if unit == UnitKind::Tables && all_owned[si] && q.shards_left[si] > 0 {
                q.aside.push(k);
                continue;
            }
            return Some(k);
        }
        if q.aside.is_empty() {
            return None;
        }
        q = shards_done.wait(q).expect("unit queue");
    }
}

/// What one unit's worker left: its record and whether it was reused, or its error.
type UnitSlot = std::sync::Mutex<Option<Result<(UnitRecord, bool), PreprocessError>>>;

/// Units in flight at once (see `execute`).
const UNIT_WORKERS: usize = 2;
