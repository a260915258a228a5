//! One shard: read once, one member at a time, hashed while parsed.

use super::frames::FrameRow;
use super::hashing::{compare_hash, HashingReader};
use super::problems::Problems;
use super::sample::{
    check_rgb, finish_sample, image_dims, parse_json_member, parse_npy_member, SampleAcc, SampleRules, ShardOutcome,
};
use donkit_format::layout::member;
use donkit_format::manifest::OutputFile;
use donkit_format::tar::{split_member, TarReader};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Read one shard: hash it while parsing, check every sample.
pub fn check_shard(
    root: &Path,
    entry: Option<&OutputFile>,
    rel: &str,
    expected: &[&FrameRow],
    rules: &SampleRules<'_>,
) -> ShardOutcome {
    let mut out = ShardOutcome::default();
    let mut pr = Problems(Vec::new());
    let f = match std::fs::File::open(root.join(rel)) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            pr.add(rel, "", "missing");
            out.problems = pr.0;
            return out;
        }
        Err(e) => {
            pr.add(rel, "", format!("cannot open: {e}"));
            out.problems = pr.0;
            return out;
        }
    };
    out.read = true;
    let rows: BTreeMap<&str, &FrameRow> = expected.iter().map(|r| (r.key.as_str(), *r)).collect();
    let len = f.metadata().map_or(u64::MAX, |m| m.len());
    let mut reader = TarReader::with_len(HashingReader::new(std::io::BufReader::with_capacity(1 << 20, f)), len);
    let mut keys: Vec<String> = Vec::new();
    let mut acc: Option<SampleAcc> = None;
    let mut finished: BTreeSet<String> = BTreeSet::new();
    for m in &mut reader {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                pr.add(rel, "", e.to_string());
                break;
            }
        };
        let Some((key, suffix)) = split_member(&m.name) else {
            pr.add(rel, &m.name, "member name has no `.` (not `key.suffix`)");
            continue;
        };
        if acc.as_ref().is_none_or(|a| a.key != key) {
            if let Some(a) = acc.take() {
                finish_sample(rel, &a, &rows, rules, &mut out, &mut pr);
                finished.insert(a.key);
            }
            if finished.contains(key) {
                pr.add(rel, key, "members of the sample are not contiguous");
            }
            keys.push(key.to_owned());
            acc = Some(SampleAcc { key: key.to_owned(), ..SampleAcc::default() });
        }
        let Some(a) = acc.as_mut() else { continue };
        let item = m.name.as_str();
        a.suffixes.push(suffix.to_owned());
        match suffix {
            member::RGB_PNG | member::RGB_JPG => {
                a.rgb_dims = check_rgb(rel, item, &m.data, rows.get(key).map(|r| r.hash.as_str()), &mut pr);
            }
            member::DEPTH => a.depth = parse_npy_member(rel, item, &m.data, &mut pr).map(|x| (x.dtype, x.shape)),
            member::META => a.meta = parse_json_member(rel, item, &m.data, &mut pr),
            member::CORR => a.corr = parse_npy_member(rel, item, &m.data, &mut pr),
            member::VFO => a.vfo = parse_npy_member(rel, item, &m.data, &mut pr),
            member::AUG => a.aug = parse_json_member(rel, item, &m.data, &mut pr),
            s if s.starts_with('v') && s.ends_with(".png") => match image_dims(&m.data) {
                Ok(d) => {
                    a.views.insert(s.to_owned(), d);
                }
                Err(e) => pr.add(rel, item, format!("not a readable image: {e}")),
            },
            _ => {} // Readers ignore members they do not know.
        }
    }
    if let Some(a) = acc.take() {
        finish_sample(rel, &a, &rows, rules, &mut out, &mut pr);
    }
    let want: Vec<&str> = expected.iter().map(|r| r.key.as_str()).collect();
    if keys.iter().map(String::as_str).collect::<Vec<_>>() != want {
        let have: BTreeSet<&str> = keys.iter().map(String::as_str).collect();
        let missing: Vec<&&str> = want.iter().filter(|k| !have.contains(**k)).collect();
        let extra: Vec<&str> = keys.iter().map(String::as_str).filter(|k| !want.contains(k)).collect();
        pr.add(
            rel,
            "",
            format!(
                "samples differ from the frame table: {} read, {} expected; missing {missing:?}, unexpected {extra:?}",
                keys.len(),
                want.len()
            ),
        );
    }
    match reader.into_inner().finish() {
        Ok((size, hash)) => {
            out.bytes = size;
            if let Some(o) = entry {
                compare_hash(rel, size, &hash, o, &mut pr);
            }
        }
        Err(e) => pr.add(rel, "", format!("read error: {e}")),
    }
    out.problems = pr.0;
    out
}
