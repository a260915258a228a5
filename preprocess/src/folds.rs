//! k-fold splits over scenes (geometry.md): the scenes with role `fold`,
//! sorted bytewise; scene i goes to group i mod K; fold f tests on group f,
//! validates on group (f+1) mod K and trains on the rest. S < K or K < 3 is
//! an error that says so.

use serde::Serialize;

/// One fold.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Fold {
    /// Fold number.
    pub fold: u32,
    /// Training scenes.
    pub train: Vec<String>,
    /// Validation scenes.
    pub val: Vec<String>,
    /// Test scenes.
    pub test: Vec<String>,
}

/// Why folds cannot be made.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FoldError {
    /// Fewer than three folds.
    #[error("--folds {k}: need at least 3 folds (a test, a validation and a training group)")]
    TooFewFolds {
        /// K.
        k: u32,
    },
    /// Fewer scenes than folds.
    #[error("--folds {k}: only {scenes} scene(s) with role `fold` ({ids:?}); need at least {k}")]
    TooFewScenes {
        /// K.
        k: u32,
        /// S.
        scenes: usize,
        /// The scene ids.
        ids: Vec<String>,
    },
}

/// The folds of `scene_ids` (the scenes with role `fold`, any order).
pub fn make_folds(scene_ids: &[String], k: u32) -> Result<Vec<Fold>, FoldError> {
    if k < 3 {
        return Err(FoldError::TooFewFolds { k });
    }
    let mut ids = scene_ids.to_vec();
    ids.sort_unstable_by(|a, b| a.as_bytes().cmp(b.as_bytes()));
    ids.dedup();
    if ids.len() < k as usize {
        return Err(FoldError::TooFewScenes { k, scenes: ids.len(), ids });
    }
    let group = |g: u32| -> Vec<String> {
        ids.iter().enumerate().filter(|(i, _)| *i % k as usize == g as usize).map(|(_, s)| s.clone()).collect()
    };
    Ok((0..k)
        .map(|f| {
            let v = (f + 1) % k;
            let train = (0..k).filter(|&g| g != f && g != v).flat_map(group).collect::<Vec<_>>();
            let mut train = train;
            train.sort_unstable_by(|a, b| a.as_bytes().cmp(b.as_bytes()));
            Fold { fold: f, train, val: group(v), test: group(f) }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ids(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("s{i}")).collect()
    }

    #[test]
    fn eight_scenes_eight_folds() {
        let f = make_folds(&ids(8), 8).unwrap();
        assert_eq!(f.len(), 8);
        assert_eq!(f[0].test, ["s0"]);
        assert_eq!(f[0].val, ["s1"]);
        assert_eq!(f[0].train, ["s2", "s3", "s4", "s5", "s6", "s7"]);
        assert_eq!(f[7].test, ["s7"]);
        assert_eq!(f[7].val, ["s0"]);
        // Every scene is tested exactly once and never in two roles of a fold.
        let mut tested: Vec<&String> = f.iter().flat_map(|x| &x.test).collect();
        tested.sort();
        assert_eq!(tested.len(), 8);
        for x in &f {
            assert!(x.test.iter().all(|s| !x.val.contains(s) && !x.train.contains(s)));
            assert_eq!(x.train.len() + x.val.len() + x.test.len(), 8);
        }
    }

    #[test]
    fn more_scenes_than_folds_are_grouped_and_order_is_bytewise() {
        let mut v = ids(10);
        v.reverse();
        let f = make_folds(&v, 4).unwrap();
        // Bytewise: s0, s1, s2, ..., s9 → groups by index mod 4.
        assert_eq!(f[0].test, ["s0", "s4", "s8"]);
        assert_eq!(f[0].val, ["s1", "s5", "s9"]);
        assert_eq!(f[3].val, ["s0", "s4", "s8"]);
        let f = make_folds(&["b".into(), "B".into(), "a".into()], 3).unwrap();
        assert_eq!(f[0].test, ["B"], "uppercase sorts first bytewise");
    }

    #[test]
    fn errors_say_why() {
        assert_eq!(make_folds(&ids(8), 2).unwrap_err(), FoldError::TooFewFolds { k: 2 });
        let e = make_folds(&ids(5), 8).unwrap_err();
        assert!(e.to_string().contains("only 5 scene(s)") && e.to_string().contains("need at least 8"), "{e}");
    }
}
