//! A fuzz harness for every decoder of a file that may be damaged, on the
//! stable toolchain: seeded mutations (truncations, bit flips, zeroed runs,
//! lying length fields, spliced copies) of real files — a simulated
//! recording, and the dataset `preprocess shard` makes of it — through
//! `.npy`, `.npz`, the two tables, tar (streamed and seeking), every JSON
//! document of the format, MCAP (`preprocess`'s reader), ROS 2 CDR, ROS 1
//! bags (`preprocess::bag1`, lz4 and uncompressed; the seeds are written by
//! `rosbags`) and ROS 1 messages.
//!
//! Every case must return (an error or a value consistent with its input),
//! never panic, never allocate from an unchecked header field (what a decoder
//! returns is bounded by its input), never hang (a watchdog aborts a case
//! that runs 60 s).
//!
//! In CI each decoder gets a bounded number of cases. By hand, for as long
//! as you like per decoder family (npy, npz, tar, json, mcap, cdr; the
//! family's time is shared among its decoders; also bag1, ros1):
//! `DONKIT_FUZZ_SECS=600
//! DONKIT_FUZZ_ONLY=npy,npz cargo test -p donkit-tests --test fuzz --
//! --nocapture` (the figures of a run are printed per decoder).

use donkit_format::folds::FoldsDoc;
use donkit_format::frames::FramesTable;
use donkit_format::index::ShardIndex;
use donkit_format::manifest::Manifest;
use donkit_format::npy::{parse_npy, parse_npz};
use donkit_format::sample::{aug_from_json, SampleMeta};
use donkit_format::tables::{GeometricTable, MatchTable};
use donkit_format::tar::{find_member, TarReader};
use donkit_preprocess::bag1::BagFile;
use donkit_preprocess::mcapread::McapFile;
use donkit_preprocess::recording::Recording;
use donkit_tests::damage::{guarded, quiet_panics_in_cases, Gen, Watchdog};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

/// One mutation of `b` (never empty unless truncated to nothing).
fn mutate(g: &mut Gen, seed: &[u8]) -> Vec<u8> {
    let mut b = seed.to_vec();
    if b.is_empty() {
        return b;
    }
    match g.below(6) {
        0 => b.truncate(g.below(b.len())),
        1 => {
            for _ in 0..=g.below(8) {
                let i = g.below(b.len());
                b[i] ^= 1 << g.below(8);
            }
        }
        2 => {
            let i = g.below(b.len());
            let n = (1 + g.below(64)).min(b.len() - i);
            b[i..i + n].fill(0);
        }
        3 => {
            // A length or offset field that lies: 2, 4 or 8 bytes anywhere.
            let w = [2, 4, 8][g.below(3)];
            if b.len() > w {
                let i = g.below(b.len() - w);
                let v: u64 = [u64::MAX, u64::MAX / 2, 1 << 31, 1 << 20, 0, g.next_u64()][g.below(6)];
                b[i..i + w].copy_from_slice(&v.to_le_bytes()[..w]);
            }
        }
        4 => {
            // Octal and decimal digits that lie (tar sizes, JSON numbers, npy shapes).
            let i = g.below(b.len());
            let n = (1 + g.below(12)).min(b.len() - i);
            for x in &mut b[i..i + n] {
                if x.is_ascii_digit() {
                    *x = b'7';
                }
            }
        }
        _ => {
            // A spliced copy of another part of the file.
            let (i, j) = (g.below(b.len()), g.below(b.len()));
            let n = (1 + g.below(512)).min(b.len() - i.max(j));
            let part = b[j..j + n].to_vec();
            b[i..i + n].copy_from_slice(&part);
        }
    }
    b
}

/// The real files the mutations start from.
struct Seeds {
    dir: tempfile::TempDir,
    files: BTreeMap<&'static str, Vec<u8>>,
}

fn seeds() -> Seeds {
    let dir = tempfile::tempdir().unwrap();
    let (rec, out) = donkit_tests::small_dataset(dir.path());
    let read = |rel: &str| std::fs::read(out.join(rel)).unwrap();
    let shard = read("shards/seq-a-000000.tar");
    let member = |suffix: &str| {
        let mut c = std::io::Cursor::new(&shard);
        find_member(&mut c, shard.len() as u64, &format!("seq-a-000000.{suffix}")).unwrap().unwrap()
    };
    let mut files: BTreeMap<&'static str, Vec<u8>> = BTreeMap::new();
    files.insert("mcap", std::fs::read(rec.join("seq-a.mcap")).unwrap());
    // ROS 2 CDR of the recording's own messages, as rmw_zenoh or rosbag2 carry them.
    let mut f = McapFile::open(&rec.join("seq-a.mcap")).unwrap();
    f.for_each_message(|ch, m| {
        use donkit_schemas::msg::{decode, MessageKind as K};
        use donkit_schemas::ros2;
        let (key, cdr) = match K::from_schema_name(&ch.schema) {
            Some(K::RawImage) => ("cdr image", ros2::encode_image(&decode(K::RawImage, &m.data).unwrap())),
            Some(K::CameraCalibration) => {
                ("cdr camera info", ros2::encode_camera_info(&decode(K::CameraCalibration, &m.data).unwrap()))
            }
            Some(K::FrameTransforms) => ("cdr tf", ros2::encode_tf(&decode(K::FrameTransforms, &m.data).unwrap())),
            _ => return Ok(()),
        };
        files.entry(key).or_insert(cdr);
        Ok(())
    })
    .unwrap();
    files.insert("depth.npy", member("depth.npy"));
    files.insert("corr.npy", member("corr.npy"));
    // Bare extrinsics and option values, as librealsense writes them (and
    // rosbags-convert re-serializes them): translation, then x, y, z, w.
    let transform: Vec<u8> =
        [0.0147_f64, 0.0001, 0.0003, 0.0, 0.0, 0.0087, 0.99996].iter().flat_map(|v| v.to_le_bytes()).collect();
    files.insert("cdr transform", [&[0u8, 1, 0, 0][..], &transform].concat());
    files.insert("cdr float32", [&[0u8, 1, 0, 0][..], &0.001_f32.to_le_bytes()].concat());
    files.insert("ros1 float32", 0.001_f32.to_le_bytes().to_vec());
    files.insert("vfo.npy", member("vfo.npy"));
    files.insert("meta.json", member("meta.json"));
    files.insert("aug.json", member("aug.json"));
    files.insert("shard", shard);
    files.insert("matches", read("matches/seq-a.npz"));
    files.insert("geometric", read("geometric/seq-a.npz"));
    files.insert("numpy_savez", include_bytes!("fixtures/numpy_savez.npz").to_vec());
    files.insert("manifest", read("manifest.json"));
    files.insert("frames", read("frames/seq-a.json"));
    files.insert("index", read("shards/index.json"));
    files.insert("folds", read("folds.json"));
    // ROS 1 bags in librealsense's layout, written by rosbags, and their messages.
    let bags = dir.path().join("bags");
    let made = donkit_tests::run_python("make_ros1_bags.py", &[&bags, Path::new("3")]);
    for (key, c) in [("bag1 lz4", "lz4"), ("bag1", "none")] {
        files.insert(key, std::fs::read(made[c]["path"].as_str().unwrap()).unwrap());
    }
    let mut f = BagFile::open(Path::new(made["none"]["path"].as_str().unwrap())).unwrap();
    f.for_each_message(|ch, m| {
        let key = match ch.schema.as_str() {
            "sensor_msgs/Image" => "ros1 image",
            "sensor_msgs/CameraInfo" => "ros1 camera info",
            "geometry_msgs/Transform" => "ros1 transform",
            _ => return Ok(()),
        };
        files.entry(key).or_insert_with(|| m.data.to_vec());
        Ok(())
    })
    .unwrap();
    Seeds { dir, files }
}

/// A decoder: takes bytes, returns whether it accepted them; asserts that
/// what it returns is bounded by its input.
type Decoder<'a> = Box<dyn Fn(&[u8]) -> bool + 'a>;

fn decoders(scratch: &Path) -> Vec<(&'static str, &'static str, Decoder<'_>)> {
    let bounded = |n: usize, b: &[u8]| assert!(n <= b.len(), "decoded {n} bytes from {}", b.len());
    vec![
        (
            "npy",
            "depth.npy",
            Box::new(move |b: &[u8]| parse_npy(b).inspect(|a| bounded(a.data.len(), b)).is_ok()) as Decoder<'_>,
        ),
        ("npy", "corr.npy", Box::new(move |b: &[u8]| parse_npy(b).inspect(|a| bounded(a.data.len(), b)).is_ok())),
        ("npy", "vfo.npy", Box::new(move |b: &[u8]| parse_npy(b).inspect(|a| bounded(a.data.len(), b)).is_ok())),
        (
            "npz",
            "numpy_savez",
            Box::new(move |b: &[u8]| {
                parse_npz(b).inspect(|m| bounded(m.iter().map(|(_, a)| a.data.len()).sum(), b)).is_ok()
            }),
        ),
        (
            "match table",
            "matches",
            Box::new(move |b: &[u8]| MatchTable::from_npz(b).inspect(|t| bounded(t.valid.len(), b)).is_ok()),
        ),
        (
            "geometric table",
            "geometric",
            Box::new(move |b: &[u8]| GeometricTable::from_npz(b).inspect(|t| bounded(t.uv_a.len(), b)).is_ok()),
        ),
        (
            "tar (streamed)",
            "shard",
            Box::new(move |b: &[u8]| {
                let r: Result<Vec<_>, _> = TarReader::new(b).collect();
                r.inspect(|m| bounded(m.iter().map(|x| x.data.len()).sum(), b)).is_ok()
            }),
        ),
        (
            "tar (bounded)",
            "shard",
            Box::new(move |b: &[u8]| {
                let r: Result<Vec<_>, _> = TarReader::with_len(b, b.len() as u64).collect();
                r.is_ok()
            }),
        ),
        (
            "tar (seeking)",
            "shard",
            Box::new(move |b: &[u8]| {
                let mut c = std::io::Cursor::new(b);
                find_member(&mut c, b.len() as u64, "seq-a-000001.aug.json")
                    .inspect(|m| bounded(m.as_ref().map_or(0, Vec::len), b))
                    .is_ok()
            }),
        ),
        ("manifest.json", "manifest", Box::new(|b: &[u8]| Manifest::from_json(b).is_ok())),
        ("frames/<scene>.json", "frames", Box::new(|b: &[u8]| FramesTable::from_json(b).is_ok())),
        ("shards/index.json", "index", Box::new(|b: &[u8]| ShardIndex::from_json(b).is_ok())),
        ("folds.json", "folds", Box::new(|b: &[u8]| FoldsDoc::from_json(b).is_ok())),
        ("meta.json", "meta.json", Box::new(|b: &[u8]| SampleMeta::from_json(b).is_ok())),
        ("aug.json", "aug.json", Box::new(|b: &[u8]| aug_from_json(b).is_ok())),
        (
            "cdr image",
            "cdr image",
            Box::new(move |b: &[u8]| {
                donkit_schemas::ros2::decode_image(b).inspect(|m| bounded(m.data.len(), b)).is_ok()
            }),
        ),
        (
            "cdr camera info",
            "cdr camera info",
            Box::new(|b: &[u8]| donkit_schemas::ros2::decode_camera_info(b).is_ok()),
        ),
        (
            "cdr tf",
            "cdr tf",
            Box::new(move |b: &[u8]| {
                donkit_schemas::ros2::decode_tf(b).inspect(|m| bounded(m.transforms.len(), b)).is_ok()
            }),
        ),
        ("mcap", "mcap", Box::new(move |b: &[u8]| read_recording(scratch, b, "mcap"))),
        ("bag1", "bag1", Box::new(move |b: &[u8]| read_recording(scratch, b, "bag"))),
        ("bag1", "bag1 lz4", Box::new(move |b: &[u8]| read_recording(scratch, b, "bag"))),
        (
            "ros1 image",
            "ros1 image",
            Box::new(move |b: &[u8]| {
                donkit_schemas::ros1::decode_image(b).inspect(|m| bounded(m.data.len(), b)).is_ok()
            }),
        ),
        (
            "ros1 camera info",
            "ros1 camera info",
            Box::new(|b: &[u8]| donkit_schemas::ros1::decode_camera_info(b).is_ok()),
        ),
        ("ros1 transform", "ros1 transform", Box::new(|b: &[u8]| donkit_schemas::ros1::decode_transform(b).is_ok())),
        ("ros1 float32", "ros1 float32", Box::new(|b: &[u8]| donkit_schemas::ros1::decode_float32(b).is_ok())),
        ("cdr transform", "cdr transform", Box::new(|b: &[u8]| donkit_schemas::ros2::decode_transform(b).is_ok())),
        ("cdr float32", "cdr float32", Box::new(|b: &[u8]| donkit_schemas::ros2::decode_float32(b).is_ok())),
    ]
}

/// A recording through `preprocess::recording` (MCAP or a ROS 1 bag, via a
/// file named `case.<ext>`, as the pipeline reads it): opened and every
/// message visited.
fn read_recording(scratch: &Path, b: &[u8], ext: &str) -> bool {
    let p = scratch.join(format!("case.{ext}"));
    std::fs::write(&p, b).unwrap();
    let Ok(mut f) = Recording::open(&p) else { return false };
    let mut total = 0usize;
    let r = f.for_each_message(|_, m| {
        total += m.data.len();
        Ok(())
    });
    // Chunks are compressed: bounded by the chunk size limit, not the file.
    assert!(total <= 1000 * b.len() + (1 << 20), "decoded {total} bytes from {}", b.len());
    r.is_ok()
}

/// Cases per decoder in CI (the MCAP decoder, which goes through a file, a tenth).
const CI_CASES: u64 = 20_000;

/// The decoder family a decoder belongs to (`DONKIT_FUZZ_SECS` is per family).
fn family(name: &str) -> &'static str {
    match name {
        "npy" => "npy",
        "npz" | "match table" | "geometric table" => "npz",
        n if n.starts_with("tar") => "tar",
        n if n.starts_with("cdr") => "cdr",
        n if n.starts_with("ros1") => "ros1",
        "mcap" => "mcap",
        "bag1" => "bag1",
        _ => "json",
    }
}

#[test]
fn every_decoder_survives_mutations_of_real_files() {
    let seeds = seeds();
    let secs: Option<u64> = std::env::var("DONKIT_FUZZ_SECS").ok().and_then(|s| s.parse().ok());
    // A case that does not return within 60 s is a hang.
    let watchdog = Watchdog::new(Duration::from_mins(1), "fuzz");
    let mut g = Gen(0x00d0_4b17_2026_1217);
    let mut failures = Vec::new();
    let mut report = Vec::new();
    quiet_panics_in_cases();
    let only: Option<Vec<String>> =
        std::env::var("DONKIT_FUZZ_ONLY").ok().map(|s| s.split(',').map(str::to_owned).collect());
    let all = decoders(seeds.dir.path());
    let per_family = |f: &str| all.iter().filter(|d| family(d.0) == f).count() as u64;
    for (name, seed_name, decode) in &all {
        let (name, seed_name) = (*name, *seed_name);
        if only.as_ref().is_some_and(|o| !o.iter().any(|x| x == family(name))) {
            continue;
        }
        let seed = &seeds.files[seed_name];
        assert!(decode(seed), "{name}: the unmutated {seed_name} must decode");
        // By hand: the family's seconds shared among its decoders.
        let budget = secs.map(|s| Duration::from_secs_f64(s as f64 / per_family(family(name)) as f64));
        let cases = if name == "mcap" || name == "bag1" { CI_CASES / 10 } else { CI_CASES };
        let (mut n, mut accepted, mut panics, mut slowest) = (0u64, 0u64, 0u64, Duration::ZERO);
        let begin = Instant::now();
        while budget.map_or(n < cases, |b| begin.elapsed() < b) {
            let b = mutate(&mut g, seed);
            watchdog.start();
            let t = Instant::now();
            match guarded(|| decode(&b)) {
                Ok(ok) => accepted += u64::from(ok),
                Err(msg) => {
                    panics += 1;
                    if failures.len() < 10 {
                        failures.push(format!("{name}: case {n} ({} bytes): panic: {msg}", b.len()));
                    }
                }
            }
            slowest = slowest.max(t.elapsed());
            watchdog.stop();
            n += 1;
        }
        let fam = family(name);
        report.push(format!(
            "{fam:<5} {name:<20} {n:>9} cases in {:>7.1} s, {accepted:>8} accepted, {panics} panics, slowest case {:.1} ms",
            begin.elapsed().as_secs_f64(),
            slowest.as_secs_f64() * 1e3,
        ));
    }
    println!("{}", report.join("\n"));
    assert!(failures.is_empty(), "decoders panicked:\n{}", failures.join("\n"));
}
