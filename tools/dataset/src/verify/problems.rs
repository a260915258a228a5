//! What the checks find and count: each [`Problem`] (file, item, what),
//! the [`Problems`] collected so far, the [`Checked`] counts and the
//! [`Report`].

use serde::Serialize;

/// One thing wrong with a dataset.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Problem {
    /// The file, relative to the dataset (`manifest.json`, `shards/x-000000.tar`).
    pub file: String,
    /// What inside the file: a tar member, an array, a field, a fold (may be empty).
    pub item: String,
    /// What is wrong.
    pub what: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.item.is_empty() {
            write!(f, "{}: {}", self.file, self.what)
        } else {
            write!(f, "{}: {}: {}", self.file, self.item, self.what)
        }
    }
}

/// What was looked at.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Checked {
    /// Files hashed.
    pub files: u64,
    /// Bytes hashed.
    pub bytes: u64,
    /// Scenes in the manifest.
    pub scenes: u64,
    /// Shards read.
    pub shards: u64,
    /// Samples read.
    pub samples: u64,
    /// Pairs (`aug.json` entries) checked.
    pub pairs: u64,
    /// Valid correspondence rows checked.
    pub correspondences: u64,
    /// Match and geometric tables checked.
    pub tables: u64,
    /// Folds checked.
    pub folds: u64,
    /// Checks skipped and why (e.g. no folds.json because the dataset has no folds).
    pub skipped: Vec<String>,
}

/// The outcome of [`verify`](super::verify).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Report {
    /// The dataset directory.
    pub dataset: String,
    /// Everything wrong, in a fixed order (manifest, files, shards, tables, folds).
    pub problems: Vec<Problem>,
    /// What was checked.
    pub checked: Checked,
}

impl Report {
    /// True when nothing is wrong.
    #[must_use]
    pub fn is_clean(&self) -> bool {
        self.problems.is_empty()
    }

    /// Process exit status: 0 when clean, 1 when anything is wrong.
    #[must_use]
    pub fn exit_status(&self) -> u8 {
        u8::from(!self.is_clean())
    }

    /// The problems about one file.
    #[must_use]
    pub fn problems_of(&self, file: &str) -> Vec<&Problem> {
        self.problems.iter().filter(|p| p.file == file).collect()
    }

    /// A human-readable summary line.
    #[must_use]
    #[allow(clippy::cast_precision_loss, reason = "megabytes for display")]
    pub fn summary(&self) -> String {
        let c = &self.checked;
        format!(
            "{}: {} problem(s); checked {} files ({:.1} MB), {} scenes, {} shards, {} samples, {} pairs, \
             {} correspondences, {} tables, {} folds",
            self.dataset,
            self.problems.len(),
            c.files,
            c.bytes as f64 / 1e6,
            c.scenes,
            c.shards,
            c.samples,
            c.pairs,
            c.correspondences,
            c.tables,
            c.folds
        )
    }
}

/// Problems found so far.
pub struct Problems(pub Vec<Problem>);

impl Problems {
    /// Note a problem.
    pub fn add(&mut self, file: &str, item: impl Into<String>, what: impl Into<String>) {
        self.0.push(Problem { file: file.to_owned(), item: item.into(), what: what.into() });
    }
}
