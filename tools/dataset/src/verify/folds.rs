//! `folds.json`: every fold scene tested once, roles disjoint, the files
//! of each role exactly those of its scenes.

use super::problems::{Checked, Problems};
use donkit_format::folds::{FoldsDoc, RoleFiles};
use donkit_format::manifest::{Manifest, SceneEntry};
use donkit_schemas::meta::SceneRole;
use std::collections::{BTreeMap, BTreeSet};

fn role_list<'a>(f: &'a RoleFiles, role: &str) -> &'a [String] {
    f.role(role).unwrap_or_default()
}

/// Check `folds.json` against the manifest (`listed`: every output path).
pub fn check_folds(bytes: &[u8], m: &Manifest, listed: &BTreeSet<&str>, pr: &mut Problems, c: &mut Checked) {
    let file = donkit_format::layout::FOLDS;
    let doc = match FoldsDoc::from_json(bytes) {
        Ok(d) => d,
        Err(e) => {
            pr.add(file, "", format!("not a folds file: {e}"));
            return;
        }
    };
    if Some(doc.k) != m.settings.folds {
        pr.add(file, "k", format!("is {}, the settings say {:?}", doc.k, m.settings.folds));
    }
    if doc.folds.len() != doc.k as usize {
        pr.add(file, "folds", format!("{} folds, k is {}", doc.folds.len(), doc.k));
    }
    let fold_scenes: BTreeSet<&str> =
        m.scenes.iter().filter(|s| s.role == SceneRole::Fold).map(|s| s.id.as_str()).collect();
    let by_id: BTreeMap<&str, &SceneEntry> = m.scenes.iter().map(|s| (s.id.as_str(), s)).collect();
    let mut tested: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for (fi, f) in doc.folds.iter().enumerate() {
        c.folds += 1;
        let item = format!("fold {}", f.fold);
        if f.fold as usize != fi {
            pr.add(file, &item, format!("fold number {} at position {fi}", f.fold));
        }
        let mut roles: BTreeMap<&str, &Vec<String>> = BTreeMap::new();
        roles.insert("train", &f.train);
        roles.insert("val", &f.val);
        roles.insert("test", &f.test);
        let mut role_of: BTreeMap<&str, &str> = BTreeMap::new();
        for (role, ids) in &roles {
            for id in *ids {
                if let Some(prev) = role_of.insert(id.as_str(), role) {
                    if prev == *role {
                        pr.add(file, &item, format!("scene `{id}` listed twice in `{role}`"));
                    } else {
                        pr.add(file, &item, format!("scene `{id}` in two roles: `{prev}` and `{role}`"));
                    }
                }
                match by_id.get(id.as_str()) {
                    None => pr.add(file, &item, format!("`{role}` names scene `{id}`, which is not in the manifest")),
                    Some(s) if s.role != SceneRole::Fold => pr.add(
                        file,
                        &item,
                        format!(
                            "`{role}` names scene `{id}` whose role is `{}` (only role `fold` scenes are split)",
                            s.role.as_str()
                        ),
                    ),
                    Some(_) => {}
                }
                if *role == "test" {
                    tested.entry(id.clone()).or_default().push(fi as u64);
                }
            }
        }
        for id in &fold_scenes {
            if !role_of.contains_key(id) {
                pr.add(file, &item, format!("scene `{id}` (role `fold`) is in no role of this fold"));
            }
        }
        for (role, ids) in &roles {
            if ids.is_empty() {
                pr.add(file, &item, format!("`{role}` is empty"));
            }
        }
        // Shards per role: exactly the shards of the role's scenes, all in the manifest.
        for (role, ids) in &roles {
            let want: BTreeSet<&str> = ids
                .iter()
                .filter_map(|id| by_id.get(id.as_str()))
                .flat_map(|s| s.shards.iter().map(String::as_str))
                .collect();
            let have = role_list(&f.shards, role);
            for s in have {
                if !listed.contains(s.as_str()) {
                    pr.add(file, &item, format!("shards.{role} lists `{s}`, which is not in the manifest"));
                } else if !want.contains(s.as_str()) {
                    pr.add(file, &item, format!("shards.{role} lists `{s}`, which is not a shard of a {role} scene"));
                }
            }
            let have: BTreeSet<&str> = have.iter().map(String::as_str).collect();
            for s in want.difference(&have) {
                pr.add(file, &item, format!("shards.{role} lacks `{s}`"));
            }
            for (kind, files) in
                [("matches", &f.matches), ("geometric", &f.geometric), ("geometric_aug", &f.geometric_aug)]
            {
                for t in role_list(files, role) {
                    let scene = t.rsplit('/').next().and_then(|n| n.strip_suffix(".npz"));
                    if !listed.contains(t.as_str()) {
                        pr.add(file, &item, format!("{kind}.{role} lists `{t}`, which is not in the manifest"));
                    } else if !t.starts_with(&format!("{kind}/")) || scene.is_none_or(|s| !ids.iter().any(|i| i == s)) {
                        pr.add(
                            file,
                            &item,
                            format!("{kind}.{role} lists `{t}`, which is not a table of a {role} scene"),
                        );
                    }
                }
            }
        }
    }
    for id in &fold_scenes {
        match tested.get(*id).map(Vec::len) {
            Some(1) => {}
            None => pr.add(file, "", format!("scene `{id}` is the test scene of no fold")),
            Some(_) => {
                pr.add(file, "", format!("scene `{id}` is tested in folds {:?} (exactly once expected)", tested[*id]));
            }
        }
    }
}
