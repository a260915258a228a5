//! Golden bytes of the format's encoders, and round trips of real files:
//! the JSON documents in `tests/fixtures/` were written by `preprocess` at
//! commit 44fd7f0 (format 2, before this crate existed); the manifest was
//! then edited to format 3 (its version, and the `tables.augment` settings
//! of the augmented geometric pairs). Parsing each with its type and
//! writing it again gives the same bytes, so every field has a typed home
//! and the writers keep the files' byte layout.

use donkit_format::folds::FoldsDoc;
use donkit_format::frames::FramesTable;
use donkit_format::index::ShardIndex;
use donkit_format::manifest::Manifest;
use donkit_format::npy::{parse_npz, to_npz, Array, Dtype};
use donkit_format::sample::{aug_from_json, aug_to_json, SampleMeta};

#[test]
fn real_documents_round_trip_byte_for_byte() {
    let manifest = include_bytes!("fixtures/manifest.json");
    assert_eq!(Manifest::from_json(manifest).unwrap().to_json(), manifest);
    let frames = include_bytes!("fixtures/frames.json");
    assert_eq!(FramesTable::from_json(frames).unwrap().to_json(), frames);
    let index = include_bytes!("fixtures/index.json");
    assert_eq!(ShardIndex::from_json(index).unwrap().to_json(), index);
    let folds = include_bytes!("fixtures/folds.json");
    assert_eq!(FoldsDoc::from_json(folds).unwrap().to_json(), folds);
    for meta in [&include_bytes!("fixtures/meta.json")[..], &include_bytes!("fixtures/meta_still.json")[..]] {
        assert_eq!(SampleMeta::from_json(meta).unwrap().to_json(), meta);
    }
    let aug = include_bytes!("fixtures/aug.json");
    assert_eq!(aug_to_json(&aug_from_json(aug).unwrap()), aug);
}

#[test]
fn the_manifest_knows_its_scenes_and_settings() {
    let m = Manifest::from_json(include_bytes!("fixtures/manifest.json")).unwrap();
    assert_eq!(m.format_version, donkit_format::FORMAT_VERSION);
    assert_eq!(m.scene("seq-a").unwrap().role, donkit_schemas::meta::SceneRole::Fold);
    assert_eq!(m.settings.folds, Some(3));
    assert_eq!(m.count("scenes"), m.scenes.len() as u64);
}

#[test]
fn npy_and_npz_golden_bytes() {
    let a = Array::u16(&[2, 2], &[1, 2, 3, 65535]);
    let b = a.to_npy();
    let mut want = b"\x93NUMPY\x01\x00\x76\x00{'descr': '<u2', 'fortran_order': False, 'shape': (2, 2), }".to_vec();
    want.resize(127, b' ');
    want.push(b'\n');
    assert_eq!(&b[..128], &want[..], "numpy's header: padded so that the data starts at 128");
    assert_eq!(&b[128..], [1, 0, 2, 0, 3, 0, 255, 255]);
    // A stored zip with a fixed date: the same arrays give these bytes on every machine.
    let z = to_npz(&[("count", &Array::i32(&[2], &[5, 0])), ("valid", &Array::bool(&[2], &[true, false]))]);
    assert_eq!(blake3::hash(&z).to_hex().as_str(), GOLDEN_NPZ, "{} bytes", z.len());
    let back = parse_npz(&z).unwrap();
    assert_eq!((back[1].1.dtype, back[1].1.as_bool()), (Dtype::Bool, Some(vec![true, false])));
}

/// blake3 of the two-array `.npz` above (format 2's layout, unchanged).
const GOLDEN_NPZ: &str = "c7a321420ce2e41b859e35e748941a5a107de0c1f3fa47aa7c0a810ee1c1639f";
