//! `donkit._native`: the Rust side of the Python package `donkit`. It owns
//! the binding only: datasets are read through `donkit-format`, views are
//! rendered by `donkit-views` (the renderer of `preprocess
//! --render-views`, so views are byte-identical for the same parameters),
//! and the evaluation is `donkit-eval`'s (the `evaluate` binary's
//! figures). It must not depend on the batch pipeline, the simulator, the
//! dataset tools, mcap, zenoh or the recorder (it runs on training
//! machines; `.ci/invariants` checks it with `cargo tree`; its one network
//! client is `donkit-fetch`'s, for datasets given as bucket URLs), and it
//! starts no thread before a DataLoader forks its workers: a stream is made
//! in the worker, and the evaluation runs in a pool of its own that ends
//! with the call.
//!
//! The planning and iteration are plain Rust ([`plan`], [`stream`]), usable
//! without Python:
//!
//! ```no_run
//! use _native::plan::{Kind, Split};
//! use _native::stream::{Stream, StreamOptions};
//!
//! let opts = StreamOptions {
//!     kind: Kind::Synthetic,
//!     split: Split::Fold { fold: 0, role: "train".into() },
//!     size: None,
//!     fresh: true,
//!     augmented: false,
//!     aug: None,
//!     seed: 7,
//!     epoch: 0,
//!     shuffle: true,
//!     buffer: 8,
//!     rank: (0, 1),
//!     worker: (0, 1),
//!     cache: None,
//! };
//! let mut s = Stream::new(std::path::Path::new("out/demo/dataset"), opts)?;
//! while let Some(item) = s.next_item()? {
//!     assert_eq!(item.view1.len(), item.size1[0] as usize * item.size1[1] as usize * 3);
//! }
//! # Ok::<(), _native::stream::StreamError>(())
//! ```

#![allow(clippy::needless_pass_by_value, reason = "PyO3 extracts the arguments of Python functions as owned values")]

pub mod plan;
pub mod stream;

use numpy::{PyArray1, PyArrayMethods};
use plan::{Kind, Split};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use stream::{Stream, StreamError, StreamOptions};

pyo3::create_exception!(
    donkit,
    DatasetError,
    PyValueError,
    "A dataset file that is missing, damaged or contradicts the options; `path` names it and the message says where in it."
);

/// A Python exception for an error of the Rust side, with `path` set.
fn dataset_error(py: Python<'_>, message: String, path: &Path) -> PyErr {
    let err = DatasetError::new_err(message);
    // Setting an attribute on a fresh exception instance cannot fail in practice;
    // if it does, the message still names the file.
    let _ = err.value(py).setattr("path", path.display().to_string());
    err
}

fn stream_error(py: Python<'_>, e: &StreamError) -> PyErr {
    dataset_error(py, e.to_string(), e.path())
}

fn cache_options(dir: Option<PathBuf>, bytes: Option<u64>) -> Option<donkit_fetch::CacheOptions> {
    (dir.is_some() || bytes.is_some()).then(|| {
        let d = donkit_fetch::CacheOptions::default();
        donkit_fetch::CacheOptions { root: dir.unwrap_or(d.root), budget_bytes: bytes.unwrap_or(d.budget_bytes) }
    })
}

/// What of a bucket's dataset [`local_dataset`] fetches besides the
/// manifest and the small files (which opening it fetches).
enum Fetch<'a> {
    /// Nothing more.
    Small,
    /// Every listed file, the shards too.
    All,
    /// These files (relative to the dataset).
    These(&'a [String]),
}

/// `dataset` as a local directory: a bucket's URL fetched into the cache,
/// as much of it as `fetch` says.
fn local_dataset(
    py: Python<'_>,
    dataset: &Path,
    fetch: Fetch<'_>,
    cache: Option<donkit_fetch::CacheOptions>,
) -> PyResult<PathBuf> {
    let (root, remote) = py.detach(|| stream::resolve(dataset, cache.as_ref())).map_err(|e| stream_error(py, &e))?;
    let failed = |e: &donkit_fetch::FetchError, path: &Path| dataset_error(py, donkit_storage::error_chain(e), path);
    match (remote, fetch) {
        (Some(r), Fetch::All) => py.detach(|| r.fetch_all()).map_err(|e| failed(&e, dataset)),
        (Some(r), Fetch::These(files)) => {
            for rel in files {
                py.detach(|| r.file(rel)).map_err(|e| failed(&e, &dataset.join(rel)))?;
            }
            Ok(root)
        }
        _ => Ok(root),
    }
}

fn array<'py, T: numpy::Element>(py: Python<'py>, v: Vec<T>, shape: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    // `from_vec` hands the vector's memory to numpy: no copy.
    Ok(PyArray1::from_vec(py, v).reshape(shape)?.into_any())
}

fn split_of(fold: Option<u32>, split: &str) -> PyResult<Split> {
    match (fold, split) {
        (_, "all") => Ok(Split::All),
        (Some(fold), role @ ("train" | "val" | "test")) => Ok(Split::Fold { fold, role: role.to_owned() }),
        (None, "train" | "val" | "test") => {
            Err(PyValueError::new_err(format!("split={split:?} needs fold=k (a fold of folds.json), or split=\"all\"")))
        }
        (_, other) => {
            Err(PyValueError::new_err(format!("split={other:?}: want \"train\", \"val\", \"test\" or \"all\"")))
        }
    }
}

/// One consumer's epoch of pairs (the iterator under `donkit.SyntheticPairs`
/// and `donkit.GeometricPairs`).
#[pyclass(module = "donkit._native")]
struct PairStream {
    inner: Mutex<Stream>,
}

#[pymethods]
impl PairStream {
    #[new]
    #[pyo3(signature = (dataset, kind, fold, split, size, fresh, seed, epoch, shuffle, buffer, rank, worker, aug=None, cache_dir=None, cache_bytes=None))]
    #[allow(clippy::too_many_arguments, reason = "mirrors the Python constructor's keyword arguments")]
    fn new(
        py: Python<'_>,
        dataset: PathBuf,
        kind: &str,
        fold: Option<u32>,
        split: &str,
        size: Option<(u32, u32)>,
        fresh: bool,
        seed: u64,
        epoch: u64,
        shuffle: bool,
        buffer: usize,
        rank: (usize, usize),
        worker: (usize, usize),
        aug: Option<String>,
        cache_dir: Option<PathBuf>,
        cache_bytes: Option<u64>,
    ) -> PyResult<Self> {
        let (kind, augmented) = match kind {
            "synthetic" => (Kind::Synthetic, false),
            "geometric" => (Kind::Geometric, false),
            "geometric_aug" => (Kind::Geometric, true),
            other => {
                return Err(PyValueError::new_err(format!(
                    "kind {other:?}: want \"synthetic\", \"geometric\" or \"geometric_aug\""
                )))
            }
        };
        let opts = StreamOptions {
            kind,
            split: split_of(fold, split)?,
            size: size.map(|(h, w)| [h, w]),
            fresh,
            augmented,
            aug,
            seed,
            epoch,
            shuffle,
            buffer,
            rank,
            worker,
            cache: cache_options(cache_dir, cache_bytes),
        };
        let s = py.detach(|| Stream::new(&dataset, opts)).map_err(|e| stream_error(py, &e))?;
        Ok(Self { inner: Mutex::new(s) })
    }

    /// Items this consumer serves in the epoch.
    fn __len__(&self) -> usize {
        self.inner.lock().map_or(0, |s| s.len())
    }

    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    fn __next__<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let next = py.detach(|| {
            let mut s = self.inner.lock().map_err(|_| None)?;
            s.next_item().map_err(Some)
        });
        let item = match next {
            Ok(Some(item)) => item,
            Ok(None) => return Ok(None),
            Err(Some(e)) => return Err(stream_error(py, &e)),
            Err(None) => return Err(PyValueError::new_err("the stream failed earlier in another thread")),
        };
        let d = PyDict::new(py);
        let [w1, h1] = item.size1;
        let [w2, h2] = item.size2;
        d.set_item("view1", array(py, item.view1, &[h1 as usize, w1 as usize, 3])?)?;
        d.set_item("view2", array(py, item.view2, &[h2 as usize, w2 as usize, 3])?)?;
        d.set_item("corr", array(py, item.corr, &[item.rows, 4])?)?;
        d.set_item("count", item.count)?;
        d.set_item("key", item.key)?;
        d.set_item("key_b", item.key_b)?;
        d.set_item("scene", item.scene)?;
        d.set_item("pair", item.pair)?;
        d.set_item("frames", (item.frames[0], item.frames[1]))?;
        Ok(Some(d))
    }
}

/// `dataset` as a local directory, for code that reads its files itself:
/// a local path unchanged; a bucket's URL as the cache's copy with the
/// manifest and the small files, plus each of `files` (relative paths, e.g.
/// shards) fetched and checked against the manifest's blake3, or every
/// listed file when `files` is `["*"]`.
#[pyfunction]
#[pyo3(signature = (dataset, files=Vec::new(), cache_dir=None, cache_bytes=None))]
fn local_copy(
    py: Python<'_>,
    dataset: PathBuf,
    files: Vec<String>,
    cache_dir: Option<PathBuf>,
    cache_bytes: Option<u64>,
) -> PyResult<String> {
    let fetch = if files == ["*"] { Fetch::All } else { Fetch::These(&files) };
    let root = local_dataset(py, &dataset, fetch, cache_options(cache_dir, cache_bytes))?;
    Ok(root.display().to_string())
}

/// The match table of `scene` (of `role` in fold `fold` when given) as a
/// dict of arrays: `frame_a`, `frame_b` (M,), `uv_a`, `uv_b` (M, K, 2),
/// `z_a`, `z_b`, `valid` (M, K), `motion` (M, 3); and its `path`.
#[pyfunction]
#[pyo3(signature = (dataset, scene, fold=None, role="test", cache_dir=None))]
fn match_table<'py>(
    py: Python<'py>,
    dataset: PathBuf,
    scene: &str,
    fold: Option<u32>,
    role: &str,
    cache_dir: Option<PathBuf>,
) -> PyResult<Bound<'py, PyDict>> {
    let dataset = local_dataset(py, &dataset, Fetch::Small, cache_options(cache_dir, None))?;
    let ds = donkit_format::read::Dataset::open(&dataset).map_err(|e| dataset_error(py, e.to_string(), e.path()))?;
    let folds = ds.folds().map_err(|e| dataset_error(py, e.to_string(), e.path()))?;
    let entry = match (fold, &folds) {
        (None, _) => None,
        (Some(f), Some(doc)) => Some(doc.folds.iter().find(|e| e.fold == f).ok_or_else(|| {
            dataset_error(py, format!("no fold {f} (the dataset has {})", doc.folds.len()), &ds.path("folds.json"))
        })?),
        (Some(_), None) => {
            return Err(dataset_error(py, "the dataset has no folds".into(), &ds.path("folds.json")));
        }
    };
    let path = donkit_eval::data::table_path(&dataset, entry, role, scene);
    let t = py
        .detach(|| donkit_format::read::read_match_table(&path))
        .map_err(|e| dataset_error(py, e.to_string(), e.path()))?;
    let (m, k) = (t.pairs(), t.keypoints);
    let d = PyDict::new(py);
    d.set_item("path", path.display().to_string())?;
    d.set_item("frame_a", array(py, t.frame_a, &[m])?)?;
    d.set_item("frame_b", array(py, t.frame_b, &[m])?)?;
    d.set_item("uv_a", array(py, t.uv_a, &[m, k, 2])?)?;
    d.set_item("uv_b", array(py, t.uv_b, &[m, k, 2])?)?;
    d.set_item("z_a", array(py, t.z_a, &[m, k])?)?;
    d.set_item("z_b", array(py, t.z_b, &[m, k])?)?;
    d.set_item("valid", array(py, t.valid, &[m, k])?)?;
    d.set_item("motion", array(py, t.motion.into_iter().flatten().collect(), &[m, 3])?)?;
    Ok(d)
}

/// The `evaluate` binary's report (its `--json`), as a JSON string.
#[pyfunction]
#[pyo3(signature = (dataset, source, path=None, folds=None, val=false, scenes=None, round_truth=false, seed=0, threads=0, set=None, cache_dir=None))]
#[allow(clippy::too_many_arguments, reason = "mirrors the evaluate binary's options")]
fn evaluate_json(
    py: Python<'_>,
    dataset: PathBuf,
    source: &str,
    path: Option<PathBuf>,
    folds: Option<Vec<u32>>,
    val: bool,
    scenes: Option<Vec<String>>,
    round_truth: bool,
    seed: u64,
    threads: usize,
    set: Option<String>,
    cache_dir: Option<PathBuf>,
) -> PyResult<String> {
    use donkit_eval::sets::EvalSet;
    use donkit_eval::{self as eval, EvalOptions, Role, Selection, Source};
    let dataset = local_dataset(py, &dataset, Fetch::All, cache_options(cache_dir, None))?;
    let need_path = |what: &str| {
        path.clone().ok_or_else(|| PyValueError::new_err(format!("source {what:?} needs a directory (path=)")))
    };
    let source = match source {
        "predictions" => Source::Predictions(need_path(source)?),
        "descriptors" => Source::Descriptors(need_path(source)?),
        "patch" => Source::Patch(eval::baseline::PatchSettings::default()),
        "random" => Source::Random { seed },
        "truth" => Source::Truth,
        other => {
            return Err(PyValueError::new_err(format!(
                "source {other:?}: want predictions, descriptors, patch, random or truth"
            )))
        }
    };
    let eval_set = match set.as_deref().map(EvalSet::parse_list).transpose() {
        Ok(None) => None,
        Ok(Some(v)) if v.len() == 1 => Some(v[0]),
        Ok(Some(_)) => {
            return Err(PyValueError::new_err(
                "set=\"all\": one set per call (the evaluate binary's --set all compares them)",
            ))
        }
        Err(e) => return Err(PyValueError::new_err(e.to_string())),
    };
    let selection = match (scenes, eval_set) {
        (Some(_), Some(_)) => return Err(PyValueError::new_err("scenes= and set= both select tables: give one")),
        (Some(s), None) => Selection::Scenes(s),
        (None, set) if val || folds.is_some() => {
            if set.is_some_and(|s| s != EvalSet::Folds) {
                return Err(PyValueError::new_err("folds=/val= choose fold scenes: they need set=\"folds\" or no set"));
            }
            Selection::Folds { role: if val { Role::Val } else { Role::Test }, only: folds }
        }
        (None, Some(set)) => Selection::Set(set),
        (None, None) => Selection::Auto,
    };
    let mut opts = EvalOptions::new(&dataset, source);
    opts.selection = selection;
    opts.round_truth = round_truth;
    let run = || -> Result<String, String> {
        // A pool of the call's own: no thread outlives it into a later fork.
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().map_err(|e| e.to_string())?;
        let ev = pool.install(|| eval::evaluate(&opts)).map_err(|e| e.to_string())?;
        serde_json::to_string(&ev.report).map_err(|e| e.to_string())
    };
    py.detach(run).map_err(|e| dataset_error(py, e, &dataset))
}

/// The module.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PairStream>()?;
    m.add_function(wrap_pyfunction!(match_table, m)?)?;
    m.add_function(wrap_pyfunction!(local_copy, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate_json, m)?)?;
    m.add("DatasetError", m.py().get_type::<DatasetError>())?;
    m.add("FORMAT_VERSION", donkit_format::FORMAT_VERSION)?;
    Ok(())
}
