//! A prefix of a bucket and the operations on the objects under it.

use crate::config::s3_settings;
use crate::error::StorageError;
use crate::runtime::{block_on, install_crypto_provider, runtime};
use bytes::Bytes;
use futures_util::StreamExt as _;
use object_store::aws::{AmazonS3Builder, AmazonS3ConfigKey};
use object_store::azure::MicrosoftAzureBuilder;
use object_store::gcp::GoogleCloudStorageBuilder;
use object_store::path::Path as ObjPath;
use object_store::{
    Attribute, Attributes, GetOptions, GetRange, ObjectStore, ObjectStoreExt as _, PutMultipartOptions, PutOptions,
    PutPayload, RetryConfig, WriteMultipart,
};
use std::io::{Read as _, Write as _};
use std::path::Path;
use std::sync::Arc;

/// Size of a multipart upload's parts (S3's minimum is 5 MiB).
pub const PART_BYTES: usize = 8 << 20;

/// Parts of one upload in flight at once.
const PARTS_IN_FLIGHT: usize = 4;

/// The object metadata key under which uploads record their blake3
/// (`x-amz-meta-blake3` on S3).
pub const BLAKE3_METADATA: &str = "blake3";

/// The kind of store a URL names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scheme {
    /// Amazon S3 and S3-compatible stores (MinIO, Ceph RGW, Garage, …).
    S3,
    /// Google Cloud Storage.
    Gcs,
    /// Azure Blob Storage.
    Azure,
}

/// The size and blake3 (hex) of the bytes of a transfer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Transfer {
    /// Bytes.
    pub size: u64,
    /// blake3 of the bytes, lowercase hex.
    pub blake3: String,
}

/// What a listing or a HEAD says of an object.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ObjectInfo {
    /// The name under the remote's prefix (`scenes/a.mcap`).
    pub rel: String,
    /// Bytes.
    pub size: u64,
    /// The store's ETag, if it gives one.
    pub etag: Option<String>,
}

/// A prefix of a bucket (`s3://bucket/prefix`): objects are named
/// relative to it (`rel`), with `/` between parts.
#[derive(Clone)]
pub struct Remote {
    store: Arc<dyn ObjectStore>,
    /// `s3://bucket`, as given.
    root: String,
    /// The prefix, no leading or trailing `/`; may be empty.
    prefix: String,
}

impl std::fmt::Debug for Remote {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Remote").field("url", &self.url("")).finish_non_exhaustive()
    }
}

/// The client's retries: `max_attempts` attempts in all (the AWS tools'
/// setting: a bucket's settings, else `AWS_MAX_ATTEMPTS`, else
/// `max_attempts` of `~/.aws/config`; for GCS and Azure the bucket's
/// settings or `AWS_MAX_ATTEMPTS`), else object_store's default (10
/// retries with exponential backoff, for at most three minutes).
fn retry_config(settings: &std::collections::BTreeMap<String, String>) -> RetryConfig {
    let mut r = RetryConfig::default();
    let attempts = settings
        .get(crate::config::MAX_ATTEMPTS)
        .cloned()
        .or_else(|| std::env::var("AWS_MAX_ATTEMPTS").ok())
        .and_then(|v| v.trim().parse::<usize>().ok());
    if let Some(n) = attempts {
        r.max_retries = n.saturating_sub(1);
    }
    r
}

/// What makes two stores the same: process, kind, bucket, settings.
type StoreKey = (u32, String, String, std::collections::BTreeMap<String, String>);

/// The stores made in this process (a client each, its connections pooled).
static STORES: std::sync::Mutex<Vec<(StoreKey, Arc<dyn ObjectStore>)>> = std::sync::Mutex::new(Vec::new());

fn valid_prefix(url: &str, prefix: &str) -> Result<String, StorageError> {
    let prefix = prefix.trim_matches('/');
    if prefix.is_empty() {
        return Ok(String::new());
    }
    ObjPath::parse(prefix).map(|p| p.to_string()).map_err(|e| StorageError::BadUrl {
        url: url.to_owned(),
        reason: format!("the object prefix is not valid: {e}"),
    })
}

impl Remote {
    /// Set up the store of `url` (credentials and endpoint from the
    /// standard files and the environment; see the crate's doc).
    pub(crate) fn open(
        url: &str,
        kind: Scheme,
        options: &std::collections::BTreeMap<String, String>,
    ) -> Result<Self, StorageError> {
        let (scheme, rest) = url.split_once("://").expect("Location::parse gives URLs with a scheme");
        let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
        if bucket.is_empty() {
            return Err(StorageError::BadUrl { url: url.to_owned(), reason: "no bucket name after the scheme".into() });
        }
        let prefix = valid_prefix(url, prefix)?;
        install_crypto_provider();
        let mut settings = if kind == Scheme::S3 { s3_settings() } else { std::collections::BTreeMap::new() };
        settings.extend(options.iter().map(|(k, v)| (k.to_ascii_lowercase(), v.clone())));
        // One client per bucket and settings in a process (its connections
        // are pooled); a forked child makes its own.
        let cache_key = (std::process::id(), format!("{kind:?}"), bucket.to_owned(), settings.clone());
        let mut stores = STORES.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some((_, store)) = stores.iter().find(|(k, _)| *k == cache_key) {
            return Ok(Self { store: Arc::clone(store), root: format!("{scheme}://{bucket}"), prefix });
        }
        let config = |source| StorageError::Config { url: url.to_owned(), source: Box::new(source) };
        let retry = retry_config(&settings);
        let store: Arc<dyn ObjectStore> = match kind {
            Scheme::S3 => {
                let mut b = AmazonS3Builder::new();
                let mut plain_http = false;
                for (key, value) in settings {
                    if let Ok(k) = key.parse::<AmazonS3ConfigKey>() {
                        if k == AmazonS3ConfigKey::Endpoint {
                            plain_http = value.starts_with("http://");
                        }
                        b = b.with_config(k, value);
                    }
                }
                // An endpoint given as http:// (a store on the cell's own
                // network) is taken as given, as the AWS CLI does.
                b = b.with_allow_http(plain_http);
                Arc::new(b.with_bucket_name(bucket).with_retry(retry.clone()).build().map_err(config)?)
            }
            Scheme::Gcs => Arc::new(
                options
                    .iter()
                    .filter_map(|(k, v)| Some((k.parse().ok()?, v)))
                    .fold(GoogleCloudStorageBuilder::from_env(), |b, (k, v)| b.with_config(k, v))
                    .with_bucket_name(bucket)
                    .with_retry(retry.clone())
                    .build()
                    .map_err(config)?,
            ),
            Scheme::Azure => Arc::new(
                options
                    .iter()
                    .filter_map(|(k, v)| Some((k.parse().ok()?, v)))
                    .fold(MicrosoftAzureBuilder::from_env(), |b, (k, v)| b.with_config(k, v))
                    .with_container_name(bucket)
                    .with_retry(retry.clone())
                    .build()
                    .map_err(config)?,
            ),
        };
        stores.push((cache_key, Arc::clone(&store)));
        Ok(Self { store, root: format!("{scheme}://{bucket}"), prefix })
    }

    /// The URL of `rel` under this prefix (`""`: the prefix itself).
    #[must_use]
    pub fn url(&self, rel: &str) -> String {
        let key = self.key(rel);
        if key.is_empty() {
            self.root.clone()
        } else {
            format!("{}/{key}", self.root)
        }
    }

    /// The object key of `rel`.
    fn key(&self, rel: &str) -> String {
        let rel = rel.trim_matches('/');
        match (self.prefix.is_empty(), rel.is_empty()) {
            (true, _) => rel.to_owned(),
            (false, true) => self.prefix.clone(),
            (false, false) => format!("{}/{rel}", self.prefix),
        }
    }

    fn path(&self, rel: &str) -> Result<ObjPath, StorageError> {
        ObjPath::parse(self.key(rel))
            .map_err(|e| StorageError::BadUrl { url: self.url(rel), reason: format!("not a valid object name: {e}") })
    }

    /// The remote of the prefix `rel` under this one.
    pub fn child(&self, rel: &str) -> Result<Self, StorageError> {
        let url = self.url(rel);
        Ok(Self {
            store: Arc::clone(&self.store),
            root: self.root.clone(),
            prefix: valid_prefix(&url, &self.key(rel))?,
        })
    }

    /// Size and ETag of `rel` (an error if there is none).
    pub fn head(&self, rel: &str) -> Result<ObjectInfo, StorageError> {
        let path = self.path(rel)?;
        let m = block_on(self.store.head(&path)).map_err(|e| StorageError::from_store(self.url(rel), "head", e))?;
        Ok(ObjectInfo { rel: rel.to_owned(), size: m.size, etag: m.e_tag })
    }

    /// The whole of `rel` (for small objects: manifests, indexes, tables).
    pub fn get(&self, rel: &str) -> Result<Bytes, StorageError> {
        let path = self.path(rel)?;
        let url = self.url(rel);
        block_on(async {
            let r = self.store.get(&path).await.map_err(|e| StorageError::from_store(url.clone(), "get", e))?;
            r.bytes().await.map_err(|e| StorageError::from_store(url.clone(), "get", e))
        })
    }

    /// [`get`](Self::get), with `None` for a missing object.
    pub fn get_opt(&self, rel: &str) -> Result<Option<Bytes>, StorageError> {
        match self.get(rel) {
            Ok(b) => Ok(Some(b)),
            Err(e) if e.is_not_found() => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// Write `bytes` to `rel` in one request: the object appears whole or
    /// not at all.
    pub fn put(&self, rel: &str, bytes: Bytes) -> Result<Transfer, StorageError> {
        let path = self.path(rel)?;
        let t = Transfer { size: bytes.len() as u64, blake3: blake3::hash(&bytes).to_hex().to_string() };
        let opts = PutOptions { attributes: blake3_attribute(&t.blake3), ..PutOptions::default() };
        block_on(self.store.put_opts(&path, PutPayload::from_bytes(bytes), opts))
            .map_err(|e| StorageError::from_store(self.url(rel), "put", e))?;
        Ok(t)
    }

    /// Delete `rel` (a missing object is not an error).
    pub fn delete(&self, rel: &str) -> Result<(), StorageError> {
        let path = self.path(rel)?;
        match block_on(self.store.delete(&path)) {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(StorageError::from_store(self.url(rel), "delete", e)),
        }
    }

    /// Every object under `rel_prefix` (a directory-like prefix; `""` for
    /// all of this remote), sorted by name, names relative to this remote.
    pub fn list(&self, rel_prefix: &str) -> Result<Vec<ObjectInfo>, StorageError> {
        let base = self.key("");
        let prefix = self.key(rel_prefix);
        let path = if prefix.is_empty() { None } else { Some(self.path(rel_prefix)?) };
        let url = self.url(rel_prefix);
        let metas = block_on(async {
            let mut out = Vec::new();
            let mut s = self.store.list(path.as_ref());
            while let Some(m) = s.next().await {
                out.push(m.map_err(|e| StorageError::from_store(url.clone(), "list", e))?);
            }
            Ok::<_, StorageError>(out)
        })?;
        let mut out: Vec<ObjectInfo> = metas
            .into_iter()
            .map(|m| {
                let key = m.location.to_string();
                let rel = if base.is_empty() {
                    key
                } else {
                    key.strip_prefix(&base).map_or(key.clone(), |r| r.trim_start_matches('/').to_owned())
                };
                ObjectInfo { rel, size: m.size, etag: m.e_tag }
            })
            .collect();
        out.sort_by(|a, b| a.rel.cmp(&b.rel));
        Ok(out)
    }

    /// A reader of ranges of `rel`, pinned to the object as it is now (its
    /// ETag): a later change or deletion is an error of the next read.
    pub fn reader(&self, rel: &str) -> Result<ObjectReader, StorageError> {
        let info = self.head(rel)?;
        Ok(ObjectReader { path: self.path(rel)?, url: self.url(rel), remote: self.clone(), info })
    }

    /// A writer of `rel`: a multipart upload that the object appears
    /// whole at [`ObjectWriter::finish`], and never before.
    pub fn writer(&self, rel: &str) -> Result<ObjectWriter, StorageError> {
        ObjectWriter::start(self, rel, None)
    }

    /// Upload the local file `local` to `rel` (multipart, parts in
    /// parallel), then check the object's size; the transfer's blake3 is
    /// the file's, also kept in the object's metadata.
    pub fn upload_file(&self, local: &Path, rel: &str) -> Result<Transfer, StorageError> {
        let lerr = |source| StorageError::Local { path: local.to_owned(), op: "reading for upload", source };
        // The file's blake3 first (a local read), so that the object's
        // metadata carries it from the start.
        let (_, blake3) = hash_local(local)?;
        let mut f = std::fs::File::open(local).map_err(lerr)?;
        let mut w = ObjectWriter::start(self, rel, Some(&blake3))?;
        let mut buf = vec![0u8; PART_BYTES];
        loop {
            let n = f.read(&mut buf).map_err(lerr)?;
            if n == 0 {
                break;
            }
            w.write_all(&buf[..n]).map_err(|e| w.take_error(e))?;
        }
        let t = w.finish()?;
        if t.blake3 != blake3 {
            return Err(StorageError::Mismatch {
                url: self.url(rel),
                what: format!("{} changed while it was uploaded", local.display()),
            });
        }
        let size = self.head(rel)?.size;
        if size != t.size {
            return Err(StorageError::Mismatch {
                url: self.url(rel),
                what: format!("{size} bytes in the store after uploading {} bytes", t.size),
            });
        }
        Ok(t)
    }

    /// Read all of `rel`, streamed, calling `sink` with each piece; the
    /// object's size and blake3.
    fn stream(
        &self,
        rel: &str,
        mut sink: impl FnMut(&[u8]) -> Result<(), StorageError> + Send,
    ) -> Result<Transfer, StorageError> {
        let path = self.path(rel)?;
        let url = self.url(rel);
        block_on(async {
            let r = self.store.get(&path).await.map_err(|e| StorageError::from_store(url.clone(), "get", e))?;
            let mut h = blake3::Hasher::new();
            let mut size = 0u64;
            let mut s = r.into_stream();
            while let Some(piece) = s.next().await {
                let piece = piece.map_err(|e| StorageError::from_store(url.clone(), "get", e))?;
                h.update(&piece);
                size += piece.len() as u64;
                sink(&piece)?;
            }
            Ok(Transfer { size, blake3: h.finalize().to_hex().to_string() })
        })
    }

    /// Size and blake3 of `rel`, read through (bounded memory).
    pub fn hash(&self, rel: &str) -> Result<Transfer, StorageError> {
        self.stream(rel, |_| Ok(()))
    }

    /// Check that `rel` holds exactly the bytes of `expect`: its size, then
    /// its bytes read back through blake3.
    pub fn verify(&self, rel: &str, expect: &Transfer) -> Result<(), StorageError> {
        let size = self.head(rel)?.size;
        if size != expect.size {
            return Err(StorageError::Mismatch {
                url: self.url(rel),
                what: format!("{size} bytes in the store, {} expected", expect.size),
            });
        }
        let got = self.hash(rel)?;
        if got != *expect {
            return Err(StorageError::Mismatch {
                url: self.url(rel),
                what: format!("blake3 {} read back, {} expected", got.blake3, expect.blake3),
            });
        }
        Ok(())
    }

    /// Download `rel` to the local file `local` (written under a temporary
    /// name of this process and call, synced, renamed, so that processes
    /// fetching one file at once never mix bytes): size and blake3.
    pub fn download(&self, rel: &str, local: &Path) -> Result<Transfer, StorageError> {
        static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let mut tmp = local.as_os_str().to_owned();
        tmp.push(format!(".{}-{call}.part", std::process::id()));
        let tmp = std::path::PathBuf::from(tmp);
        let lerr = |op, source| StorageError::Local { path: local.to_owned(), op, source };
        if let Some(dir) = local.parent() {
            std::fs::create_dir_all(dir).map_err(|e| lerr("creating the directory", e))?;
        }
        let mut f = std::io::BufWriter::new(std::fs::File::create(&tmp).map_err(|e| lerr("creating", e))?);
        let t = self.stream(rel, |piece| f.write_all(piece).map_err(|e| lerr("writing", e)));
        let done = t.and_then(|t| {
            let f = f.into_inner().map_err(|e| lerr("writing", e.into_error()))?;
            f.sync_all().map_err(|e| lerr("syncing", e))?;
            std::fs::rename(&tmp, local).map_err(|e| lerr("renaming into place", e))?;
            Ok(t)
        });
        if done.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        done
    }
}

/// Size and blake3 of a local file, streamed.
pub fn hash_local(path: &Path) -> Result<(u64, String), StorageError> {
    let lerr = |source| StorageError::Local { path: path.to_owned(), op: "hashing", source };
    let mut f = std::fs::File::open(path).map_err(lerr)?;
    let mut h = blake3::Hasher::new();
    let size = std::io::copy(&mut f, &mut h).map_err(lerr)?;
    Ok((size, h.finalize().to_hex().to_string()))
}

fn blake3_attribute(hex: &str) -> Attributes {
    let mut a = Attributes::new();
    a.insert(Attribute::Metadata(BLAKE3_METADATA.into()), hex.to_owned().into());
    a
}

/// Ranged reads of one object, as it was when the reader was made.
#[derive(Debug, Clone)]
pub struct ObjectReader {
    remote: Remote,
    path: ObjPath,
    url: String,
    info: ObjectInfo,
}

impl ObjectReader {
    /// The object's size.
    #[must_use]
    pub fn len(&self) -> u64 {
        self.info.size
    }

    /// True for an empty object.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.info.size == 0
    }

    /// The object's URL.
    #[must_use]
    pub fn url(&self) -> &str {
        &self.url
    }

    /// `len` bytes at `offset`, in one ranged request (an error if the
    /// object changed or went since the reader was made).
    pub fn read_at(&self, offset: u64, len: u64) -> Result<Bytes, StorageError> {
        let size = self.info.size;
        if offset.checked_add(len).is_none_or(|end| end > size) {
            return Err(StorageError::OutOfRange { url: self.url.clone(), offset, len, size });
        }
        if len == 0 {
            return Ok(Bytes::new());
        }
        let opts = GetOptions {
            range: Some(GetRange::Bounded(offset..offset + len)),
            if_match: self.info.etag.clone(),
            ..GetOptions::default()
        };
        let url = &self.url;
        let got = block_on(async {
            let r = self.remote.store.get_opts(&self.path, opts).await?;
            r.bytes().await
        });
        match got {
            Ok(b) if b.len() as u64 == len => Ok(b),
            Ok(b) => Err(StorageError::Mismatch {
                url: url.clone(),
                what: format!("{} bytes came back for {len} asked at {offset}", b.len()),
            }),
            Err(object_store::Error::Precondition { .. }) => {
                Err(StorageError::Changed { url: url.clone(), etag: self.info.etag.clone().unwrap_or_default() })
            }
            Err(e) => Err(StorageError::from_store(url.clone(), "get", e)),
        }
    }
}

/// A multipart upload being written: parts go out while the caller writes
/// (at most a few in flight); the object appears at [`finish`](Self::finish).
/// Dropped unfinished, the upload is aborted and nothing appears.
pub struct ObjectWriter {
    upload: Option<WriteMultipart>,
    url: String,
    hasher: blake3::Hasher,
    size: u64,
    /// The store's error that failed a write, returned by `finish`.
    failed: Option<StorageError>,
}

impl ObjectWriter {
    fn start(remote: &Remote, rel: &str, blake3: Option<&str>) -> Result<Self, StorageError> {
        let path = remote.path(rel)?;
        let url = remote.url(rel);
        // The blake3, when known before the bytes, goes in the metadata;
        // the checksum of record is the caller's (manifests, the journal).
        let opts = PutMultipartOptions {
            attributes: blake3.map(blake3_attribute).unwrap_or_default(),
            ..PutMultipartOptions::default()
        };
        let upload = block_on(remote.store.put_multipart_opts(&path, opts))
            .map_err(|e| StorageError::from_store(url.clone(), "put", e))?;
        Ok(Self {
            upload: Some(WriteMultipart::new_with_chunk_size(upload, PART_BYTES)),
            url,
            hasher: blake3::Hasher::new(),
            size: 0,
            failed: None,
        })
    }

    /// The error that failed a write (the I/O error carries its text only).
    pub fn take_error(&mut self, e: std::io::Error) -> StorageError {
        self.failed.take().unwrap_or_else(|| StorageError::Local {
            path: std::path::PathBuf::from(&self.url),
            op: "writing the upload",
            source: e,
        })
    }

    /// Bytes written so far.
    #[must_use]
    pub fn size(&self) -> u64 {
        self.size
    }

    /// Send the last part and complete the upload: the object appears
    /// whole. Size and blake3 of what was written.
    pub fn finish(mut self) -> Result<Transfer, StorageError> {
        if let Some(e) = self.failed.take() {
            return Err(e);
        }
        let upload = self.upload.take().expect("finish is called once");
        let url = self.url.clone();
        block_on(upload.finish()).map_err(|e| StorageError::from_store(url, "put", e))?;
        Ok(Transfer { size: self.size, blake3: self.hasher.finalize().to_hex().to_string() })
    }
}

impl std::io::Write for ObjectWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let upload = self.upload.as_mut().expect("not finished");
        // Back-pressure: wait while the parts in flight are at the limit.
        if let Err(e) = block_on(upload.wait_for_capacity(PARTS_IN_FLIGHT)) {
            let msg = e.to_string();
            self.failed = Some(StorageError::from_store(self.url.clone(), "put", e));
            return Err(std::io::Error::other(msg));
        }
        // Parts are spawned on the storage runtime.
        let _enter = runtime().enter();
        upload.write(buf);
        self.hasher.update(buf);
        self.size += buf.len() as u64;
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for ObjectWriter {
    fn drop(&mut self) {
        if let Some(upload) = self.upload.take() {
            // Best effort: an upload left open is also removed by the
            // bucket's lifecycle rule for incomplete uploads.
            let _ = block_on(upload.abort());
        }
    }
}
