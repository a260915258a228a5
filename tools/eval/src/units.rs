//! The tables an evaluation goes through: the scenes its [`Selection`]
//! picks, each with its table file and the fold it is evaluated in.

use crate::data::{self, DataError, FoldEntry, Folds};
use crate::error::EvalError;
use crate::options::{EvalOptions, Role, Selection};
use crate::roles::{EvalSet, Skipped};
use std::path::{Path, PathBuf};

/// One table to evaluate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Unit {
    pub(crate) fold: Option<u32>,
    pub(crate) scene: String,
    pub(crate) table: PathBuf,
}

/// Why a scene has no table: none of its frames could enter one, or the
/// file is missing.
fn no_table_reason(ds: &Path, table: &Path, table_frames: u64) -> String {
    match table_frames {
        0 => "no frame with registered depth, a pose and a calibration".to_owned(),
        1 => "one frame with registered depth, a pose and a calibration: a table needs two".to_owned(),
        _ => format!("no match table {}", table.strip_prefix(ds).unwrap_or(table).display()),
    }
}

/// The tables of a set of scenes by role (not the fold set), and the
/// scenes of the set without one.
fn set_units(ds: &Path, set: EvalSet) -> Result<(Vec<Unit>, Vec<Skipped>), EvalError> {
    let manifest = donkit_format::read::Dataset::open(ds).and_then(|d| d.manifest()).map_err(DataError::from)?;
    let mut scenes: Vec<_> = manifest.scenes.iter().filter(|s| set.has(s.role)).collect();
    scenes.sort_unstable_by(|a, b| a.id.as_bytes().cmp(b.id.as_bytes()));
    let (mut list, mut skipped) = (Vec::new(), Vec::new());
    for sc in scenes {
        let table = data::table_path(ds, None, "", &sc.id);
        if table.is_file() {
            list.push(Unit { fold: None, scene: sc.id.clone(), table });
        } else {
            skipped.push(Skipped { scene: sc.id.clone(), reason: no_table_reason(ds, &table, sc.table_frames) });
        }
    }
    if list.is_empty() {
        let roles: Vec<String> = manifest.scenes.iter().map(|s| format!("{} ({})", s.id, s.role.as_str())).collect();
        return Err(EvalError::Selection {
            reason: format!(
                "the set `{}` has no scene with a match table in {} (scenes: {}{})",
                set.name(),
                ds.display(),
                roles.join(", "),
                if skipped.is_empty() {
                    String::new()
                } else {
                    format!("; {} of the set without a table", skipped.len())
                }
            ),
        });
    }
    Ok((list, skipped))
}

/// The tables to evaluate, the fold role they were taken from, and the scenes of a set without a table.
pub(crate) struct Units {
    pub(crate) list: Vec<Unit>,
    pub(crate) role: Option<Role>,
    pub(crate) skipped: Vec<Skipped>,
}

pub(crate) fn units(opts: &EvalOptions) -> Result<Units, EvalError> {
    if let Selection::Set(set) = opts.selection {
        if set != EvalSet::Folds {
            let (list, skipped) = set_units(&opts.dataset, set)?;
            return Ok(Units { list, role: None, skipped });
        }
    }
    let ds = &opts.dataset;
    let folds = data::read_folds(ds)?;
    let by_scene = |s: &str| Unit { fold: None, scene: s.to_owned(), table: data::table_path(ds, None, "", s) };
    // A fold's scene whose table folds.json does not list and that has no
    // file (too few usable frames) is skipped, with the manifest's reason;
    // a listed table that is missing is an error when it is read.
    let mut skipped = Vec::new();
    let mut from_folds = |folds: &Folds, role: Role, only: Option<&Vec<u32>>| -> Result<Vec<Unit>, EvalError> {
        if let Some(only) = only {
            if let Some(f) = only.iter().find(|f| !folds.folds.iter().any(|e| e.fold == **f)) {
                return Err(EvalError::Selection { reason: format!("folds.json has no fold {f} (k = {})", folds.k) });
            }
        }
        let mut manifest = None;
        let mut out = Vec::new();
        for e in folds.folds.iter().filter(|e| only.is_none_or(|o| o.contains(&e.fold))) {
            let scenes = match role {
                Role::Test => &e.test,
                Role::Val => &e.val,
            };
            for s in scenes {
                let table = data::table_path(ds, Some::<&FoldEntry>(e), role.key(), s);
                let listed = e.matches.role(role.key()).is_some_and(|l| l.iter().any(|p| ds.join(p) == table));
                if !listed && !table.is_file() {
                    if manifest.is_none() {
                        let m = donkit_format::read::Dataset::open(ds).and_then(|d| d.manifest());
                        manifest = Some(m.map_err(DataError::from)?);
                    }
                    let scene = manifest.as_ref().and_then(|m| m.scenes.iter().find(|x| x.id == *s));
                    if let Some(frames) = scene.map(|x| x.table_frames).filter(|f| *f < 2) {
                        skipped.push(Skipped { scene: s.clone(), reason: no_table_reason(ds, &table, frames) });
                        continue;
                    }
                }
                out.push(Unit { fold: Some(e.fold), scene: s.clone(), table });
            }
        }
        Ok(out)
    };
    let (list, role) = match (&opts.selection, &folds) {
        (Selection::Folds { role, only }, Some(f)) => (from_folds(f, *role, only.as_ref())?, Some(*role)),
        (Selection::Folds { .. } | Selection::Set(_), None) => {
            return Err(EvalError::Selection {
                reason: format!("{} has no folds.json (run preprocess with --folds, or name scenes)", ds.display()),
            })
        }
        // The fold set is every fold's test scenes, as the default.
        (Selection::Auto | Selection::Set(_), Some(f)) => (from_folds(f, Role::Test, None)?, Some(Role::Test)),
        (Selection::Scenes(s), _) => (s.iter().map(|s| by_scene(s)).collect(), None),
        (Selection::Auto, None) => {
            let dir = ds.join("matches");
            let rd = std::fs::read_dir(&dir).map_err(|cause| DataError::Io { path: dir.clone(), cause })?;
            let mut names: Vec<String> = rd
                .filter_map(Result::ok)
                .filter_map(|e| e.file_name().to_str().and_then(|n| n.strip_suffix(".npz")).map(str::to_owned))
                .collect();
            names.sort_unstable_by(|a, b| a.as_bytes().cmp(b.as_bytes()));
            (names.iter().map(|s| by_scene(s)).collect(), None)
        }
    };
    if list.is_empty() {
        return Err(EvalError::Selection {
            reason: format!(
                "no match tables selected in {}{}",
                ds.display(),
                if skipped.is_empty() { String::new() } else { format!(" ({} scenes without a table)", skipped.len()) }
            ),
        });
    }
    Ok(Units { list, role, skipped })
}
