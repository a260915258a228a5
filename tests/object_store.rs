//! `donkit-storage` against a real S3-compatible server (Garage on
//! loopback): whole and ranged reads, multipart uploads verified by size
//! and blake3, listings, and the errors of a store that says no: a
//! missing object, an object changed or deleted under a reader, wrong
//! credentials, a key that may not write.

use bytes::Bytes;
use donkit_storage::{Location, StorageError, PART_BYTES};
use donkit_tests::s3::Bucket;

fn pattern(n: usize, seed: u32) -> Vec<u8> {
    (0..n).map(|i| ((i as u32).wrapping_mul(2_654_435_761) ^ seed).to_be_bytes()[1]).collect()
}

#[test]
fn objects_round_trip_and_a_store_that_says_no_is_a_clear_error() {
    let dir = tempfile::tempdir().expect("temporary directory");
    let b = Bucket::start(&dir.path().join("garage"), "lab");
    let r = b.remote("datasets/run1");

    // Small objects: put, get, head, list (sorted, relative names).
    r.put("manifest.json", Bytes::from_static(b"{}")).expect("put");
    r.put("shards/b.tar", Bytes::from(pattern(1000, 1))).expect("put");
    assert_eq!(&r.get("manifest.json").expect("get")[..], b"{}");
    assert_eq!(r.head("shards/b.tar").expect("head").size, 1000);
    let names: Vec<String> = r.list("").expect("list").into_iter().map(|o| o.rel).collect();
    assert_eq!(names, ["manifest.json", "shards/b.tar"]);
    assert_eq!(r.list("shards").expect("list").len(), 1);
    assert!(r.get_opt("absent.json").expect("get_opt").is_none());
    let e = r.get("absent.json").unwrap_err();
    assert!(matches!(e, StorageError::NotFound { .. }), "{e}");
    assert_eq!(e.to_string(), "s3://lab/datasets/run1/absent.json: no such object");

    // A multipart upload of a file of several parts, verified by reading back.
    let big = pattern(PART_BYTES * 2 + 12_345, 7);
    let local = dir.path().join("big.bin");
    std::fs::write(&local, &big).expect("write");
    let t = r.upload_file(&local, "recordings/big.mcap").expect("upload");
    assert_eq!(t.size, big.len() as u64);
    assert_eq!(t.blake3, blake3::hash(&big).to_hex().to_string());
    r.verify("recordings/big.mcap", &t).expect("verified");
    let back = dir.path().join("back/big.bin");
    assert_eq!(r.download("recordings/big.mcap", &back).expect("download"), t);
    assert_eq!(std::fs::read(&back).expect("read"), big);

    // Ranged reads, pinned to the object's ETag.
    let reader = r.reader("recordings/big.mcap").expect("reader");
    assert_eq!(reader.len(), big.len() as u64);
    let at = PART_BYTES as u64 - 10;
    assert_eq!(&reader.read_at(at, 100).expect("range")[..], &big[PART_BYTES - 10..PART_BYTES + 90]);
    let e = reader.read_at(big.len() as u64 - 5, 10).unwrap_err();
    assert!(matches!(e, StorageError::OutOfRange { .. }), "{e}");
    // The object is replaced under the reader: the next read says so.
    r.put("recordings/big.mcap", Bytes::from(pattern(big.len(), 8))).expect("overwrite");
    let e = reader.read_at(0, 10).unwrap_err();
    assert!(matches!(e, StorageError::Changed { .. }), "{e}");
    assert!(e.to_string().contains("changed while it was read"), "{e}");
    // Deleted under a reader.
    let reader = r.reader("recordings/big.mcap").expect("reader");
    r.delete("recordings/big.mcap").expect("delete");
    let e = reader.read_at(0, 10).unwrap_err();
    assert!(matches!(e, StorageError::NotFound { .. } | StorageError::Changed { .. }), "{e}");
    // A verification of a different object fails with what differs.
    r.put("x.bin", Bytes::from(pattern(10, 1))).expect("put");
    let e = r.verify("x.bin", &donkit_storage::Transfer { size: 10, blake3: "00".repeat(32) }).unwrap_err();
    assert!(e.to_string().contains("blake3") && e.to_string().contains("s3://lab/datasets/run1/x.bin"), "{e}");

    // Wrong credentials: refused, named, not retried for minutes.
    let mut wrong = b.options();
    wrong.insert("aws_secret_access_key".into(), "0".repeat(64));
    let Location::Remote(bad) = Location::parse_with(&b.url("datasets/run1"), &wrong).expect("url") else {
        unreachable!()
    };
    let started = std::time::Instant::now();
    let e = bad.get("manifest.json").unwrap_err();
    assert!(matches!(e, StorageError::Denied { op: "get", .. }), "{e}");
    assert!(e.to_string().contains("refused by the store"), "{e}");
    assert!(started.elapsed().as_secs() < 60, "a refusal is final, not retried");

    // A key that may read but not write.
    let reader_key = b.server.create_key("reader").expect("key");
    b.server.allow("lab", &reader_key, false).expect("allow");
    let Location::Remote(ro) =
        Location::parse_with(&b.url("datasets/run1"), &b.server.options(&reader_key)).expect("url")
    else {
        unreachable!()
    };
    assert_eq!(&ro.get("manifest.json").expect("reads are allowed")[..], b"{}");
    let e = ro.put("new.json", Bytes::from_static(b"{}")).unwrap_err();
    assert!(matches!(e, StorageError::Denied { op: "put", .. }), "{e}");
    let e = ro.upload_file(&local, "new.bin").unwrap_err();
    assert!(matches!(e, StorageError::Denied { .. }), "{e}");
    assert!(r.get_opt("new.bin").expect("get").is_none(), "nothing appeared");
}
