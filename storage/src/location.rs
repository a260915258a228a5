//! A location string: a local path, or an object-store URL.

use crate::error::StorageError;
use crate::remote::{Remote, Scheme};
use std::path::PathBuf;

/// Where recordings or a dataset are: a local directory or file, or a
/// prefix of a bucket.
#[derive(Debug, Clone)]
pub enum Location {
    /// A local path (a plain path, or `file:///abs/path`).
    Local(PathBuf),
    /// A prefix in an object store (`s3://`, `gs://`, `az://`).
    Remote(Remote),
}

/// The URL schemes served, and the store each is.
const SCHEMES: [(&str, Scheme); 6] = [
    ("s3", Scheme::S3),
    ("s3a", Scheme::S3),
    ("gs", Scheme::Gcs),
    ("az", Scheme::Azure),
    ("abfs", Scheme::Azure),
    ("abfss", Scheme::Azure),
];

/// The scheme of `s` (`"s3"` of `s3://b/p`) if it has the form of a URL.
fn scheme_of(s: &str) -> Option<&str> {
    let (scheme, _) = s.split_once("://")?;
    (!scheme.is_empty() && scheme.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'+' || b == b'-' || b == b'.'))
        .then_some(scheme)
}

type Settings = std::collections::BTreeMap<String, String>;

/// Settings per bucket (`s3://lab`), given by the program.
static BUCKETS: std::sync::Mutex<Vec<(String, Settings)>> = std::sync::Mutex::new(Vec::new());

/// `scheme://bucket` of a URL.
fn bucket_root(url: &str) -> Option<String> {
    let (scheme, rest) = url.split_once("://")?;
    let bucket = rest.split('/').next()?;
    Some(format!("{}://{bucket}", scheme.to_ascii_lowercase()))
}

/// Give every later URL of the bucket `root` (`s3://lab`) these settings
/// (object_store's keys: `aws_endpoint_url`, `aws_access_key_id`, …),
/// over the files and the environment: a program that reads a bucket's
/// endpoint and keys from its own settings file, and tests with a server
/// per bucket, use it. Replaces the bucket's earlier settings.
pub fn configure_bucket(root: &str, settings: Settings) {
    let Some(root) = bucket_root(root) else { return };
    let mut b = BUCKETS.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    b.retain(|(r, _)| *r != root);
    b.push((root, settings));
}

fn configured(url: &str) -> Option<Settings> {
    let root = bucket_root(url)?;
    let b = BUCKETS.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    b.iter().find(|(r, _)| *r == root).map(|(_, s)| s.clone())
}

/// True when `s` is a URL (has a `scheme://`), served or not.
#[must_use]
pub fn is_url(s: &str) -> bool {
    scheme_of(s).is_some()
}

impl Location {
    /// Parse a location: `s3://bucket/prefix`, `gs://…`, `az://container/…`,
    /// `file:///abs/path`, or a plain local path. A URL of another scheme
    /// is an error naming the ones served.
    pub fn parse(s: &str) -> Result<Self, StorageError> {
        Self::parse_with(s, &std::collections::BTreeMap::new())
    }

    /// [`parse`](Self::parse), with settings that override the files and
    /// the environment: `object_store`'s keys (`aws_endpoint_url`,
    /// `aws_access_key_id`, `aws_region`, …), as a settings file gives them.
    /// The settings of the bucket given with [`configure_bucket`] come
    /// first, then `options`.
    pub fn parse_with(s: &str, options: &std::collections::BTreeMap<String, String>) -> Result<Self, StorageError> {
        let Some(scheme) = scheme_of(s) else { return Ok(Self::Local(PathBuf::from(s))) };
        let bad = |reason: String| StorageError::BadUrl { url: s.to_owned(), reason };
        if scheme.eq_ignore_ascii_case("file") {
            let path = &s["file://".len()..];
            if !path.starts_with('/') {
                return Err(bad("a file:// URL takes an absolute path (file:///data/recordings)".into()));
            }
            return Ok(Self::Local(PathBuf::from(path)));
        }
        let Some(&(_, kind)) = SCHEMES.iter().find(|(name, _)| scheme.eq_ignore_ascii_case(name)) else {
            return Err(bad(format!(
                "the scheme {scheme}:// is not served (s3://, gs://, az://, file:// and local paths are)"
            )));
        };
        let mut merged = configured(s).unwrap_or_default();
        merged.extend(options.iter().map(|(k, v)| (k.clone(), v.clone())));
        Remote::open(s, kind, &merged).map(Self::Remote)
    }

    /// A path argument as a location: a URL it holds parsed, anything else
    /// (a plain path, one that is not UTF-8) the local path as it is.
    pub fn from_path(p: &std::path::Path) -> Result<Self, StorageError> {
        match p.to_str() {
            Some(s) if is_url(s) => Self::parse(s),
            _ => Ok(Self::Local(p.to_owned())),
        }
    }

    /// The location as given (a path or a URL), for messages.
    #[must_use]
    pub fn display(&self) -> String {
        match self {
            Self::Local(p) => p.display().to_string(),
            Self::Remote(r) => r.url(""),
        }
    }

    /// The remote, if this is one.
    #[must_use]
    pub fn remote(&self) -> Option<&Remote> {
        match self {
            Self::Local(_) => None,
            Self::Remote(r) => Some(r),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn paths_and_file_urls_are_local_and_unknown_schemes_are_refused() {
        assert!(
            matches!(Location::parse("data/recordings").unwrap(), Location::Local(p) if p == Path::new("data/recordings"))
        );
        assert!(matches!(Location::parse("/abs/x.mcap").unwrap(), Location::Local(p) if p == Path::new("/abs/x.mcap")));
        assert!(matches!(Location::parse("file:///data/r").unwrap(), Location::Local(p) if p == Path::new("/data/r")));
        let e = Location::parse("file://relative").unwrap_err().to_string();
        assert!(e.contains("absolute path"), "{e}");
        let e = Location::parse("ftp://host/x").unwrap_err().to_string();
        assert!(e.starts_with("ftp://host/x: ") && e.contains("ftp:// is not served"), "{e}");
        // A colon in a path is not a scheme.
        assert!(matches!(Location::parse("scene:1/x").unwrap(), Location::Local(_)));
        assert!(is_url("s3://b/p") && !is_url("/data/s3:/x"));
    }
}
