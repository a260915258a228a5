//! What a previous run lets this one reuse: its manifest (of this format
//! version), the outputs that still verify, and which units and scenes
//! were written afresh.

use super::draft::Draft;
use donkit_format::layout;
use donkit_format::manifest::{Manifest, OutputFile, UnitRecord};
use std::collections::HashSet;
use std::path::Path;

/// Do the files still have the sizes and hashes the manifest lists?
pub fn verify_outputs(out: &Path, files: &[OutputFile]) -> bool {
    files.iter().all(|f| {
        let p = out.join(&f.path);
        std::fs::metadata(&p).is_ok_and(|m| m.len() == f.size)
            && donkit_format::read::hash_file(&p).is_ok_and(|(_, h)| h == f.blake3)
    })
}

/// The previous run's manifest, if there is one of this format version
/// (anything else is not reused).
pub fn read_manifest(out: &Path) -> Option<Manifest> {
    let b = std::fs::read(out.join(layout::MANIFEST)).ok()?;
    Manifest::from_json(&b).ok()
}

/// Per scene: were all its units reused?
pub fn reused_scenes(draft: &Draft, done: &[(usize, UnitRecord)], fresh: &HashSet<(usize, String)>) -> Vec<bool> {
    (0..draft.scenes.len())
        .map(|si| done.iter().filter(|(s, _)| *s == si).all(|(s, r)| !fresh.contains(&(*s, r.unit.clone()))))
        .collect()
}

/// Units that were written by this run (not reused).
pub fn fresh_units(
    previous: Option<&Manifest>,
    draft: &Draft,
    done: &[(usize, UnitRecord)],
) -> HashSet<(usize, String)> {
    done.iter()
        .filter(|(si, r)| {
            let header = &draft.scenes[*si];
            !previous
                .and_then(|m| m.scenes.iter().find(|e| e.id == header.id && e.fingerprint == header.fingerprint))
                .is_some_and(|e| e.units.iter().any(|x| x == r))
        })
        .map(|(si, r)| (*si, r.unit.clone()))
        .collect()
}
