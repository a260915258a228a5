//! MCAP metadata records: `scene` (who the file belongs to) and `recorder`
//! (how it was made), and scene ids.

use std::collections::BTreeMap;
use thiserror::Error;

/// Name of the metadata record that says which scene a file belongs to.
pub const SCENE_RECORD: &str = "scene";
/// Name of the recorder's own metadata record.
pub const RECORDER_RECORD: &str = "recorder";
/// Suffix of an MCAP file that is still being written (or was left by a
/// crash); it is renamed to drop the suffix when finished. Readers skip such
/// files.
pub const PARTIAL_SUFFIX: &str = ".part";
/// Extension of finished recordings.
pub const MCAP_EXTENSION: &str = "mcap";
/// Largest scene id length.
pub const SCENE_ID_MAX_LEN: usize = 64;

/// A bad scene record or id.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum MetaError {
    /// The id is not `[A-Za-z0-9_-]{1,64}`.
    #[error("scene id `{id}` is not [A-Za-z0-9_-]{{1,64}}")]
    BadSceneId {
        /// The id as given.
        id: String,
    },
    /// A key the record must have is missing.
    #[error("scene record: missing key `{key}`")]
    MissingKey {
        /// The key.
        key: &'static str,
    },
    /// A key has a value outside its domain.
    #[error("scene record: key `{key}` has value `{value}`, expected {expected}")]
    BadValue {
        /// The key.
        key: &'static str,
        /// The value.
        value: String,
        /// What was expected.
        expected: &'static str,
    },
}

/// A validated scene id: `[A-Za-z0-9_-]{1,64}`, safe in file names and
/// WebDataset keys (no dots).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct SceneId(String);

impl SceneId {
    /// Accept an id only if it is already valid.
    pub fn parse(id: &str) -> Result<Self, MetaError> {
        let ok = !id.is_empty()
            && id.len() <= SCENE_ID_MAX_LEN
            && id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if ok {
            Ok(Self(id.to_owned()))
        } else {
            Err(MetaError::BadSceneId { id: id.to_owned() })
        }
    }

    /// Make a valid id from any string: other characters become `_`, the
    /// result is cut to 64 bytes; an empty input is an error.
    pub fn sanitize(raw: &str) -> Result<Self, MetaError> {
        let s: String = raw
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() || c == '_' || c == '-' { c } else { '_' })
            .take(SCENE_ID_MAX_LEN)
            .collect();
        if s.is_empty() {
            return Err(MetaError::BadSceneId { id: raw.to_owned() });
        }
        Ok(Self(s))
    }

    /// The id.
    #[must_use]
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Display for SceneId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl TryFrom<String> for SceneId {
    type Error = MetaError;
    fn try_from(s: String) -> Result<Self, MetaError> {
        Self::parse(&s)
    }
}

impl From<SceneId> for String {
    fn from(s: SceneId) -> String {
        s.0
    }
}

/// What a scene holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SceneKind {
    /// Registered RGB-D sequences from a moving camera, with transforms.
    Sequence,
    /// Unordered RGB stills from the fixed camera.
    Stills,
}

impl SceneKind {
    /// The record value.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Sequence => "sequence",
            Self::Stills => "stills",
        }
    }
    /// Parse a record value.
    #[must_use]
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "sequence" => Some(Self::Sequence),
            "stills" => Some(Self::Stills),
            _ => None,
        }
    }
}

/// The camera motion an invariance recording varies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum InvarianceAxis {
    /// Rotation about the optical axis.
    Twist,
    /// Motion along the optical axis.
    Zoom,
    /// Tilting the optical axis.
    Tilt,
}

/// The role a scene plays in evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SceneRole {
    /// Enters the k-fold cross-validation (default).
    Fold,
    /// An invariance study recording.
    Invariance(InvarianceAxis),
    /// Novel objects (never trained on).
    Novel,
    /// Held out.
    Holdout,
}

impl SceneRole {
    /// The record value (`fold`, `invariance:twist`, …).
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Fold => "fold",
            Self::Invariance(InvarianceAxis::Twist) => "invariance:twist",
            Self::Invariance(InvarianceAxis::Zoom) => "invariance:zoom",
            Self::Invariance(InvarianceAxis::Tilt) => "invariance:tilt",
            Self::Novel => "novel",
            Self::Holdout => "holdout",
        }
    }
    /// Parse a record value.
    #[must_use]
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "fold" => Self::Fold,
            "invariance:twist" => Self::Invariance(InvarianceAxis::Twist),
            "invariance:zoom" => Self::Invariance(InvarianceAxis::Zoom),
            "invariance:tilt" => Self::Invariance(InvarianceAxis::Tilt),
            "novel" => Self::Novel,
            "holdout" => Self::Holdout,
            _ => return None,
        })
    }
}

impl serde::Serialize for SceneRole {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl<'de> serde::Deserialize<'de> for SceneRole {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Self::parse(&s).ok_or_else(|| {
            serde::de::Error::custom(format!(
                "role `{s}` (expected fold, invariance:<twist|zoom|tilt>, novel or holdout)"
            ))
        })
    }
}

/// The `scene` metadata record, written right after the MCAP header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SceneRecord {
    /// Scene id, shared by all parts.
    pub id: SceneId,
    /// Sequence or stills.
    pub kind: SceneKind,
    /// Part number when a scene is split over files (0, 1, …).
    pub part: u32,
    /// Evaluation role.
    pub role: SceneRole,
    /// Further keys (readers ignore keys they do not know).
    pub extra: BTreeMap<String, String>,
}

impl SceneRecord {
    /// A record with role `fold`, part 0 and no extra keys.
    #[must_use]
    pub fn new(id: SceneId, kind: SceneKind) -> Self {
        Self { id, kind, part: 0, role: SceneRole::Fold, extra: BTreeMap::new() }
    }

    /// The metadata map.
    #[must_use]
    pub fn to_map(&self) -> BTreeMap<String, String> {
        let mut m = self.extra.clone();
        m.insert("id".into(), self.id.to_string());
        m.insert("kind".into(), self.kind.as_str().into());
        m.insert("part".into(), self.part.to_string());
        m.insert("role".into(), self.role.as_str().into());
        m
    }

    /// Parse a metadata map; `role` defaults to `fold` and `part` to 0.
    pub fn from_map(m: &BTreeMap<String, String>) -> Result<Self, MetaError> {
        let id = m.get("id").ok_or(MetaError::MissingKey { key: "id" })?;
        let id = SceneId::parse(id)?;
        let kind_s = m.get("kind").ok_or(MetaError::MissingKey { key: "kind" })?;
        let kind = SceneKind::parse(kind_s).ok_or_else(|| MetaError::BadValue {
            key: "kind",
            value: kind_s.clone(),
            expected: "`sequence` or `stills`",
        })?;
        let part = match m.get("part") {
            None => 0,
            Some(p) => p.parse().map_err(|_| MetaError::BadValue {
                key: "part",
                value: p.clone(),
                expected: "a non-negative integer",
            })?,
        };
        let role = match m.get("role") {
            None => SceneRole::Fold,
            Some(r) => SceneRole::parse(r).ok_or_else(|| MetaError::BadValue {
                key: "role",
                value: r.clone(),
                expected: "fold, invariance:<twist|zoom|tilt>, novel or holdout",
            })?,
        };
        let extra = m
            .iter()
            .filter(|(k, _)| !matches!(k.as_str(), "id" | "kind" | "part" | "role"))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        Ok(Self { id, kind, part, role, extra })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_ids() {
        assert!(SceneId::parse("scene_01-a").is_ok());
        assert!(SceneId::parse("").is_err());
        assert!(SceneId::parse("a.b").is_err());
        assert!(SceneId::parse("../etc").is_err());
        assert!(SceneId::parse(&"a".repeat(65)).is_err());
        assert_eq!(SceneId::sanitize("../bin 3/é").unwrap().as_str(), "___bin_3__");
        assert_eq!(SceneId::sanitize(&"x".repeat(100)).unwrap().as_str().len(), 64);
        assert!(SceneId::sanitize("").is_err());
    }

    #[test]
    fn scene_record_roundtrip_keeps_unknown_keys() {
        let mut r = SceneRecord::new(SceneId::parse("s1").unwrap(), SceneKind::Stills);
        r.part = 3;
        r.role = SceneRole::Invariance(InvarianceAxis::Tilt);
        r.extra.insert("operator".into(), "kim".into());
        let m = r.to_map();
        assert_eq!(m["role"], "invariance:tilt");
        assert_eq!(SceneRecord::from_map(&m).unwrap(), r);
    }

    #[test]
    fn scene_record_errors() {
        let mut m = BTreeMap::new();
        m.insert("id".to_string(), "s".to_string());
        assert_eq!(SceneRecord::from_map(&m).unwrap_err(), MetaError::MissingKey { key: "kind" });
        m.insert("kind".into(), "video".into());
        assert!(matches!(SceneRecord::from_map(&m), Err(MetaError::BadValue { key: "kind", .. })));
        m.insert("kind".into(), "sequence".into());
        let r = SceneRecord::from_map(&m).unwrap();
        assert_eq!((r.part, r.role), (0, SceneRole::Fold));
    }
}
