//! `preprocess`: recordings to training data.

use anyhow::Context;
use clap::{Parser, Subcommand};
use donkit_preprocess::dataset::publish::{
    merge_in_bucket, partition_to_bucket, run_to_bucket, PublishReport, WorkDir,
};
use donkit_preprocess::dataset::{merge, run as run_shard, run_partition, Manifest, Partition, RunOptions};
use donkit_preprocess::settings::{Pairs, ShardSettings};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(version, about = "Turn recordings into everything training needs")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Write shards with synthetic pairs, frame tables, the index and the manifest.
    Shard(Box<ShardArgs>),
    /// Check a recording's geometry before building tables: the camera–robot time offset and the
    /// hand-eye error, measured from depth, intrinsics and transforms alone.
    Doctor {
        /// Recordings: files or directories (repeatable).
        #[arg(long = "input", required = true)]
        inputs: Vec<PathBuf>,
        /// Write the report here: `report.json`, `summary.txt`, `<scene>-offset.png` and `<scene>-residual.png`.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Half the searched offset range, ms.
        #[arg(long, default_value_t = 150.0)]
        range_ms: f64,
        /// Colour and depth pair when their stamps differ by at most this (ms).
        #[arg(long)]
        depth_tolerance_ms: Option<f64>,
        /// The world frame of the transform tree (default: its single root).
        #[arg(long)]
        world_frame: Option<String>,
        /// The colour camera's exposure, ms, where known: the report gives each frame's motion
        /// blur (its image speed from the transforms times the exposure).
        #[arg(long, value_name = "MS")]
        exposure_ms: Option<f64>,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Merge the partitions of a `shard --partition I/N` run: writes the index, folds and manifest.
    Merge {
        /// The output directory (or object-store URL) the partitions wrote to.
        #[arg(long)]
        output: PathBuf,
        /// The local work directory of an object-store `--output` (default: a temporary one).
        #[arg(long, value_name = "DIR")]
        work: Option<PathBuf>,
        /// Print the summary as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Print sampled view parameters as JSON (for replays and golden fixtures).
    AugSample {
        /// Image width.
        #[arg(long, default_value_t = 640)]
        width: u32,
        /// Image height.
        #[arg(long, default_value_t = 480)]
        height: u32,
        /// Number of views.
        #[arg(long, default_value_t = 20)]
        n: u32,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output size HxW (default: the input size).
        #[arg(long)]
        size: Option<String>,
        /// The augmented geometric pairs' views instead (p = 0.5 per
        /// augmentation, `tables.augment`): views 1 and 2 of pairs 0, 1, …
        /// of scene `aug-sample`, from their own generators.
        #[arg(long)]
        geometric: bool,
    },
}

#[derive(clap::Args)]
#[allow(clippy::struct_excessive_bools, reason = "command-line flags")]
struct ShardArgs {
    /// Recordings: files or directories, or object-store URLs (`s3://bucket/prefix`, `gs://`,
    /// `az://`, `file://`) of files or prefixes (repeatable).
    #[arg(long, required = true)]
    input: Vec<PathBuf>,
    /// Output directory, or an object-store URL (`s3://bucket/prefix`): the dataset is written in a
    /// work directory, then sent, its manifest last.
    #[arg(long)]
    output: PathBuf,
    /// The local work directory of an object-store `--output` (kept, so that the next run reuses it
    /// without fetching; default: a temporary directory, removed after).
    #[arg(long, value_name = "DIR")]
    work: Option<PathBuf>,
    /// Settings as JSON (any subset of the manifest's `settings`); flags override it.
    #[arg(long)]
    settings: Option<PathBuf>,
    /// Seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Pairs per frame: a number, or `auto` (ceil(draws / training frames), capped).
    #[arg(long)]
    pairs: Option<String>,
    /// Cap of the automatic pairs per frame.
    #[arg(long)]
    max_pairs: Option<u32>,
    /// Correspondences per pair.
    #[arg(long)]
    correspondences: Option<usize>,
    /// Output size of the views, HxW (default: the input size).
    #[arg(long)]
    size: Option<String>,
    /// Samples per shard.
    #[arg(long)]
    samples_per_shard: Option<usize>,
    /// Render the views into the shards.
    #[arg(long)]
    render_views: bool,
    /// PNG encoding of rendered views: `fast` (compressed) or `stored` (4x cheaper, 3x larger).
    #[arg(long)]
    view_png: Option<String>,
    /// Probability of each augmentation (synthetic: 1.0; geometric baseline: 0.5).
    #[arg(long)]
    p: Option<f64>,
    /// Augment only view 2 (view 1 is the original): the method's `#v = 1`.
    #[arg(long)]
    one_view: bool,
    /// Probability of each augmentation of the augmented geometric pairs (default 0.5).
    #[arg(long, value_name = "P")]
    geometric_aug_p: Option<f64>,
    /// Augmented geometric pairs: augment only view 2 (of frame B).
    #[arg(long)]
    geometric_aug_one_view: bool,
    /// Do not write the augmented geometric pairs (`geometric_aug/`).
    #[arg(long)]
    no_geometric_aug: bool,
    /// k-fold splits over the scenes (writes folds.json).
    #[arg(long)]
    folds: Option<u32>,
    /// Scene map (TOML, `[[scene]]` tables with `input` and any of `id`, `kind`, `role`).
    #[arg(long, value_name = "FILE")]
    scenes: Option<PathBuf>,
    /// The colour image topic, for drivers whose topic names are not known.
    #[arg(long, value_name = "TOPIC")]
    color_topic: Option<String>,
    /// The depth topic (registered to the colour image, or registered into it as `--register-depth` decides).
    #[arg(long, value_name = "TOPIC")]
    depth_topic: Option<String>,
    /// Register depth into the colour camera: `auto` when the recording shows it is in the depth
    /// sensor's own frame, `always`, or `never`.
    #[arg(long, value_name = "auto|always|never")]
    register_depth: Option<String>,
    /// Metres per unit of 16UC1 and mono16 depth (default: the recording's `Depth Units`, else 0.001).
    #[arg(long, value_name = "METRES")]
    depth_unit_m: Option<f64>,
    /// The colour calibration topic (CameraInfo or CameraCalibration).
    #[arg(long, value_name = "TOPIC")]
    camera_info_topic: Option<String>,
    /// The camera's name in the dataset (default: the namespace of the colour topic).
    #[arg(long)]
    camera_name: Option<String>,
    /// A known camera–robot time offset, CAMERA=MS (repeatable): an image stamped t shows the
    /// robot's instant t − MS (`preprocess doctor` measures it).
    #[arg(long, value_name = "CAMERA=MS", allow_hyphen_values = true)]
    time_offset_ms: Vec<String>,
    /// Apply each sequence scene's time offset measured by the geometry check to its pose lookups.
    #[arg(long)]
    auto_time_offset: bool,
    /// Refuse a scene's geometric pairs and tables when the measured offset left unapplied would
    /// misplace them by more than this many pixels (default 1).
    #[arg(long, value_name = "PX")]
    max_offset_error_px: Option<f64>,
    /// Refuse a scene's geometric pairs and tables when the measured hand-eye error would misplace
    /// them by more than this many pixels (default 1).
    #[arg(long, value_name = "PX")]
    max_hand_eye_error_px: Option<f64>,
    /// Skip the geometry check (the time offset and hand-eye error measured before the tables).
    #[arg(long)]
    no_geometry_check: bool,
    /// Colour and depth pair when their stamps differ by at most this (ms; default 0: equal stamps).
    #[arg(long)]
    depth_tolerance_ms: Option<f64>,
    /// Process only partition I of N (0-based) for a batch scheduler; run `merge` when all are done.
    #[arg(long, value_name = "I/N")]
    partition: Option<Partition>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
}

fn settings(a: &ShardArgs) -> anyhow::Result<ShardSettings> {
    let mut s: ShardSettings = match &a.settings {
        Some(p) => serde_json::from_slice(&std::fs::read(p).with_context(|| format!("reading {}", p.display()))?)
            .with_context(|| format!("parsing {}", p.display()))?,
        None => ShardSettings::default(),
    };
    if let Some(x) = a.seed {
        s.seed = x;
    }
    if let Some(p) = &a.pairs {
        s.pairs =
            if p == "auto" { Pairs::Auto } else { Pairs::Fixed(p.parse().with_context(|| format!("--pairs `{p}`"))?) };
    }
    if let Some(x) = a.max_pairs {
        s.max_pairs = x;
    }
    if let Some(x) = a.correspondences {
        s.correspondences = x;
    }
    if let Some(sz) = &a.size {
        let (h, w) = sz.split_once('x').with_context(|| format!("--size `{sz}`: expected HxW"))?;
        s.aug.size = Some([h.parse()?, w.parse()?]);
    }
    if let Some(x) = a.samples_per_shard {
        s.samples_per_shard = x;
    }
    if a.render_views {
        s.render_views = true;
    }
    if let Some(v) = &a.view_png {
        s.view_png = match v.as_str() {
            "fast" => donkit_views::render::ViewPng::Fast,
            "stored" => donkit_views::render::ViewPng::Stored,
            _ => anyhow::bail!("--view-png `{v}`: expected fast or stored"),
        };
    }
    if let Some(p) = a.p {
        s.aug.p = [p; 4];
    }
    if let Some(p) = a.geometric_aug_p {
        s.tables.augment.p = [p; 4];
    }
    if a.geometric_aug_one_view {
        s.tables.augment.both_views = false;
    }
    if a.no_geometric_aug {
        s.tables.augment.enabled = false;
    }
    if a.one_view {
        s.aug.both_views = false;
    }
    if a.folds.is_some() {
        s.folds = a.folds;
    }
    if let Some(p) = &a.scenes {
        s.scene_map = Some(donkit_preprocess::scene::load_scene_map(p)?);
    }
    for (field, flag) in [
        (&mut s.topics.color, &a.color_topic),
        (&mut s.topics.depth, &a.depth_topic),
        (&mut s.topics.camera_info, &a.camera_info_topic),
        (&mut s.topics.camera, &a.camera_name),
    ] {
        if flag.is_some() {
            field.clone_from(flag);
        }
    }
    for t in &a.time_offset_ms {
        let (camera, ms) = t.split_once('=').with_context(|| format!("--time-offset-ms `{t}`: expected CAMERA=MS"))?;
        let ms: f64 = ms.trim().parse().with_context(|| format!("--time-offset-ms `{t}`: milliseconds"))?;
        s.time_offset_ms.insert(camera.trim().to_owned(), ms);
    }
    s.check.auto_time_offset |= a.auto_time_offset;
    s.check.enabled &= !a.no_geometry_check;
    if let Some(px) = a.max_offset_error_px {
        s.check.max_offset_error_px = px;
    }
    if let Some(px) = a.max_hand_eye_error_px {
        s.check.max_hand_eye_error_px = px;
    }
    if let Some(r) = &a.register_depth {
        s.depth.register = match r.as_str() {
            "auto" => donkit_preprocess::settings::RegisterDepth::Auto,
            "always" => donkit_preprocess::settings::RegisterDepth::Always,
            "never" => donkit_preprocess::settings::RegisterDepth::Never,
            other => anyhow::bail!("--register-depth `{other}`: expected auto, always or never"),
        };
    }
    if a.depth_unit_m.is_some() {
        s.depth.unit_m = a.depth_unit_m;
    }
    if let Some(ms) = a.depth_tolerance_ms {
        anyhow::ensure!(ms >= 0.0 && ms.is_finite(), "--depth-tolerance-ms {ms}: must be ≥ 0");
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, reason = "checked finite and ≥ 0 above")]
        {
            s.depth_tolerance_ns = (ms * 1e6).round() as u64;
        }
    }
    Ok(s)
}

/// A fresh scratch directory for the check's depth spill.
fn tempfile_dir() -> anyhow::Result<PathBuf> {
    let d = std::env::temp_dir().join(format!("donkit-doctor-{}", std::process::id()));
    std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
    Ok(d)
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Doctor { inputs, report, range_ms, depth_tolerance_ms, world_frame, exposure_ms, json } => {
            if let Some(e) = exposure_ms {
                anyhow::ensure!(e.is_finite() && e > 0.0, "--exposure-ms {e}: must be > 0");
            }
            anyhow::ensure!(range_ms.is_finite() && range_ms > 0.0, "--range-ms {range_ms}: must be > 0");
            let mut s = ShardSettings { world_frame, ..ShardSettings::default() };
            if let Some(ms) = depth_tolerance_ms {
                anyhow::ensure!(ms >= 0.0 && ms.is_finite(), "--depth-tolerance-ms {ms}: must be ≥ 0");
                #[allow(
                    clippy::cast_possible_truncation,
                    clippy::cast_sign_loss,
                    reason = "checked finite and ≥ 0 above"
                )]
                {
                    s.depth_tolerance_ns = (ms * 1e6).round() as u64;
                }
            }
            let work = tempfile_dir()?;
            let search = donkit_preprocess::doctor::offset::OffsetSearch { range_ms, ..Default::default() };
            let checks = donkit_preprocess::doctor::check(&inputs, &s, &work, &search);
            let _ = std::fs::remove_dir_all(&work);
            let checks = checks?;
            let doc = donkit_preprocess::doctor::report::to_json(&checks, exposure_ms);
            let text = donkit_preprocess::doctor::report::summary(&checks, exposure_ms);
            if let Some(dir) = &report {
                std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
                let write = |name: &str, bytes: &[u8]| {
                    let p = dir.join(name);
                    std::fs::write(&p, bytes).with_context(|| format!("writing {}", p.display()))
                };
                write("report.json", serde_json::to_string_pretty(&doc)?.as_bytes())?;
                write("summary.txt", text.as_bytes())?;
                for c in &checks {
                    if let Ok(e) = &c.time_offset {
                        write(
                            &format!("{}-offset.png", c.scene),
                            &donkit_preprocess::doctor::report::curve_png(&e.curve, e.offset_ms),
                        )?;
                    }
                    if let (Some(b), Some(a)) = (&c.before, &c.after) {
                        write(
                            &format!("{}-residual.png", c.scene),
                            &donkit_preprocess::doctor::report::residual_png(b, a),
                        )?;
                    }
                }
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&doc)?);
            } else {
                print!("{text}");
            }
            Ok(ExitCode::SUCCESS)
        }
        Cmd::AugSample { width, height, n, seed, size, geometric } => {
            let mut aug = donkit_views::aug::AugSettings::default();
            if let Some(sz) = size {
                let (h, w) = sz.split_once('x').with_context(|| format!("--size `{sz}`: expected HxW"))?;
                aug.size = Some([h.parse()?, w.parse()?]);
            }
            let case = |view| serde_json::json!({ "width": width, "height": height, "view": view });
            let cases: Vec<serde_json::Value> = if geometric {
                let sampler = donkit_format::settings::GeometricAugSettings::default().sampler(&aug);
                (0..n.div_ceil(2) as usize)
                    .flat_map(|pair| {
                        let mut rng = donkit_views::geoaug::pair_rng(seed, "aug-sample", pair, None);
                        let p = donkit_views::geoaug::augment_pair(
                            &mut rng,
                            &sampler,
                            [width, height],
                            [width, height],
                            &[],
                            &[],
                            1,
                        );
                        [case(p.view1), case(p.view2)]
                    })
                    .take(n as usize)
                    .collect()
            } else {
                (0..n)
                    .map(|i| {
                        let mut rng = donkit_views::rng::PairRng::new(seed, "aug-sample", &[0u8; 32], i);
                        case(donkit_views::aug::sample_view(&mut rng, &aug, width, height))
                    })
                    .collect()
            };
            println!("{}", serde_json::to_string_pretty(&cases)?);
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Shard(a) => {
            if let Some(t) = a.threads {
                rayon::ThreadPoolBuilder::new().num_threads(t).build_global().context("thread pool")?;
            }
            let bucket = remote_of(&a.output)?;
            let work = bucket.as_ref().map(|_| WorkDir::new(a.work.as_deref())).transpose()?;
            let opts = RunOptions {
                inputs: a.input.clone(),
                output: work.as_ref().map_or_else(|| local_of(&a.output), |w| w.path().to_owned()),
                settings: settings(&a)?,
                progress: !a.quiet && std::io::stderr().is_terminal(),
            };
            let t0 = std::time::Instant::now();
            if let Some(part) = a.partition {
                let (r, sent) = match &bucket {
                    Some(remote) => {
                        let (r, sent) = partition_to_bucket(&opts, part, remote)?;
                        (r, Some(sent))
                    }
                    None => (run_partition(&opts, part)?, None),
                };
                if let Some(sent) = &sent {
                    eprintln!("{}", sent_line(sent, &a.output));
                }
                let line = serde_json::json!({
                    "partition": format!("{}/{}", part.index, part.count),
                    "units_total": r.units_total, "units_owned": r.units_owned, "units_reused": r.units_reused,
                    "frames": r.frames, "seconds": t0.elapsed().as_secs_f64(),
                });
                if a.json {
                    println!("{}", serde_json::to_string_pretty(&line)?);
                } else {
                    println!(
                        "partition {}/{}: {} of {} units ({} reused), {} frames in {:.1} s; run `preprocess merge --output {}` when all partitions are done",
                        part.index, part.count, r.units_owned, r.units_total, r.units_reused, r.frames,
                        t0.elapsed().as_secs_f64(), a.output.display()
                    );
                }
                return Ok(ExitCode::SUCCESS);
            }
            let m = match &bucket {
                Some(remote) => {
                    let (m, sent) = run_to_bucket(&opts, remote)?;
                    eprintln!("{}", sent_line(&sent, &a.output));
                    m
                }
                None => run_shard(&opts)?,
            };
            summary(&m, &a.output, a.json, t0)?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Merge { output, work, json } => {
            let t0 = std::time::Instant::now();
            let m = match remote_of(&output)? {
                Some(remote) => {
                    let work = WorkDir::new(work.as_deref())?;
                    let (m, sent) = merge_in_bucket(work.path(), &remote)?;
                    eprintln!("{}", sent_line(&sent, &output));
                    m
                }
                None => merge(&local_of(&output))?,
            };
            summary(&m, &output, json, t0)?;
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn summary(m: &Manifest, output: &std::path::Path, json: bool, t0: std::time::Instant) -> anyhow::Result<()> {
    for w in &m.warnings {
        eprintln!("warning: {}: {}", w.file, w.message);
    }
    if json {
        let summary = serde_json::json!({
            "output": output,
            "seconds": t0.elapsed().as_secs_f64(),
            "pairs_per_frame": m.pairs_per_frame,
            "counts": m.counts,
            "scenes": m.scenes.iter().map(|e| serde_json::json!({
                "id": e.id, "kind": e.kind, "role": e.role, "frames": e.frames, "duplicates": e.duplicates,
                "pairs": e.pairs, "shortfalls": e.shortfalls, "shards": e.shards.len(), "reused": e.reused,
                "no_pose": e.no_pose, "table_frames": e.table_frames, "left_out": e.left_out,
                "geometric_pairs": table_pairs(e, "geometric"), "match_pairs": table_pairs(e, "matches"),
            })).collect::<Vec<_>>(),
            "warnings": m.warnings,
        });
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!(
            "{:<14} {:>9} {:>7} {:>6} {:>8} {:>7} {:>6} {:>6} {:>6}",
            "scene", "kind", "frames", "dups", "pairs", "short", "shards", "geo", "match"
        );
        for e in &m.scenes {
            println!(
                "{:<14} {:>9} {:>7} {:>6} {:>8} {:>7} {:>6} {:>6} {:>6}{}",
                e.id,
                e.kind.as_str(),
                e.frames,
                e.duplicates,
                e.pairs,
                e.shortfalls,
                e.shards.len(),
                table_pairs(e, "geometric").map_or_else(|| "-".into(), |n| n.to_string()),
                table_pairs(e, "matches").map_or_else(|| "-".into(), |n| n.to_string()),
                if e.reused { "  (reused)" } else { "" }
            );
        }
        println!(
            "{} frames, {} pairs ({} per frame), {} shards -> {} in {:.1} s",
            m.counts["frames"],
            m.counts["pairs"],
            m.pairs_per_frame,
            m.counts["shards"],
            output.display(),
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

/// The bucket of an object-store URL (`None` for a local path).
fn remote_of(p: &std::path::Path) -> anyhow::Result<Option<donkit_storage::Remote>> {
    Ok(donkit_storage::Location::from_path(p)?.remote().cloned())
}

/// A local path, with `file://` taken off.
fn local_of(p: &std::path::Path) -> PathBuf {
    match donkit_storage::Location::from_path(p) {
        Ok(donkit_storage::Location::Local(l)) => l,
        _ => p.to_owned(),
    }
}

fn sent_line(r: &PublishReport, to: &std::path::Path) -> String {
    format!(
        "sent {} files ({} MB) to {}; {} already there; {} removed",
        r.uploaded,
        r.uploaded_bytes.div_ceil(1_000_000),
        to.display(),
        r.unchanged,
        r.removed
    )
}

fn table_pairs(e: &donkit_preprocess::dataset::SceneEntry, which: &str) -> Option<u64> {
    let u = e.units.iter().find(|u| u.unit == "tables")?;
    if which == "geometric" { u.geometric.as_ref() } else { u.matches.as_ref() }.map(|t| t.pairs)
}

fn main() -> ExitCode {
    match run() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("preprocess: error: {}", donkit_storage::error_chain(e.as_ref()));
            ExitCode::from(1)
        }
    }
}
