//! What one consumer (a DataLoader worker of one rank) reads in one epoch:
//! the units of a split, in a seeded shard order, cut into contiguous and
//! disjoint slices, one per consumer.
//!
//! A unit is a frame (synthetic pairs: all its pairs go to the same
//! consumer, which renders them from one level-of-detail atlas) or one
//! geometric pair. Across the `count` consumers of an epoch every unit is
//! in exactly one slice.

use donkit_format::folds::FoldsDoc;
use donkit_format::read::{Dataset, ReadError};
use donkit_format::tables::GeometricTable;
use donkit_views::rng::PairRng;
use std::collections::BTreeMap;

/// Which units.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Frames, each with its synthetic pairs.
    Synthetic,
    /// Geometric pairs of `geometric/<scene>.npz`.
    Geometric,
}

/// Which part of the dataset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Split {
    /// Every scene of the dataset.
    All,
    /// A role (`train`, `val`, `test`) of a fold of `folds.json`.
    Fold {
        /// Fold number.
        fold: u32,
        /// `train`, `val` or `test`.
        role: String,
    },
}

/// A frame a unit needs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameRef {
    /// Scene id.
    pub scene: String,
    /// Frame index.
    pub frame_index: usize,
    /// Sample key.
    pub key: String,
    /// Shard, relative to the root.
    pub shard: String,
    /// Content hash (the fresh draws' key).
    pub hash: [u8; 32],
}

/// A geometric table: where it is and which frames its pairs join.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TableRef {
    /// Scene id.
    pub scene: String,
    /// The file, relative to the root.
    pub rel: String,
    /// Frame A per pair.
    pub frame_a: Vec<i32>,
    /// Frame B per pair.
    pub frame_b: Vec<i32>,
}

/// One unit of work.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unit {
    /// Frame `frames[i]`.
    Frame(usize),
    /// Pair `m` of geometric table `t`.
    GeoPair {
        /// Index into [`Plan::tables`].
        t: usize,
        /// Pair.
        m: usize,
    },
}

/// The units of a split, grouped for shuffling (by shard, or by scene
/// table), in canonical order.
#[derive(Debug)]
pub struct Plan {
    /// Frames referenced by the units.
    pub frames: Vec<FrameRef>,
    /// Geometric tables, without their correspondences (a stream reads
    /// those of the table it is at); pair frames are looked up in
    /// `frame_of[(scene, index)]`.
    pub tables: Vec<TableRef>,
    /// Frame lookup by (scene, frame index).
    pub frame_of: BTreeMap<(String, usize), usize>,
    /// Groups of units (a shard's frames, a table's pairs).
    pub groups: Vec<Vec<Unit>>,
}

fn content(ds: &Dataset, rel: &str, reason: String) -> ReadError {
    ReadError::Content { path: ds.path(rel), reason }
}

/// The split's entries (scene ids or stills groups) from `folds.json`.
fn split_entries(ds: &Dataset, folds: Option<&FoldsDoc>, split: &Split) -> Result<Option<Vec<String>>, ReadError> {
    let Split::Fold { fold, role } = split else { return Ok(None) };
    let doc = folds.ok_or_else(|| {
        content(
            ds,
            donkit_format::layout::FOLDS,
            "the dataset has no folds (made without --folds); use split=\"all\"".into(),
        )
    })?;
    let f = doc.folds.iter().find(|f| f.fold == *fold).ok_or_else(|| {
        content(ds, donkit_format::layout::FOLDS, format!("no fold {fold} (the dataset has {} folds)", doc.folds.len()))
    })?;
    let list = match role.as_str() {
        "train" => &f.train,
        "val" => &f.val,
        "test" => &f.test,
        other => {
            return Err(content(
                ds,
                donkit_format::layout::FOLDS,
                format!("split `{other}` is not train, val, test or all"),
            ))
        }
    };
    Ok(Some(list.clone()))
}

fn parse_hash(ds: &Dataset, rel: &str, hex: &str) -> Result<[u8; 32], ReadError> {
    blake3::Hash::from_hex(hex)
        .map(|h| *h.as_bytes())
        .map_err(|e| content(ds, rel, format!("frame hash `{hex}` is not 64 hex digits: {e}")))
}

impl Plan {
    /// The plan of `kind` units of `split`.
    pub fn new(ds: &Dataset, kind: Kind, split: &Split) -> Result<Self, ReadError> {
        let manifest = ds.manifest()?;
        let folds = ds.folds()?;
        // (scene, only these frames) in manifest order.
        let mut wanted: Vec<(String, Option<Vec<usize>>)> = Vec::new();
        match split_entries(ds, folds.as_ref(), split)? {
            None => wanted.extend(manifest.scenes.iter().map(|s| (s.id.clone(), None))),
            Some(entries) => {
                for e in entries {
                    let group = folds.as_ref().and_then(|d| d.groups.iter().find(|g| g.name == e));
                    match group {
                        Some(g) => wanted.push((g.scene.clone(), Some(g.frames.clone()))),
                        None => wanted.push((e, None)),
                    }
                }
            }
        }
        let mut plan = Self { frames: Vec::new(), tables: Vec::new(), frame_of: BTreeMap::new(), groups: Vec::new() };
        let mut shard_group: BTreeMap<String, usize> = BTreeMap::new();
        for (scene, only) in &wanted {
            let table = ds.frames(scene)?;
            let rel = donkit_format::layout::frames_table(scene);
            let keep = |i: usize| only.as_ref().is_none_or(|o| o.contains(&i));
            for row in table.frames.iter().filter(|r| keep(r.frame_index)) {
                let i = plan.frames.len();
                plan.frames.push(FrameRef {
                    scene: scene.clone(),
                    frame_index: row.frame_index,
                    key: row.key.clone(),
                    shard: row.shard.clone(),
                    hash: parse_hash(ds, &rel, &row.hash)?,
                });
                plan.frame_of.insert((scene.clone(), row.frame_index), i);
                if kind == Kind::Synthetic {
                    let g = *shard_group.entry(row.shard.clone()).or_insert_with(|| {
                        plan.groups.push(Vec::new());
                        plan.groups.len() - 1
                    });
                    plan.groups[g].push(Unit::Frame(i));
                }
            }
            if kind == Kind::Geometric {
                let rel = donkit_format::layout::geometric_table(scene);
                if !ds.path(&rel).exists() {
                    continue; // stills and scenes without poses have no geometric pairs
                }
                let t = ds.geometric_table(&rel)?;
                for (m, (&a, &b)) in t.frame_a.iter().zip(&t.frame_b).enumerate() {
                    for f in [a, b] {
                        let known =
                            usize::try_from(f).ok().filter(|&f| plan.frame_of.contains_key(&(scene.clone(), f)));
                        if known.is_none() {
                            return Err(content(
                                ds,
                                &rel,
                                format!("pair {m} names frame {f}, which `frames/{scene}.json` lacks"),
                            ));
                        }
                    }
                }
                let ti = plan.tables.len();
                plan.groups.push((0..t.pairs()).map(|m| Unit::GeoPair { t: ti, m }).collect());
                let GeometricTable { frame_a, frame_b, .. } = t;
                plan.tables.push(TableRef { scene: scene.clone(), rel, frame_a, frame_b });
            }
        }
        plan.groups.retain(|g| !g.is_empty());
        Ok(plan)
    }

    /// The units of worker `worker.0` of `worker.1` of rank `rank.0` of
    /// `rank.1` in epoch `epoch`: groups in a seeded order (canonical order
    /// when not shuffled), concatenated, cut into `rank.1` contiguous,
    /// near-equal slices, and the rank's slice cut again among its workers.
    /// A rank's units do not depend on how many workers it has.
    #[must_use]
    pub fn slice(
        &self,
        seed: u64,
        epoch: u64,
        shuffle: bool,
        rank: (usize, usize),
        worker: (usize, usize),
    ) -> Vec<Unit> {
        let mut order: Vec<usize> = (0..self.groups.len()).collect();
        if shuffle {
            let mut rng = order_rng(seed, epoch);
            let perm = rng.randperm(order.len());
            order = perm;
        }
        let all: Vec<Unit> = order.iter().flat_map(|&g| self.groups[g].iter().copied()).collect();
        let part = |v: &[Unit], (index, count): (usize, usize)| -> Vec<Unit> {
            let (n, count) = (v.len(), count.max(1));
            v[(n * index / count).min(n)..(n * (index + 1) / count).min(n)].to_vec()
        };
        part(&part(&all, rank), worker)
    }
}

/// The generator of an epoch's shard order (the same for every consumer).
fn order_rng(seed: u64, epoch: u64) -> PairRng {
    let mut h = blake3::Hasher::new();
    h.update(b"donkit-order-v1");
    h.update(&seed.to_le_bytes());
    h.update(&epoch.to_le_bytes());
    PairRng::from_key(*h.finalize().as_bytes())
}

/// The generator of one consumer's shuffle buffer.
#[must_use]
pub fn buffer_rng(seed: u64, epoch: u64, rank: (usize, usize), worker: (usize, usize)) -> PairRng {
    let mut h = blake3::Hasher::new();
    h.update(b"donkit-buffer-v1");
    h.update(&seed.to_le_bytes());
    h.update(&epoch.to_le_bytes());
    for v in [rank.0, rank.1, worker.0, worker.1] {
        h.update(&(v as u64).to_le_bytes());
    }
    PairRng::from_key(*h.finalize().as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(groups: &[usize]) -> Plan {
        let mut p = Plan { frames: Vec::new(), tables: Vec::new(), frame_of: BTreeMap::new(), groups: Vec::new() };
        let mut i = 0;
        for &n in groups {
            p.groups.push((i..i + n).map(Unit::Frame).collect());
            i += n;
        }
        p
    }

    #[test]
    fn slices_cover_every_unit_once() {
        let p = plan(&[5, 1, 7, 3, 0, 2]);
        let consumers = |ranks: usize, workers: usize| -> Vec<((usize, usize), (usize, usize))> {
            (0..ranks).flat_map(|r| (0..workers).map(move |w| ((r, ranks), (w, workers)))).collect()
        };
        for (ranks, workers) in [(1, 1), (1, 2), (2, 2), (3, 1), (2, 3), (7, 1), (5, 5)] {
            for epoch in 0..3 {
                let all = consumers(ranks, workers);
                let mut seen: Vec<Unit> = all.iter().flat_map(|&(r, w)| p.slice(9, epoch, true, r, w)).collect();
                seen.sort_by_key(|u| match u {
                    Unit::Frame(i) => *i,
                    Unit::GeoPair { .. } => usize::MAX,
                });
                assert_eq!(seen, (0..18).map(Unit::Frame).collect::<Vec<_>>(), "{ranks}x{workers} epoch {epoch}");
                // Ranks get near-equal shares, whatever their worker count.
                let per_rank: Vec<usize> =
                    (0..ranks).map(|r| p.slice(9, epoch, true, (r, ranks), (0, 1)).len()).collect();
                assert!(per_rank.iter().max().unwrap() - per_rank.iter().min().unwrap() <= 1, "{per_rank:?}");
                for (r, &n) in per_rank.iter().enumerate() {
                    let split: usize =
                        (0..workers).map(|w| p.slice(9, epoch, true, (r, ranks), (w, workers)).len()).sum();
                    assert_eq!(split, n);
                }
            }
        }
    }

    #[test]
    fn order_is_seeded_and_changes_per_epoch() {
        let p = plan(&[2, 2, 2, 2, 2, 2, 2, 2]);
        assert_eq!(p.slice(1, 0, true, (0, 1), (0, 1)), p.slice(1, 0, true, (0, 1), (0, 1)));
        assert_ne!(p.slice(1, 0, true, (0, 1), (0, 1)), p.slice(1, 1, true, (0, 1), (0, 1)));
        assert_eq!(p.slice(1, 5, false, (0, 1), (0, 1)), (0..16).map(Unit::Frame).collect::<Vec<_>>());
        // A shard's frames stay together.
        let s = p.slice(1, 3, true, (0, 1), (0, 1));
        for w in s.chunks(2) {
            let (Unit::Frame(a), Unit::Frame(b)) = (w[0], w[1]) else { panic!() };
            assert_eq!((a / 2, a % 2, b), (b / 2, 0, a + 1));
        }
    }
}
