//! The evaluation sets themselves: [`EvalSet`], a group of scenes by their
//! `role` in the manifest, with its name, and the scenes of a set that have
//! no table ([`Skipped`]). What the options, the units and the report name;
//! the comparison of sources per set is [`crate::sets`], which re-exports
//! these.

use donkit_schemas::meta::{InvarianceAxis, SceneRole};

/// One evaluation set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvalSet {
    /// The test scenes of every fold of `folds.json`.
    Folds,
    /// Scenes of role `novel` (objects never trained on).
    Novel,
    /// Scenes of role `holdout`.
    Holdout,
    /// Scenes of role `invariance:<axis>`, every axis when `None`.
    Invariance(Option<InvarianceAxis>),
}

/// A set name that is not one of the sets.
#[derive(Debug, thiserror::Error)]
#[error("unknown evaluation set `{given}`: the sets are folds, novel, holdout, invariance, invariance:twist, invariance:zoom, invariance:tilt and all")]
pub struct UnknownSet {
    /// What was given.
    pub given: String,
}

impl EvalSet {
    /// Parse a set name; `all` gives every set, invariance split by axis.
    pub fn parse_list(s: &str) -> Result<Vec<Self>, UnknownSet> {
        Ok(match s {
            "folds" => vec![Self::Folds],
            "novel" => vec![Self::Novel],
            "holdout" => vec![Self::Holdout],
            "invariance" => vec![Self::Invariance(None)],
            "invariance:twist" | "invariance:zoom" | "invariance:tilt" => match SceneRole::parse(s) {
                Some(SceneRole::Invariance(a)) => vec![Self::Invariance(Some(a))],
                _ => unreachable!("the three invariance roles parse"),
            },
            "all" => {
                let mut v = vec![Self::Folds, Self::Novel, Self::Holdout];
                v.extend(
                    [InvarianceAxis::Twist, InvarianceAxis::Zoom, InvarianceAxis::Tilt]
                        .map(|a| Self::Invariance(Some(a))),
                );
                v
            }
            _ => return Err(UnknownSet { given: s.to_owned() }),
        })
    }

    /// The set's name (what [`EvalSet::parse_list`] reads).
    #[must_use]
    pub fn name(self) -> String {
        match self {
            Self::Folds => "folds".into(),
            Self::Novel => "novel".into(),
            Self::Holdout => "holdout".into(),
            Self::Invariance(None) => "invariance".into(),
            Self::Invariance(Some(a)) => SceneRole::Invariance(a).as_str().into(),
        }
    }

    /// Whether a scene of `role` belongs to this set.
    #[must_use]
    pub fn has(self, role: SceneRole) -> bool {
        match (self, role) {
            (Self::Folds, SceneRole::Fold) | (Self::Novel, SceneRole::Novel) | (Self::Holdout, SceneRole::Holdout) => {
                true
            }
            (Self::Invariance(want), SceneRole::Invariance(a)) => want.is_none_or(|w| w == a),
            _ => false,
        }
    }
}

/// A scene of a set that has no table to evaluate.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Skipped {
    /// Scene id.
    pub scene: String,
    /// Why it has no table.
    pub reason: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_names_round_trip_and_all_splits_invariance() {
        for n in ["folds", "novel", "holdout", "invariance", "invariance:twist", "invariance:zoom", "invariance:tilt"] {
            let v = EvalSet::parse_list(n).unwrap();
            assert_eq!(v.len(), 1);
            assert_eq!(v[0].name(), n);
        }
        let all: Vec<String> = EvalSet::parse_list("all").unwrap().into_iter().map(EvalSet::name).collect();
        assert_eq!(all, ["folds", "novel", "holdout", "invariance:twist", "invariance:zoom", "invariance:tilt"]);
        let e = EvalSet::parse_list("test").unwrap_err().to_string();
        assert!(e.contains("`test`") && e.contains("novel"), "{e}");
    }

    #[test]
    fn sets_select_roles() {
        use SceneRole as R;
        assert!(EvalSet::Folds.has(R::Fold) && !EvalSet::Folds.has(R::Novel));
        assert!(EvalSet::Novel.has(R::Novel) && !EvalSet::Novel.has(R::Holdout));
        assert!(EvalSet::Holdout.has(R::Holdout) && !EvalSet::Holdout.has(R::Fold));
        let tw = R::Invariance(InvarianceAxis::Twist);
        assert!(EvalSet::Invariance(None).has(tw) && EvalSet::Invariance(Some(InvarianceAxis::Twist)).has(tw));
        assert!(!EvalSet::Invariance(Some(InvarianceAxis::Zoom)).has(tw) && !EvalSet::Invariance(None).has(R::Fold));
    }
}
