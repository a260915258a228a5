//! One consumer's epoch: its slice of the plan, read shard member by
//! member, shuffled within a bounded buffer, each pair rendered by the
//! renderer of `preprocess --render-views`.
//!
//! Memory is bounded by the buffer: at most `buffer` frames (each its
//! colour and the renderer's atlas) for synthetic pairs, and a cache of
//! `buffer` decoded frames for geometric pairs.

use crate::plan::{buffer_rng, FrameRef, Kind, Plan, Split, Unit};
use donkit_fetch::{CacheOptions, FetchError, RemoteDataset};
use donkit_format::layout::{member, member_name};
use donkit_format::npy::{parse_npy, Dtype};
use donkit_format::params::PairParams;
use donkit_format::read::{Dataset, ReadError, Shard};
use donkit_format::sample::aug_from_json;
use donkit_format::settings::{AugSettings, ShardSettings};
use donkit_format::tables::{AugmentedGeometricTable, GeometricTable};
use donkit_views::aug::{sample_pair, ViewGeometry, ViewParams};
use donkit_views::render::ViewRenderer;
use donkit_views::rng::PairRng;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};

/// How a stream is set up.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamOptions {
    /// Synthetic or geometric pairs.
    pub kind: Kind,
    /// Which part of the dataset.
    pub split: Split,
    /// Output size `[H, W]` of synthetic views (None: as stored).
    pub size: Option<[u32; 2]>,
    /// Draw new pairs (synthetic, or augmented geometric) instead of
    /// replaying the stored ones.
    pub fresh: bool,
    /// Geometric pairs through augmented views (`geometric_aug/<scene>.npz`
    /// replayed, or fresh views of `geometric/<scene>.npz`).
    pub augmented: bool,
    /// Augmentation settings of the fresh draws that replace the dataset's,
    /// a JSON object of `AugSettings` fields (e.g. `{"jitter": [0.2, 0.2, 0.2, 0]}`).
    pub aug: Option<String>,
    /// Seed of the fresh draws and of the shuffling.
    pub seed: u64,
    /// Epoch.
    pub epoch: u64,
    /// Shuffle shards and within the buffer.
    pub shuffle: bool,
    /// Frames (synthetic) or pairs (geometric) in the shuffle buffer.
    pub buffer: usize,
    /// This rank and the number of ranks.
    pub rank: (usize, usize),
    /// This worker of the rank and the rank's number of workers.
    pub worker: (usize, usize),
    /// The local cache of a dataset given as a URL (None: the default
    /// root and budget, `donkit_fetch::CacheOptions::default`).
    pub cache: Option<CacheOptions>,
}

/// One item: two images and their correspondences.
#[derive(Debug, Clone, PartialEq)]
pub struct Item {
    /// First image, H×W×3.
    pub view1: Vec<u8>,
    /// Its size `[W, H]`.
    pub size1: [u32; 2],
    /// Second image.
    pub view2: Vec<u8>,
    /// Its size `[W, H]`.
    pub size2: [u32; 2],
    /// (N, 4) `u′, v′, u″, v″` idx pixels, NaN past `count`.
    pub corr: Vec<f32>,
    /// N.
    pub rows: usize,
    /// Valid rows.
    pub count: usize,
    /// Sample key (of A for a geometric pair).
    pub key: String,
    /// Key of B (geometric pairs; equal to `key` for synthetic ones).
    pub key_b: String,
    /// Scene.
    pub scene: String,
    /// Pair index: in the frame (synthetic) or in the scene's table (geometric).
    pub pair: usize,
    /// Frame indices of the two images.
    pub frames: [usize; 2],
}

/// Why an item cannot be made; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum StreamError {
    /// A dataset file is missing or damaged.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// A shard member that does not decode.
    #[error("{}: member `{member}`: {reason}", path.display())]
    Member {
        /// The shard.
        path: PathBuf,
        /// The member.
        member: String,
        /// What is wrong.
        reason: String,
    },
    /// A dataset given as a URL that cannot be fetched (the URL or the
    /// cache path in the message, with the store's reason).
    #[error("{reason}")]
    Fetch {
        /// The dataset as given.
        dataset: PathBuf,
        /// What failed (told in the message).
        reason: String,
    },
    /// Options that contradict the dataset.
    #[error("{}: {reason}", path.display())]
    Options {
        /// The dataset's manifest.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

impl StreamError {
    /// The file the error is about.
    #[must_use]
    pub fn path(&self) -> &Path {
        match self {
            Self::Read(e) => e.path(),
            Self::Member { path, .. } | Self::Options { path, .. } | Self::Fetch { dataset: path, .. } => path,
        }
    }
}

/// A frame read from its shard.
struct Loaded {
    frame: usize,
    width: u32,
    height: u32,
    /// The decoded frame, until its renderer is made.
    rgb: Vec<u8>,
    /// Stored pairs (replay).
    aug: Vec<PairParams>,
    /// Stored `corr.npy`, (P, N, 6).
    corr: Vec<f32>,
    renderer: Option<ViewRenderer>,
    /// Pairs not yet served.
    left: Vec<usize>,
}

/// One consumer's epoch.
pub struct Stream {
    ds: Dataset,
    /// The bucket the dataset is read from, its shards fetched on demand.
    remote: Option<RemoteDataset>,
    plan: Plan,
    settings: ShardSettings,
    pairs_per_frame: u32,
    opts: StreamOptions,
    aug: AugSettings,
    units: VecDeque<Unit>,
    rng: PairRng,
    shard: Option<Shard>,
    buffer: Vec<Loaded>,
    geo_buffer: Vec<Unit>,
    cache: VecDeque<(usize, u32, u32, Vec<u8>)>,
    /// The geometric tables last read (at most two: a buffer spans a boundary).
    tables: VecDeque<(usize, GeometricTable)>,
    /// The augmented geometric tables last read (replay).
    aug_tables: VecDeque<(usize, AugmentedGeometricTable)>,
    /// A renderer of a frame already served, reset for the next frame (its
    /// atlas buffers reused: no allocation, no page faults).
    spare: Option<ViewRenderer>,
}

/// `base` with the fields of the JSON object `changes` replaced, checked.
fn merged_aug(base: &AugSettings, changes: &str) -> Result<AugSettings, String> {
    let mut v = serde_json::to_value(base).map_err(|e| e.to_string())?;
    let serde_json::Value::Object(c) = serde_json::from_str(changes).map_err(|e| e.to_string())? else {
        return Err("not a JSON object".into());
    };
    if let serde_json::Value::Object(m) = &mut v {
        m.extend(c);
    }
    let aug: AugSettings = serde_json::from_value(v).map_err(|e| e.to_string())?;
    ShardSettings { aug: aug.clone(), ..ShardSettings::default() }.validate().map_err(|e| e.to_string())?;
    Ok(aug)
}

fn fetch_error(dataset: &Path, e: &FetchError) -> StreamError {
    StreamError::Fetch { dataset: dataset.to_owned(), reason: donkit_storage::error_chain(e) }
}

/// The dataset's local directory, and for a bucket's URL the dataset opened
/// through the cache (manifest and small files fetched now, shards when
/// read). A path, or a `file://` URL, is read where it is.
pub fn resolve(dataset: &Path, cache: Option<&CacheOptions>) -> Result<(PathBuf, Option<RemoteDataset>), StreamError> {
    let fail = |e: FetchError| fetch_error(dataset, &e);
    match donkit_storage::Location::from_path(dataset).map_err(|e| fail(e.into()))? {
        donkit_storage::Location::Local(p) => Ok((p, None)),
        donkit_storage::Location::Remote(remote) => {
            let default = CacheOptions::default();
            let r = RemoteDataset::open(&remote, cache.unwrap_or(&default)).map_err(fail)?;
            Ok((r.root(), Some(r)))
        }
    }
}

fn bad_member(shard: &Shard, name: &str, reason: String) -> StreamError {
    StreamError::Member { path: shard.path().to_owned(), member: name.to_owned(), reason }
}

impl Stream {
    /// Plan the epoch and take this consumer's slice; nothing is read yet
    /// beyond the manifest, the folds and the frame (and geometric) tables.
    pub fn new(root: &Path, opts: StreamOptions) -> Result<Self, StreamError> {
        let (root, remote) = resolve(root, opts.cache.as_ref())?;
        let ds = Dataset::open(&root)?;
        let manifest = ds.manifest()?;
        let options = |reason: String| StreamError::Options { path: ds.path(donkit_format::layout::MANIFEST), reason };
        for (what, (index, count)) in [("rank", opts.rank), ("worker", opts.worker)] {
            if count == 0 || index >= count {
                return Err(options(format!("{what} {index} of {count}: want 0 <= index < count")));
            }
        }
        if opts.kind == Kind::Geometric && opts.fresh && !opts.augmented {
            return Err(options(
                "fresh geometric draws are draws of augmented views: pass augmented=True (the correspondences are stored)"
                    .into(),
            ));
        }
        if opts.augmented && opts.kind != Kind::Geometric {
            return Err(options("augmented= is for geometric pairs; synthetic pairs are always augmented".into()));
        }
        let mut settings = manifest.settings.clone();
        // The samplers: the synthetic pairs', or for geometric pairs those of
        // `tables.augment` (the synthetic ranges with their probabilities).
        let base = if opts.augmented { settings.tables.augment.sampler(&settings.aug) } else { settings.aug.clone() };
        let mut aug = match &opts.aug {
            Some(_) if !opts.fresh => {
                return Err(options("aug= changes the fresh draws; stored pairs replay as they were drawn".into()));
            }
            Some(changes) => merged_aug(&base, changes).map_err(|e| options(format!("aug={changes}: {e}")))?,
            None => base,
        };
        if !opts.augmented {
            settings.aug = aug.clone();
        }
        if opts.fresh {
            if let Some(size) = opts.size {
                aug.size = Some(size);
            }
        }
        let plan = Plan::new(&ds, opts.kind, &opts.split)?;
        if opts.augmented && !opts.fresh {
            let listed: std::collections::BTreeSet<&str> = manifest.outputs.iter().map(|o| o.path.as_str()).collect();
            let rel = |t: &crate::plan::TableRef| donkit_format::layout::geometric_aug_table(&t.scene);
            if let Some(t) = plan.tables.iter().find(|t| !listed.contains(rel(t).as_str())) {
                return Err(options(format!(
                    "`{}` is not in the dataset (made with tables.augment.enabled = false): pass fresh=True to draw the views",
                    rel(t)
                )));
            }
        }
        let units = plan.slice(opts.seed, opts.epoch, opts.shuffle, opts.rank, opts.worker).into();
        let rng = buffer_rng(opts.seed, opts.epoch, opts.rank, opts.worker);
        Ok(Self {
            ds,
            remote,
            plan,
            settings,
            pairs_per_frame: manifest.pairs_per_frame,
            opts,
            aug,
            units,
            rng,
            shard: None,
            buffer: Vec::new(),
            geo_buffer: Vec::new(),
            cache: VecDeque::new(),
            tables: VecDeque::new(),
            aug_tables: VecDeque::new(),
            spare: None,
        })
    }

    /// Items this consumer serves in the epoch.
    #[must_use]
    pub fn len(&self) -> usize {
        match self.opts.kind {
            Kind::Synthetic => self.units.len() * self.pairs_per_frame as usize,
            Kind::Geometric => self.units.len(),
        }
    }

    /// True when nothing is left.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.units.is_empty() && self.buffer.is_empty() && self.geo_buffer.is_empty()
    }

    fn shard(&mut self, rel: &str) -> Result<&mut Shard, StreamError> {
        let path = self.ds.path(rel);
        if self.shard.as_ref().is_none_or(|s| s.path() != path) {
            self.shard = None; // its file handle closed before another is fetched
            self.shard = Some(match &self.remote {
                Some(r) => {
                    let (path, file) = r.file(rel).map_err(|e| fetch_error(&self.ds.path(rel), &e))?;
                    Shard::from_file(&path, file)?
                }
                None => Shard::open(&path)?,
            });
        }
        Ok(self.shard.as_mut().expect("just opened"))
    }

    /// Decode frame `f`'s colour: (width, height, rgb8).
    fn colour(&mut self, f: usize) -> Result<(u32, u32, Vec<u8>), StreamError> {
        let fr: FrameRef = self.plan.frames[f].clone();
        let shard = self.shard(&fr.shard)?;
        let png = member_name(&fr.key, member::RGB_PNG);
        let (name, bytes) = if let Some(b) = shard.read(&png)? {
            (png, b)
        } else {
            let jpg = member_name(&fr.key, member::RGB_JPG);
            let b = shard
                .read(&jpg)?
                .ok_or_else(|| bad_member(shard, &png, "no colour member (rgb.png or rgb.jpg)".into()))?;
            (jpg, b)
        };
        let img =
            image::load_from_memory(&bytes).map_err(|e| bad_member(shard, &name, format!("undecodable image: {e}")))?;
        let rgb = img.to_rgb8();
        Ok((rgb.width(), rgb.height(), rgb.into_raw()))
    }

    fn load(&mut self, f: usize) -> Result<Loaded, StreamError> {
        let (width, height, rgb) = self.colour(f)?;
        let key = self.plan.frames[f].key.clone();
        let p = self.pairs_per_frame as usize;
        let n = self.settings.correspondences;
        let (aug, corr) = if self.opts.fresh {
            (Vec::new(), Vec::new())
        } else {
            let shard = self.shard(&self.plan.frames[f].shard.clone())?;
            let aug_name = member_name(&key, member::AUG);
            let aug =
                aug_from_json(&shard.require(&aug_name)?).map_err(|e| bad_member(shard, &aug_name, e.to_string()))?;
            let corr_name = member_name(&key, member::CORR);
            let a = parse_npy(&shard.require(&corr_name)?).map_err(|e| bad_member(shard, &corr_name, e.to_string()))?;
            if a.dtype != Dtype::F32 || a.shape != [aug.len(), n, 6] {
                return Err(bad_member(
                    shard,
                    &corr_name,
                    format!(
                        "{:?} {:?}, want float32 ({}, {n}, 6) as aug.json has {} pairs",
                        a.dtype,
                        a.shape,
                        aug.len(),
                        aug.len()
                    ),
                ));
            }
            if aug.len() != p {
                return Err(bad_member(
                    shard,
                    &aug_name,
                    format!("{} pairs, the manifest says {p} per frame", aug.len()),
                ));
            }
            (aug, a.as_f32().unwrap_or_default())
        };
        Ok(Loaded { frame: f, width, height, rgb, aug, corr, renderer: None, left: (0..p).collect() })
    }

    fn pick(&mut self, n: usize) -> usize {
        if self.opts.shuffle && n > 1 {
            usize::try_from(self.rng.randint(0, i64::try_from(n).unwrap_or(i64::MAX))).unwrap_or(0)
        } else {
            0
        }
    }

    /// The next item, or None at the end of the epoch.
    pub fn next_item(&mut self) -> Result<Option<Item>, StreamError> {
        match self.opts.kind {
            Kind::Synthetic => self.next_synthetic(),
            Kind::Geometric => self.next_geometric(),
        }
    }

    fn next_synthetic(&mut self) -> Result<Option<Item>, StreamError> {
        let cap = if self.opts.shuffle { self.opts.buffer.max(1) } else { 1 };
        while self.buffer.len() < cap {
            let Some(Unit::Frame(f)) = self.units.pop_front() else { break };
            let l = self.load(f)?;
            self.buffer.push(l);
        }
        if self.buffer.is_empty() {
            return Ok(None);
        }
        let b = self.pick(self.buffer.len());
        let k = self.pick(self.buffer[b].left.len());
        let pair = self.buffer[b].left.remove(k);
        let item = self.render(b, pair)?;
        if self.buffer[b].left.is_empty() {
            let done = self.buffer.swap_remove(b);
            self.spare = done.renderer.or(self.spare.take());
        }
        Ok(Some(item))
    }

    fn render(&mut self, b: usize, pair: usize) -> Result<Item, StreamError> {
        let fr = self.plan.frames[self.buffer[b].frame].clone();
        let l = &mut self.buffer[b];
        let (w, h) = (l.width, l.height);
        let n = self.settings.correspondences;
        if l.renderer.is_none() {
            // The atlas is all the views need: the decoded frame goes.
            let rgb = std::mem::take(&mut l.rgb);
            l.renderer = Some(ViewRenderer::reuse(self.spare.take(), w, h, &rgb));
        }
        let renderer = l.renderer.as_ref().expect("just made");
        let manifest = || self.ds.path(donkit_format::layout::MANIFEST);
        let (v1, v2, g1, g2, corr, count) = if self.opts.fresh {
            let p = u32::try_from(pair).unwrap_or(u32::MAX);
            let mut rng = PairRng::fresh(self.opts.seed, self.opts.epoch, &fr.scene, &fr.hash, p);
            let s = sample_pair(&mut rng, &self.aug, w, h, n, self.settings.view_tries);
            let mut corr = vec![f32::NAN; n * 4];
            for (j, r) in s.corr.rows.iter().enumerate() {
                corr[j * 4..j * 4 + 4].copy_from_slice(&r[..4]);
            }
            let count = s.corr.rows.len();
            (s.view1, s.view2, s.geom1, s.geom2, corr, count)
        } else {
            let pp = &l.aug[pair];
            let geometry = |v, which: &str| {
                ViewGeometry::new(v, w, h).ok_or_else(|| StreamError::Member {
                    path: self.ds.path(&fr.shard),
                    member: member_name(&fr.key, member::AUG),
                    reason: format!("pair {pair}: {which} is not an invertible view"),
                })
            };
            let (g1, g2) = (geometry(&pp.view1, "view1")?, geometry(&pp.view2, "view2")?);
            if let Some([oh, ow]) = self.opts.size {
                if g1.output != [ow, oh] || g2.output != [ow, oh] {
                    return Err(StreamError::Options {
                        path: manifest(),
                        reason: format!(
                            "size ({oh}, {ow}) asked, but the stored views are ({}, {}); pass fresh=True to draw views of another size",
                            g1.output[1], g1.output[0]
                        ),
                    });
                }
            }
            let mut corr = vec![f32::NAN; n * 4];
            for j in 0..pp.count.min(n) {
                let r = &l.corr[(pair * n + j) * 6..(pair * n + j) * 6 + 4];
                corr[j * 4..j * 4 + 4].copy_from_slice(r);
            }
            (pp.view1.clone(), pp.view2.clone(), g1, g2, corr, pp.count.min(n))
        };
        // Each view into its own buffer: the Python side takes it over as the
        // array's memory, without a copy.
        let (mut view1, mut view2) = (Vec::new(), Vec::new());
        renderer.render_into(&v1.jitter, &g1, &mut view1);
        renderer.render_into(&v2.jitter, &g2, &mut view2);
        Ok(Item {
            view1,
            size1: g1.output,
            view2,
            size2: g2.output,
            corr,
            rows: n,
            count,
            key: fr.key.clone(),
            key_b: fr.key,
            scene: fr.scene,
            pair,
            frames: [fr.frame_index; 2],
        })
    }

    /// Frame `f`'s decoded colour, decoded once while it stays in the cache.
    fn cached(&mut self, f: usize) -> Result<&(usize, u32, u32, Vec<u8>), StreamError> {
        if !self.cache.iter().any(|c| c.0 == f) {
            let (w, h, rgb) = self.colour(f)?;
            if self.cache.len() >= self.opts.buffer.max(2) {
                self.cache.pop_front();
            }
            self.cache.push_back((f, w, h, rgb));
        }
        Ok(self.cache.iter().find(|c| c.0 == f).expect("just cached"))
    }

    /// Frame `f`'s size `(W, H)`.
    fn cached_size(&mut self, f: usize) -> Result<(u32, u32), StreamError> {
        self.cached(f).map(|c| (c.1, c.2))
    }

    /// Frame `f`'s colour, as an item's own buffer.
    fn cached_colour(&mut self, f: usize) -> Result<(u32, u32, Vec<u8>), StreamError> {
        self.cached(f).map(|(_, w, h, rgb)| (*w, *h, rgb.clone()))
    }

    /// Geometric table `t`, read once while its pairs are served.
    fn geometric_table(&mut self, t: usize) -> Result<&GeometricTable, StreamError> {
        if !self.tables.iter().any(|(i, _)| *i == t) {
            let table = self.ds.geometric_table(&self.plan.tables[t].rel)?;
            if table.frame_a != self.plan.tables[t].frame_a || table.frame_b != self.plan.tables[t].frame_b {
                return Err(StreamError::Options {
                    path: self.ds.path(&self.plan.tables[t].rel),
                    reason: "the table changed while it was being read".into(),
                });
            }
            if self.tables.len() >= 2 {
                self.tables.pop_front();
            }
            self.tables.push_back((t, table));
        }
        Ok(&self.tables.iter().find(|(i, _)| *i == t).expect("just read").1)
    }

    /// The augmented form of geometric table `t`, read once while its pairs are served.
    fn augmented_table(&mut self, t: usize) -> Result<&AugmentedGeometricTable, StreamError> {
        if !self.aug_tables.iter().any(|(i, _)| *i == t) {
            let rel = donkit_format::layout::geometric_aug_table(&self.plan.tables[t].scene);
            let table = self.ds.geometric_aug_table(&rel)?;
            if table.frame_a != self.plan.tables[t].frame_a || table.frame_b != self.plan.tables[t].frame_b {
                return Err(StreamError::Options {
                    path: self.ds.path(&rel),
                    reason: format!("its pairs are not those of `{}`", self.plan.tables[t].rel),
                });
            }
            if self.aug_tables.len() >= 2 {
                self.aug_tables.pop_front();
            }
            self.aug_tables.push_back((t, table));
        }
        Ok(&self.aug_tables.iter().find(|(i, _)| *i == t).expect("just read").1)
    }

    /// Render `view` of the colour of frame `f` (a renderer reused across frames).
    fn render_frame(&mut self, f: usize, view: &ViewParams, g: &ViewGeometry) -> Result<Vec<u8>, StreamError> {
        self.cached(f)?;
        let (_, w, h, rgb) = self.cache.iter().find(|c| c.0 == f).expect("just cached");
        let renderer = ViewRenderer::reuse(self.spare.take(), *w, *h, rgb);
        let mut out = Vec::new();
        renderer.render_into(&view.jitter, g, &mut out);
        self.spare = Some(renderer);
        Ok(out)
    }

    fn next_geometric(&mut self) -> Result<Option<Item>, StreamError> {
        let cap = if self.opts.shuffle { self.opts.buffer.max(1) } else { 1 };
        while self.geo_buffer.len() < cap {
            let Some(u) = self.units.pop_front() else { break };
            self.geo_buffer.push(u);
        }
        if self.geo_buffer.is_empty() {
            return Ok(None);
        }
        let b = self.pick(self.geo_buffer.len());
        let Unit::GeoPair { t, m } = self.geo_buffer.swap_remove(b) else {
            unreachable!("geometric plans hold pairs only")
        };
        let scene = self.plan.tables[t].scene.clone();
        let (fa, fb) = (self.plan.tables[t].frame_a[m], self.plan.tables[t].frame_b[m]);
        let frame = |f: i32| usize::try_from(f).ok().and_then(|f| self.plan.frame_of.get(&(scene.clone(), f)).copied());
        let (Some(ia), Some(ib)) = (frame(fa), frame(fb)) else { unreachable!("checked when the plan was made") };
        let (mut corr, n, count, views) = if self.opts.augmented && !self.opts.fresh {
            let a = self.augmented_table(t)?;
            let n = a.correspondences;
            let count = usize::try_from(a.count[m]).unwrap_or(0).min(n);
            let mut corr = vec![f32::NAN; n * 4];
            corr[..count * 4].copy_from_slice(&a.corr[m * n * 4..(m * n + count) * 4]);
            let p = &a.params[m];
            (corr, n, count, Some((p.view1.clone(), p.view2.clone())))
        } else {
            let table = self.geometric_table(t)?;
            let n = table.correspondences;
            let (uv_a, uv_b) = donkit_views::geoaug::pair_rows(table, m);
            let mut corr = vec![f32::NAN; n * 4];
            for (j, (a, b)) in uv_a.iter().zip(&uv_b).enumerate() {
                corr[j * 4..j * 4 + 4].copy_from_slice(&[a[0], a[1], b[0], b[1]]);
            }
            if self.opts.augmented {
                // Fresh views: deterministic in (seed, epoch, scene, pair).
                let (sa, sb) = (self.cached_size(ia)?, self.cached_size(ib)?);
                let mut rng = donkit_views::geoaug::pair_rng(self.opts.seed, &scene, m, Some(self.opts.epoch));
                let p = donkit_views::geoaug::augment_pair(
                    &mut rng,
                    &self.aug,
                    [sa.0, sa.1],
                    [sb.0, sb.1],
                    &uv_a,
                    &uv_b,
                    self.settings.view_tries,
                );
                corr.fill(f32::NAN);
                for (j, c) in p.corr.iter().enumerate() {
                    corr[j * 4..j * 4 + 4].copy_from_slice(c);
                }
                (corr, n, p.corr.len(), Some((p.view1, p.view2)))
            } else {
                (corr, n, uv_a.len(), None)
            }
        };
        let (view1, size1, view2, size2) = match views {
            None => {
                let (wa, ha, view1) = self.cached_colour(ia)?;
                let (wb, hb, view2) = self.cached_colour(ib)?;
                (view1, [wa, ha], view2, [wb, hb])
            }
            Some((v1, v2)) => {
                let (wa, ha) = self.cached_size(ia)?;
                let (wb, hb) = self.cached_size(ib)?;
                let rel = donkit_format::layout::geometric_aug_table(&scene);
                let geometry = |v: &ViewParams, (w, h): (u32, u32), which: &str| -> Result<ViewGeometry, StreamError> {
                    ViewGeometry::new(v, w, h).ok_or_else(|| StreamError::Member {
                        path: self.ds.path(&rel),
                        member: "aug".into(),
                        reason: format!("pair {m}: {which} is not an invertible view"),
                    })
                };
                let (g1, g2) = (geometry(&v1, (wa, ha), "view1")?, geometry(&v2, (wb, hb), "view2")?);
                if let Some([oh, ow]) = self.opts.size.filter(|_| !self.opts.fresh) {
                    if g1.output != [ow, oh] || g2.output != [ow, oh] {
                        return Err(StreamError::Options {
                            path: self.ds.path(&rel),
                            reason: format!(
                                "size ({oh}, {ow}) asked, but the stored views are ({}, {}); pass fresh=True to draw views of another size",
                                g1.output[1], g1.output[0]
                            ),
                        });
                    }
                }
                let view1 = self.render_frame(ia, &v1, &g1)?;
                let view2 = self.render_frame(ib, &v2, &g2)?;
                (view1, g1.output, view2, g2.output)
            }
        };
        corr.truncate(n * 4);
        let (a, b) = (&self.plan.frames[ia], &self.plan.frames[ib]);
        Ok(Some(Item {
            view1,
            size1,
            view2,
            size2,
            corr,
            rows: n,
            count,
            key: a.key.clone(),
            key_b: b.key.clone(),
            scene,
            pair: m,
            frames: [a.frame_index, b.frame_index],
        }))
    }
}
