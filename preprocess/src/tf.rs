//! The transform tree of a scene: static transforms (hand-eye, base) and
//! dynamic ones (the flange pose at 100–1000 Hz), looked up at an image
//! stamp by composing `parent_from_child` edges up to the world frame,
//! interpolating each dynamic edge between its two bracketing samples
//! (linear translation, slerp rotation). No extrapolation; bounded gaps.

use donkit_schemas::geom::{Pose, Quat};
use donkit_schemas::msg::FrameTransform;
use std::collections::{BTreeMap, BTreeSet};

/// Why a pose cannot be resolved.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PoseError {
    /// The frame never appears in the tree.
    #[error("frame `{frame}` is not in the transform tree")]
    UnknownFrame {
        /// The frame.
        frame: String,
    },
    /// The frame's chain ends at another root.
    #[error("frame `{frame}` is not connected to the world frame `{world}` (its root is `{root}`)")]
    NotConnected {
        /// The frame.
        frame: String,
        /// The world frame.
        world: String,
        /// Where the chain ended.
        root: String,
    },
    /// The stamp is outside the samples of a dynamic edge.
    #[error("edge {parent} → {child}: stamp {stamp_ns} ns is outside its samples [{first_ns}, {last_ns}] (no extrapolation)")]
    Extrapolation {
        /// Parent frame.
        parent: String,
        /// Child frame.
        child: String,
        /// The stamp.
        stamp_ns: u64,
        /// First sample.
        first_ns: u64,
        /// Last sample.
        last_ns: u64,
    },
    /// The bracketing samples are too far apart.
    #[error("edge {parent} → {child}: samples around {stamp_ns} ns are {gap_ns} ns apart (limit {limit_ns} ns)")]
    Gap {
        /// Parent frame.
        parent: String,
        /// Child frame.
        child: String,
        /// The stamp.
        stamp_ns: u64,
        /// The gap.
        gap_ns: u64,
        /// The limit.
        limit_ns: u64,
    },
    /// The tree has several roots and no world frame was chosen.
    #[error("the transform tree has several roots {roots:?}: choose the world frame")]
    SeveralRoots {
        /// The roots.
        roots: Vec<String>,
    },
}

#[derive(Debug, Default)]
struct Edge {
    parent: String,
    fixed: Option<Pose>,
    samples: Vec<(u64, Pose)>,
    sorted: bool,
}

/// All transforms of a scene.
#[derive(Debug, Default)]
pub struct TransformBuffer {
    edges: BTreeMap<String, Edge>,
}

/// A transform that cannot join the tree.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TransformError {
    /// No parent or child frame id.
    #[error("a transform without parent or child frame id")]
    Unnamed,
    /// A rotation of zero norm or NaN, or a non-finite translation.
    #[error("transform {parent} → {child}: invalid rotation or translation")]
    Invalid {
        /// Parent frame.
        parent: String,
        /// Child frame.
        child: String,
    },
    /// A frame with a second parent.
    #[error("frame `{child}` has two parents: `{first}` and `{second}`")]
    TwoParents {
        /// The frame.
        child: String,
        /// Its parent so far.
        first: String,
        /// The other.
        second: String,
    },
}

impl TransformBuffer {
    /// Add one transform (`parent_from_child` at its own timestamp).
    pub fn add(&mut self, t: &FrameTransform, is_static: bool) -> Result<(), TransformError> {
        if t.parent_frame_id.is_empty() || t.child_frame_id.is_empty() {
            return Err(TransformError::Unnamed);
        }
        let mut p = Pose::from_frame_transform(t);
        let q = p.rotation;
        let n = (q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z).sqrt();
        if n.is_nan() || n <= 1e-6 || !p.translation.iter().all(|x| x.is_finite()) {
            return Err(TransformError::Invalid { parent: t.parent_frame_id.clone(), child: t.child_frame_id.clone() });
        }
        p.rotation = Quat { w: q.w / n, x: q.x / n, y: q.y / n, z: q.z / n };
        let e = self
            .edges
            .entry(t.child_frame_id.clone())
            .or_insert_with(|| Edge { parent: t.parent_frame_id.clone(), ..Edge::default() });
        if e.parent != t.parent_frame_id {
            return Err(TransformError::TwoParents {
                child: t.child_frame_id.clone(),
                first: e.parent.clone(),
                second: t.parent_frame_id.clone(),
            });
        }
        if is_static {
            e.fixed = Some(p);
        } else {
            let stamp = t.timestamp.as_ref().map_or(0, donkit_schemas::msg::Timestamp::total_nanos);
            if e.samples.last().is_some_and(|(s, _)| *s > stamp) {
                e.sorted = false;
            }
            e.samples.push((stamp, p));
        }
        Ok(())
    }

    fn prepare(&mut self) {
        for e in self.edges.values_mut() {
            if !e.sorted {
                e.samples.sort_by_key(|s| s.0);
                e.samples.dedup_by_key(|s| s.0);
                e.sorted = true;
            }
        }
    }

    /// True when no transform was added.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.edges.is_empty()
    }

    /// The roots of the tree (frames that are parents but never children).
    #[must_use]
    pub fn roots(&self) -> Vec<String> {
        let parents: BTreeSet<&String> = self.edges.values().map(|e| &e.parent).collect();
        parents.into_iter().filter(|p| !self.edges.contains_key(*p)).cloned().collect()
    }

    /// The world frame: `preferred`, or the single root.
    pub fn world(&self, preferred: Option<&str>) -> Result<String, PoseError> {
        if let Some(w) = preferred {
            return Ok(w.to_owned());
        }
        let roots = self.roots();
        match roots.len() {
            1 => Ok(roots[0].clone()),
            _ => Err(PoseError::SeveralRoots { roots }),
        }
    }

    /// `target_from_source` at `stamp_ns`, through the root the two frames
    /// share (a depth optical frame and a colour optical frame are
    /// siblings under the camera's link, not one above the other).
    pub fn between(&mut self, target: &str, source: &str, stamp_ns: u64, max_gap_ns: u64) -> Result<Pose, PoseError> {
        let root_of = |buf: &Self, f: &str| {
            let mut cur = f.to_owned();
            for _ in 0..64 {
                match buf.edges.get(&cur) {
                    Some(e) => cur.clone_from(&e.parent),
                    None => break,
                }
            }
            cur
        };
        let root = root_of(self, target);
        let root_from_target = self.lookup(&root, target, stamp_ns, max_gap_ns)?;
        let root_from_source = self.lookup(&root, source, stamp_ns, max_gap_ns)?;
        Ok(root_from_target.inverse() * root_from_source)
    }

    /// `world_from_frame` at `stamp_ns`.
    pub fn lookup(&mut self, world: &str, frame: &str, stamp_ns: u64, max_gap_ns: u64) -> Result<Pose, PoseError> {
        self.prepare();
        let mut pose = Pose::IDENTITY; // world_from_frame, built from the frame upwards
        let mut cur = frame.to_owned();
        if cur != world && !self.edges.contains_key(&cur) {
            return Err(PoseError::UnknownFrame { frame: cur });
        }
        let mut hops = 0;
        while cur != world {
            let Some(e) = self.edges.get(&cur) else {
                return Err(PoseError::NotConnected { frame: frame.to_owned(), world: world.to_owned(), root: cur });
            };
            let parent_from_child = match (&e.fixed, e.samples.is_empty()) {
                (Some(p), true) => *p,
                _ => interpolate(&e.samples, &e.parent, &cur, stamp_ns, max_gap_ns)?,
            };
            pose = parent_from_child * pose;
            cur.clone_from(&e.parent);
            hops += 1;
            if hops > 64 {
                return Err(PoseError::NotConnected {
                    frame: frame.to_owned(),
                    world: world.to_owned(),
                    root: "(cycle)".into(),
                });
            }
        }
        Ok(pose)
    }
}

fn interpolate(samples: &[(u64, Pose)], parent: &str, child: &str, t: u64, max_gap: u64) -> Result<Pose, PoseError> {
    let (first, last) = (samples[0].0, samples[samples.len() - 1].0);
    if t < first || t > last {
        return Err(PoseError::Extrapolation {
            parent: parent.into(),
            child: child.into(),
            stamp_ns: t,
            first_ns: first,
            last_ns: last,
        });
    }
    let i = samples.partition_point(|s| s.0 <= t);
    let (s0, p0) = samples[i - 1];
    if s0 == t {
        return Ok(p0);
    }
    let (s1, p1) = samples[i];
    if s1 - s0 > max_gap {
        return Err(PoseError::Gap {
            parent: parent.into(),
            child: child.into(),
            stamp_ns: t,
            gap_ns: s1 - s0,
            limit_ns: max_gap,
        });
    }
    #[allow(clippy::cast_precision_loss, reason = "a fraction of a gap bounded by max_tf_gap_ns")]
    let f = (t - s0) as f64 / (s1 - s0) as f64;
    Ok(p0.interpolate(&p1, f))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ft(parent: &str, child: &str, p: &Pose, stamp: u64) -> FrameTransform {
        p.to_frame_transform(parent, child, stamp)
    }

    #[test]
    fn chain_order_and_interpolation() {
        let mut tf = TransformBuffer::default();
        let world_from_base = Pose::new(Quat::from_axis_angle([0.0, 0.0, 1.0], 0.5), [1.0, 0.0, 0.0]);
        let flange_from_cam = Pose::new(Quat::from_axis_angle([1.0, 0.0, 0.0], 0.2), [0.0, 0.1, 0.0]);
        tf.add(&ft("world", "base", &world_from_base, 0), true).unwrap();
        tf.add(&ft("flange", "cam", &flange_from_cam, 0), true).unwrap();
        let b0 = Pose::new(Quat::IDENTITY, [0.0, 0.0, 1.0]);
        let b1 = Pose::new(Quat::from_axis_angle([0.0, 0.0, 1.0], 0.1), [0.1, 0.0, 1.0]);
        tf.add(&ft("base", "flange", &b0, 1_000), false).unwrap();
        tf.add(&ft("base", "flange", &b1, 2_000), false).unwrap();
        assert_eq!(tf.world(None).unwrap(), "world");
        let got = tf.lookup("world", "cam", 1_500, 10_000).unwrap();
        let want = world_from_base * b0.interpolate(&b1, 0.5) * flange_from_cam;
        let x = [0.3, 0.2, 0.1];
        let (a, b) = (got.transform_point(x), want.transform_point(x));
        assert!((0..3).all(|i| (a[i] - b[i]).abs() < 1e-12));
        assert!(matches!(tf.lookup("world", "cam", 2_001, 10_000), Err(PoseError::Extrapolation { .. })));
        assert!(matches!(tf.lookup("world", "cam", 1_500, 100), Err(PoseError::Gap { .. })));
        assert!(matches!(tf.lookup("world", "lens", 1_500, 100), Err(PoseError::UnknownFrame { .. })));
        tf.add(&ft("elsewhere", "thing", &b0, 0), true).unwrap();
        assert!(matches!(tf.world(None), Err(PoseError::SeveralRoots { .. })));
        assert!(tf.add(&ft("other", "cam", &b0, 0), true).is_err(), "two parents");
    }
}
