//! donkit-format against numpy and webdataset, both ways: every dtype of
//! `.npy`, a zip64 `.npz` and a tar of samples written here are read by
//! numpy and webdataset; `.npy` of every dtype and `numpy.savez` output
//! written by numpy are read here (tests/python/check_format.py).

use donkit_format::npy::{parse_npy, parse_npz, to_npz_zip64, Array, Dtype};
use donkit_tests::run_python;

const DTYPES: [Dtype; 12] = Dtype::ALL;

fn file_name(d: Dtype) -> String {
    d.descr().replace('|', "b").replace('<', "l")
}

#[test]
fn numpy_reads_what_we_write_and_we_read_what_numpy_writes() {
    let dir = tempfile::tempdir().unwrap();
    // Ours → numpy: one array per dtype (bytes 0..n), and a zip64 .npz.
    for d in DTYPES {
        let n = 6 * d.size();
        let bytes: Vec<u8> = if d == Dtype::Bool { vec![1, 0, 1, 1, 0, 0] } else { (0..n as u8).collect() };
        let a = Array::raw(d, &[2, 3], bytes);
        std::fs::write(dir.path().join(format!("{}.npy", file_name(d))), a.to_npy()).unwrap();
    }
    let count = Array::i32(&[3], &[5, 0, -2]);
    let uv = Array::f32(&[1, 2], &[0.5, -2.25]);
    std::fs::write(dir.path().join("zip64.npz"), to_npz_zip64(&[("count", &count), ("uv", &uv)])).unwrap();
    let mut tar = Vec::new();
    donkit_format::tar::append(&mut tar, "s-000000.meta.json", br#"{"k": 1}"#).unwrap();
    donkit_format::tar::append(&mut tar, "s-000000.aug.json", b"[]").unwrap();
    donkit_format::tar::append(&mut tar, "s-000001.meta.json", br#"{"k": 2}"#).unwrap();
    donkit_format::tar::finish(&mut tar).unwrap();
    std::fs::write(dir.path().join("members.tar"), &tar).unwrap();
    let seen = run_python("check_format.py", &[std::path::Path::new("read"), dir.path()]);
    for d in DTYPES {
        let a = &seen[format!("{}.npy", file_name(d))];
        let want = parse_npy(&std::fs::read(dir.path().join(format!("{}.npy", file_name(d)))).unwrap()).unwrap();
        let numpy_dtype = a["dtype"].as_str().unwrap().replace(['|', '<', '>'], "");
        assert_eq!(numpy_dtype, d.descr()[1..], "{a}");
        assert_eq!(a["shape"], serde_json::json!([2, 3]));
        let vals: Vec<f64> = a["values"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert_eq!(vals, want.to_f64(), "{}", d.descr());
    }
    assert_eq!(seen["zip64.npz"]["count"]["values"], serde_json::json!([5.0, 0.0, -2.0]));
    assert_eq!(seen["zip64.npz"]["uv"]["dtype"], "<f4");
    let samples = seen["members.tar"].as_array().unwrap();
    assert_eq!(samples.len(), 2);
    assert_eq!(
        (samples[0]["__key__"].as_str(), samples[0]["meta.json"].as_str()),
        (Some("s-000000"), Some(r#"{"k": 1}"#))
    );

    // numpy → ours.
    let theirs = tempfile::tempdir().unwrap();
    let wrote = run_python("check_format.py", &[std::path::Path::new("write"), theirs.path()]);
    for d in DTYPES {
        let name = file_name(d);
        let a = parse_npy(&std::fs::read(theirs.path().join(format!("{name}.npy"))).unwrap()).unwrap();
        assert_eq!((a.dtype, a.shape.as_slice()), (d, &[2usize, 3][..]), "{name}");
        let want: Vec<f64> = wrote[&name].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert_eq!(a.to_f64(), want, "{name}");
    }
    let z = parse_npz(&std::fs::read(theirs.path().join("savez.npz")).unwrap()).unwrap();
    assert_eq!(
        z.iter().map(|(n, a)| (n.as_str(), a.dtype)).collect::<Vec<_>>(),
        [("a", Dtype::F16), ("b", Dtype::I64)]
    );
    assert_eq!(z[0].1.to_f32().unwrap()[2], 65504.0);
}
