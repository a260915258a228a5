//! JSON documents: how they are written (keys in a fixed order) and read
//! (typed, with the line and column of what is wrong).
//!
//! Every document except the manifest goes through `serde_json::Value`,
//! whose maps keep their keys in bytewise order: that is the byte layout of
//! format 2 (written with `json!` before this crate existed), and it keeps
//! the bytes independent of the order fields are declared in. The manifest
//! is written in declaration order.

use serde::de::DeserializeOwned;
use serde::Serialize;
use thiserror::Error;

/// A JSON document that does not parse as the format says.
#[derive(Debug, Clone, Error, PartialEq, Eq)]
#[error("line {line}, column {column}: {reason}")]
pub struct JsonError {
    /// 1-based line (0 when the error is not tied to a place).
    pub line: usize,
    /// 1-based column.
    pub column: usize,
    /// What is wrong.
    pub reason: String,
}

impl From<serde_json::Error> for JsonError {
    fn from(e: serde_json::Error) -> Self {
        // serde_json appends " at line L column C"; keep the reason alone.
        let full = e.to_string();
        let reason = full.rsplit_once(" at line ").map_or(full.as_str(), |(r, _)| r).to_owned();
        Self { line: e.line(), column: e.column(), reason }
    }
}

/// Parse a typed document. Unknown fields are ignored (readers of a
/// format version accept additions), except where a type says otherwise.
pub fn from_slice<T: DeserializeOwned>(b: &[u8]) -> Result<T, JsonError> {
    serde_json::from_slice(b).map_err(JsonError::from)
}

fn value<T: Serialize>(doc: &T) -> serde_json::Value {
    // The document types have string keys and no fallible Serialize impls,
    // so this cannot fail (NaN becomes null).
    serde_json::to_value(doc).expect("dataset documents serialize to JSON")
}

/// Compact bytes with keys in bytewise order at every level.
#[must_use]
pub fn to_sorted_vec<T: Serialize>(doc: &T) -> Vec<u8> {
    serde_json::to_vec(&value(doc)).expect("a JSON value serializes")
}

/// Pretty bytes (two-space indent) with keys in bytewise order at every level.
#[must_use]
pub fn to_sorted_vec_pretty<T: Serialize>(doc: &T) -> Vec<u8> {
    serde_json::to_vec_pretty(&value(doc)).expect("a JSON value serializes")
}

/// Compact bytes in declaration order (the settings in a scene's fingerprint).
#[must_use]
pub fn to_vec<T: Serialize>(doc: &T) -> Vec<u8> {
    serde_json::to_vec(doc).expect("dataset documents serialize to JSON")
}

/// Pretty bytes in declaration order (the manifest).
#[must_use]
pub fn to_vec_pretty<T: Serialize>(doc: &T) -> Vec<u8> {
    serde_json::to_vec_pretty(doc).expect("dataset documents serialize to JSON")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize, serde::Deserialize, Debug, PartialEq)]
    struct Doc {
        zeta: u32,
        alpha: Vec<f64>,
    }

    #[test]
    fn keys_are_sorted_and_errors_have_places() {
        let d = Doc { zeta: 1, alpha: vec![0.5] };
        assert_eq!(to_sorted_vec(&d), br#"{"alpha":[0.5],"zeta":1}"#);
        assert_eq!(from_slice::<Doc>(&to_sorted_vec(&d)).unwrap(), d);
        let e = from_slice::<Doc>(b"{\n  \"zeta\": \"x\"}").unwrap_err();
        assert_eq!((e.line, e.reason.starts_with("invalid type")), (2, true), "{e}");
    }
}
