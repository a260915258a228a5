//! `evaluate`: the method's table (mean, median, q75/q90/q95, PCK, AUC)
//! for a dataset's ground-truth match tables, overall, per fold, per scene
//! and per camera-motion bin; terminal table, JSON and PNG plots.

use anyhow::Context;
use clap::Parser;
use donkit_eval::baseline::PatchSettings;
use donkit_eval::metrics::{parse_edges, MotionBins};
use donkit_eval::sets::{self, EvalSet, NamedSource};
use donkit_eval::{EvalOptions, NoProgress, Progress, Role, Selection, Source};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::Instant;

#[derive(Parser)]
#[command(
    version,
    about = "Evaluate predicted correspondences against a dataset's ground-truth match tables",
    long_about = "Evaluate predicted correspondences against a dataset's ground-truth match tables \
(DATASET/matches/<scene>.npz) with the method's metrics: per keypoint the pixel distance between \
the prediction and (u_b, v_b); mean, median, 75/90/95 % quantiles, PCK@3/5/10/25/50 and the AUC of \
PCK@1..100; overall, per fold, per scene and per twist/tilt/zoom bin.\n\n\
Exactly one source of predictions:\n\
  --pred DIR       DIR/<scene>.npy float32 (M, K, 2), aligned with the table; DIR/fold<f>/<scene>.npy \
wins for fold f (per-fold models)\n\
  --desc DIR       DIR/<key>.npy descriptor images H x W x D, float16 or float32 (DIR/fold<f>/<key>.npy \
wins for fold f); the prediction is B's pixel with the nearest descriptor (L2, ties to the lowest \
row-major index)\n\
  --baseline patch normalised RGB patch descriptors computed from the frames (no network needed)\n\
  --random SEED    uniformly random pixels of B\n\
  --truth          the ground truth itself (all errors 0; a self-check)\n\n\
Scenes: with DATASET/folds.json, every fold's test scenes (--val: validation scenes; --fold: only \
those folds); else every matches/*.npz; --scene picks tables by scene id; --set picks the scenes \
of an evaluation set by their role in the manifest: folds (every fold's test scenes), novel, \
holdout, invariance or invariance:<twist|zoom|tilt>, all (each of these, invariance by axis).\n\n\
The paper's comparison: --compare SOURCE... evaluates several sources (patch, truth, random[:SEED], \
desc:DIR, pred:DIR, each optionally NAME=...) on every --set and prints, per set, one table with a \
row per figure (mean, median, q75/q90/q95, PCK@3/5/10/25/50, AUC) and a column per source, as \
Markdown (also --markdown FILE); --json writes the same as JSON. Several --set, or --markdown, \
give that table for a single source too."
)]
#[allow(clippy::struct_excessive_bools, reason = "command-line switches, each independent of the others")]
struct Cli {
    /// Dataset root (what `preprocess shard` wrote), or its URL
    /// (`s3://bucket/prefix`, …: fetched into the cache, `$DONKIT_CACHE`).
    dataset: PathBuf,
    /// Predicted locations: `DIR/[fold<f>/]<scene>.npy`, float32 (M, K, 2)
    /// (DIR may be a bucket's URL).
    #[arg(long, value_name = "DIR")]
    pred: Option<PathBuf>,
    /// Descriptor images: `DIR/[fold<f>/]<key>.npy`, H×W×D float16/float32
    /// (DIR may be a bucket's URL).
    #[arg(long, value_name = "DIR")]
    desc: Option<PathBuf>,
    /// A built-in baseline: `patch` (normalised RGB patches).
    #[arg(long, value_name = "NAME")]
    baseline: Option<String>,
    /// Random predictions with this seed.
    #[arg(long, value_name = "SEED")]
    random: Option<u64>,
    /// Predictions = ground truth (self-check: every error is 0).
    #[arg(long)]
    truth: bool,
    /// Patch baseline: patch radius r ((2r+1)² pixels).
    #[arg(long, default_value_t = 2)]
    patch_radius: usize,
    /// Patch baseline: sampling strides, one scale each.
    #[arg(long, default_value = "1,2", value_delimiter = ',')]
    patch_strides: Vec<usize>,
    /// Only these folds (repeatable).
    #[arg(long)]
    fold: Vec<u32>,
    /// Evaluate the folds' validation scenes instead of their test scenes.
    #[arg(long)]
    val: bool,
    /// Evaluate these scenes' tables, outside any fold (repeatable).
    #[arg(long)]
    scene: Vec<String>,
    /// Evaluation sets: `folds`, `novel`, `holdout`, `invariance`, `invariance:<axis>`, `all` (repeatable, or comma-separated).
    #[arg(long, value_name = "SET", value_delimiter = ',')]
    set: Vec<String>,
    /// Sources side by side: `patch`, `truth`, `random[:SEED]`, `desc:DIR`, `pred:DIR`, each optionally `NAME=`...
    #[arg(long, value_name = "SOURCE", num_args = 1..)]
    compare: Vec<String>,
    /// Write the comparison table(s) as Markdown to FILE.
    #[arg(long, value_name = "FILE")]
    markdown: Option<PathBuf>,
    /// Round (u_b, v_b) to integer pixels, for figures comparable with the method's.
    #[arg(long)]
    round: bool,
    /// |twist| bin edges, degrees.
    #[arg(long, value_name = "EDGES")]
    twist_bins: Option<String>,
    /// Tilt bin edges, degrees.
    #[arg(long, value_name = "EDGES")]
    tilt_bins: Option<String>,
    /// Zoom bin edges (`inf` allowed).
    #[arg(long, value_name = "EDGES")]
    zoom_bins: Option<String>,
    /// Write the figures as JSON to FILE (`-` = stdout, and the table goes to stderr).
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Write PNG plots (pck.png, error_hist.png, error_vs_{twist,tilt,zoom}.png) into DIR.
    #[arg(long, value_name = "DIR")]
    plots: Option<PathBuf>,
    /// With `--baseline patch`: also write the descriptor images of every
    /// frame of the evaluated scenes as `DIR/<key>.npy` (float32), e.g. for
    /// `heatmap --desc DIR` or to evaluate them back with `--desc DIR`.
    #[arg(long, value_name = "DIR")]
    write_desc: Option<PathBuf>,
    /// No progress bar (drawn on stderr when that is a terminal) and no
    /// estimate of the run's time (printed for a run of a minute or more).
    #[arg(long)]
    quiet: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

fn main() -> ExitCode {
    match run() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("evaluate: {}", donkit_storage::error_chain(e.as_ref()));
            ExitCode::FAILURE
        }
    }
}

fn write_out(path: &std::path::Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// The table on stdout, and the JSON into `json` (`-`: the JSON on
/// stdout and the table on stderr).
fn emit(table: &str, json: &str, json_to: Option<&std::path::Path>) -> anyhow::Result<()> {
    match json_to {
        Some(p) if p.as_os_str() == "-" => {
            eprint!("{table}");
            println!("{json}");
        }
        Some(p) => {
            print!("{table}");
            write_out(p, &format!("{json}\n"))?;
        }
        None => print!("{table}"),
    }
    Ok(())
}

/// The progress of an evaluation on stderr (drawn when that is a
/// terminal): a bar of its work (B frames searched, or tables) and, once
/// 2 % of it is done, an estimate of the whole run's time when that is a
/// minute or more. A comparison draws one bar per set and source.
#[derive(Default)]
struct Bar {
    run: Mutex<Option<Run>>,
}

/// The bar of the evaluation under way.
struct Run {
    pb: indicatif::ProgressBar,
    start: Instant,
    estimated: bool,
    what: &'static str,
}

impl Bar {
    fn run(&self) -> MutexGuard<'_, Option<Run>> {
        self.run.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

impl Progress for Bar {
    fn start(&self, len: u64, what: &'static str) {
        let pb = indicatif::ProgressBar::new(len);
        pb.set_style(
            indicatif::ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} {per_sec} eta {eta}")
                .expect("template")
                .progress_chars("=> "),
        );
        pb.set_message(what);
        *self.run() = Some(Run { pb, start: Instant::now(), estimated: false, what });
    }

    #[allow(clippy::cast_precision_loss, reason = "counts of frames or tables, far below 2^52")]
    fn step(&self, n: u64) {
        let mut run = self.run();
        let Some(r) = run.as_mut() else { return };
        r.pb.inc(n);
        let (pos, len) = (r.pb.position(), r.pb.length().unwrap_or(0));
        let elapsed = r.start.elapsed().as_secs_f64();
        if r.estimated || pos == 0 || pos * 50 < len || elapsed < 1.0 {
            return;
        }
        r.estimated = true;
        let total_s = elapsed * len as f64 / pos as f64;
        if total_s >= 60.0 {
            r.pb.suspend(|| {
                eprintln!(
                    "evaluate: {len} {} to go through, about {:.0} min in all (the first {pos} took {elapsed:.0} s)",
                    r.what,
                    total_s / 60.0
                );
            });
        }
    }

    fn finish(&self) {
        if let Some(r) = self.run().take() {
            r.pb.finish_and_clear();
        }
    }
}

fn run() -> anyhow::Result<ExitCode> {
    let mut cli = Cli::parse();
    let (dataset, note) = donkit_dataset_tools::remote::local_dataset(
        &cli.dataset,
        donkit_dataset_tools::remote::Need::Listed,
        &donkit_fetch::CacheOptions::default(),
    )?;
    if let Some(note) = note {
        eprintln!("{note}");
    }
    cli.dataset = dataset;
    // Predictions and descriptor images may be in a bucket too.
    for dir in [&mut cli.pred, &mut cli.desc].into_iter().flatten() {
        let (local, note) = donkit_dataset_tools::remote::local_dir(dir, &donkit_fetch::CacheOptions::default())?;
        if let Some(note) = note {
            eprintln!("{note}");
        }
        *dir = local;
    }
    let patch = PatchSettings { radius: cli.patch_radius, strides: cli.patch_strides.clone() };
    let mut sources = Vec::new();
    if let Some(d) = &cli.pred {
        sources.push(Source::Predictions(d.clone()));
    }
    if let Some(d) = &cli.desc {
        sources.push(Source::Descriptors(d.clone()));
    }
    match cli.baseline.as_deref() {
        Some("patch") => sources.push(Source::Patch(patch.clone())),
        Some(b) => anyhow::bail!("--baseline {b}: the built-in baseline is `patch`"),
        None => {}
    }
    if let Some(seed) = cli.random {
        sources.push(Source::Random { seed });
    }
    if cli.truth {
        sources.push(Source::Truth);
    }
    let mut eval_sets = Vec::new();
    for s in &cli.set {
        let listed = EvalSet::parse_list(s)?;
        // `all`: the sets the dataset has.
        let listed = if s == "all" { sets::present(&cli.dataset, &listed)? } else { listed };
        for set in listed {
            if !eval_sets.contains(&set) {
                eval_sets.push(set);
            }
        }
    }
    let comparing = !cli.compare.is_empty() || cli.markdown.is_some() || eval_sets.len() > 1;
    let named: Vec<NamedSource> = if cli.compare.is_empty() {
        sources.iter().cloned().map(NamedSource::unnamed).collect()
    } else {
        anyhow::ensure!(
            sources.is_empty(),
            "--compare names every source: drop --pred, --desc, --baseline, --random and --truth"
        );
        cli.compare.iter().map(|c| NamedSource::parse(c, &patch)).collect::<Result<_, _>>()?
    };
    if named.len() != 1 && cli.compare.is_empty() {
        anyhow::bail!(
            "give exactly one of --pred, --desc, --baseline, --random, --truth ({} given), or several sources with --compare",
            named.len()
        );
    }
    let mut bins = MotionBins::default();
    if let Some(s) = &cli.twist_bins {
        bins.twist_deg = parse_edges("twist", s)?;
    }
    if let Some(s) = &cli.tilt_bins {
        bins.tilt_deg = parse_edges("tilt", s)?;
    }
    if let Some(s) = &cli.zoom_bins {
        bins.zoom = parse_edges("zoom", s)?;
    }
    let folds = (cli.val || !cli.fold.is_empty()).then(|| Selection::Folds {
        role: if cli.val { Role::Val } else { Role::Test },
        only: (!cli.fold.is_empty()).then(|| cli.fold.clone()),
    });
    anyhow::ensure!(
        folds.is_none() || eval_sets.is_empty() || eval_sets.contains(&EvalSet::Folds),
        "--fold/--val choose fold scenes: add --set folds, or drop them"
    );
    let selection = if !cli.scene.is_empty() {
        anyhow::ensure!(folds.is_none(), "--scene evaluates tables outside folds: drop --fold/--val");
        anyhow::ensure!(
            eval_sets.is_empty() && !comparing,
            "--scene picks tables by id: drop --set, --compare and --markdown"
        );
        Selection::Scenes(cli.scene.clone())
    } else if let Some(f) = folds {
        f
    } else if let [set] = eval_sets[..] {
        Selection::Set(set)
    } else {
        Selection::Auto
    };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(cli.threads.unwrap_or(0)).build()?;
    let bar = Bar::default();
    let progress: &dyn Progress = if cli.quiet { &NoProgress } else { &bar };
    if comparing {
        anyhow::ensure!(
            cli.plots.is_none() && cli.write_desc.is_none(),
            "--plots and --write-desc are for a single source and set: drop them with --compare, --markdown or several --set"
        );
        if eval_sets.is_empty() {
            eval_sets.push(EvalSet::Folds);
        }
        let base = EvalOptions {
            dataset: cli.dataset.clone(),
            selection,
            source: named[0].source.clone(),
            round_truth: cli.round,
            bins,
        };
        let cmp = pool.install(|| sets::compare_with(&base, &eval_sets, &named, progress))?;
        let md = cmp.markdown();
        emit(&md, &serde_json::to_string_pretty(&cmp)?, cli.json.as_deref())?;
        if let Some(p) = &cli.markdown {
            write_out(p, &md)?;
        }
        return Ok(ExitCode::SUCCESS);
    }
    let source = named.into_iter().next().expect("exactly one source").source;
    anyhow::ensure!(
        cli.write_desc.is_none() || matches!(source, Source::Patch(_)),
        "--write-desc needs --baseline patch"
    );
    let opts = EvalOptions { dataset: cli.dataset.clone(), selection, source, round_truth: cli.round, bins };
    let ev = pool.install(|| donkit_eval::evaluate_with(&opts, progress))?;
    emit(&ev.report.table(), &serde_json::to_string_pretty(&ev.report)?, cli.json.as_deref())?;
    if let (Some(dir), Source::Patch(s)) = (&cli.write_desc, &opts.source) {
        let mut seen = std::collections::BTreeSet::new();
        for sc in ev.report.scenes.iter().filter(|sc| seen.insert(sc.scene.clone())) {
            let n = pool.install(|| donkit_eval::write_patch_descriptors(&opts.dataset, &sc.scene, s, dir))?;
            eprintln!("wrote {n} descriptor images of {} into {}", sc.scene, dir.display());
        }
    }
    if let Some(dir) = &cli.plots {
        for p in donkit_eval::write_plots(&ev, dir)? {
            eprintln!("wrote {}", p.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
