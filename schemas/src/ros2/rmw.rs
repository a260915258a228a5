//! How ROS 2 reaches Zenoh (shared/design/ros2.md): rmw_zenoh's data keys,
//! attachments and liveliness tokens, and zenoh-bridge-ros2dds's keys and
//! tokens. Pure functions: parsing and formatting only.

use thiserror::Error;

/// A key or token that is not what the middleware writes.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum RmwError {
    /// Not an rmw_zenoh data key.
    #[error(
        "key `{key}` is not an rmw_zenoh data key (<domain>/<topic>/<pkg>::msg::dds_::<Type>_/RIHS01_<hash>): {reason}"
    )]
    Key {
        /// The key.
        key: String,
        /// What is wrong.
        reason: &'static str,
    },
    /// Not a liveliness token of the expected form.
    #[error("liveliness token `{token}`: {reason}")]
    Token {
        /// The token.
        token: String,
        /// What is wrong.
        reason: &'static str,
    },
    /// An attachment we cannot read.
    #[error("rmw_zenoh attachment of {len} bytes: {reason}")]
    Attachment {
        /// Its length.
        len: usize,
        /// What is wrong.
        reason: &'static str,
    },
}

/// `sensor_msgs::msg::dds_::Image_` → `sensor_msgs/msg/Image` (also the
/// `action` and `srv` interfaces: an action server's feedback topic is
/// `control_msgs::action::dds_::FollowJointTrajectory_FeedbackMessage_`).
#[must_use]
pub fn demangle_type(dds: &str) -> Option<String> {
    let mut parts = dds.split("::");
    let (pkg, kind, dds_, ty) = (parts.next()?, parts.next()?, parts.next()?, parts.next()?);
    if parts.next().is_some() || !matches!(kind, "msg" | "action" | "srv") || dds_ != "dds_" || pkg.is_empty() {
        return None;
    }
    let ty = ty.strip_suffix('_').filter(|t| !t.is_empty())?;
    Some(format!("{pkg}/{kind}/{ty}"))
}

/// `sensor_msgs/msg/Image` → `sensor_msgs::msg::dds_::Image_`.
#[must_use]
pub fn mangle_type(ty: &str) -> String {
    let parts: Vec<&str> = ty.split('/').collect();
    match parts.as_slice() {
        [pkg, kind, t] => format!("{pkg}::{kind}::dds_::{t}_"),
        [pkg, t] => format!("{pkg}::msg::dds_::{t}_"),
        _ => ty.replace('/', "::"),
    }
}

/// An rmw_zenoh data key, parsed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RmwKey {
    /// ROS domain id.
    pub domain: u32,
    /// ROS topic, with its leading `/` (`/camera/camera/color/image_raw`).
    pub topic: String,
    /// Type, `pkg/msg/Type`.
    pub ty: String,
    /// Type hash, `RIHS01_<64 hex>` (or what the publisher wrote).
    pub hash: String,
}

impl RmwKey {
    /// Parse `<domain>/<topic…>/<mangled type>/<hash>`.
    pub fn parse(key: &str) -> Result<Self, RmwError> {
        let bad = |reason| RmwError::Key { key: key.to_owned(), reason };
        let parts: Vec<&str> = key.split('/').collect();
        if parts.len() < 4 {
            return Err(bad("fewer than 4 chunks"));
        }
        let domain = parts[0].parse().map_err(|_| bad("the first chunk is not a domain id"))?;
        let hash = parts[parts.len() - 1];
        let ty = demangle_type(parts[parts.len() - 2])
            .ok_or_else(|| bad("the type chunk is not <pkg>::msg::dds_::<Type>_"))?;
        let topic = parts[1..parts.len() - 2].join("/");
        if topic.split('/').any(str::is_empty) {
            return Err(bad("empty topic chunk"));
        }
        Ok(Self { domain, topic: format!("/{topic}"), ty, hash: hash.to_owned() })
    }

    /// The key expression.
    #[must_use]
    pub fn to_key(&self) -> String {
        format!("{}/{}/{}/{}", self.domain, self.topic.trim_matches('/'), mangle_type(&self.ty), self.hash)
    }
}

/// The subscription key of `topic` (with or without its leading `/`) in
/// `domain`, any type: `<domain>/<topic>/*/*`; `None` topic: the whole domain.
#[must_use]
pub fn rmw_subscription_key(domain: u32, topic: Option<&str>) -> String {
    match topic {
        Some(t) => format!("{domain}/{}/*/*", t.trim_matches('/')),
        None => format!("{domain}/**"),
    }
}

/// The attachment rmw_zenoh puts on every sample (current format, 33 bytes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    /// Per-publisher sequence number, from 1.
    pub sequence: i64,
    /// Source timestamp, ns since the Unix epoch.
    pub source_timestamp_ns: i64,
    /// The publisher's GID.
    pub gid: [u8; 16],
}

impl Attachment {
    /// Parse: i64 LE sequence number, i64 LE source timestamp, a LEB128
    /// length (16), the GID.
    pub fn parse(b: &[u8]) -> Result<Self, RmwError> {
        let bad = |reason| RmwError::Attachment { len: b.len(), reason };
        if b.len() >= 4 && b[..4] == [0x0f, b's', b'e', b'q'] {
            return Err(bad("the labelled format of rmw_zenoh 0.2.0–0.2.3 (update the driver's rmw_zenoh)"));
        }
        if b.len() < 17 {
            return Err(bad("shorter than sequence number, timestamp and GID length"));
        }
        let sequence = i64::from_le_bytes(b[0..8].try_into().expect("8 bytes"));
        let source_timestamp_ns = i64::from_le_bytes(b[8..16].try_into().expect("8 bytes"));
        let n = usize::from(b[16]);
        if n & 0x80 != 0 || n != 16 {
            return Err(bad("the GID is not 16 bytes"));
        }
        let gid: [u8; 16] = b.get(17..33).ok_or_else(|| bad("the GID is cut short"))?.try_into().expect("16 bytes");
        Ok(Self { sequence, source_timestamp_ns, gid })
    }

    /// The 33 bytes.
    #[must_use]
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut v = Vec::with_capacity(33);
        v.extend_from_slice(&self.sequence.to_le_bytes());
        v.extend_from_slice(&self.source_timestamp_ns.to_le_bytes());
        v.push(16);
        v.extend_from_slice(&self.gid);
        v
    }
}

/// What a liveliness token announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EntityKind {
    /// `MP`.
    Publisher,
    /// `MS`.
    Subscriber,
}

/// A publisher or subscriber token of rmw_zenoh, parsed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RmwToken {
    /// `MP` or `MS`.
    pub kind: EntityKind,
    /// Domain.
    pub domain: u32,
    /// Topic with its leading `/`.
    pub topic: String,
    /// `pkg/msg/Type`.
    pub ty: String,
    /// Type hash.
    pub hash: String,
    /// The QoS field as written.
    pub qos: String,
}

fn demangle_name(s: &str) -> String {
    if s == "%" {
        String::new()
    } else {
        s.replace('%', "/")
    }
}

fn mangle_name(s: &str) -> String {
    if s.is_empty() {
        "%".into()
    } else {
        s.replace('/', "%")
    }
}

/// The liveliness key expression that covers every rmw_zenoh token of `domain`.
#[must_use]
pub fn rmw_tokens_key(domain: u32) -> String {
    format!("@ros2_lv/{domain}/**")
}

impl RmwToken {
    /// Parse `@ros2_lv/<domain>/<zid>/<node>/<entity>/<MP|MS>/<enclave>/<ns>/<name>/<topic>/<type>/<hash>/<qos>`;
    /// `Ok(None)` for the other entities (nodes, services).
    pub fn parse(token: &str) -> Result<Option<Self>, RmwError> {
        let bad = |reason| RmwError::Token { token: token.to_owned(), reason };
        let p: Vec<&str> = token.split('/').collect();
        if p.first() != Some(&"@ros2_lv") || p.len() < 6 {
            return Err(bad("not @ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/…"));
        }
        let kind = match p[5] {
            "MP" => EntityKind::Publisher,
            "MS" => EntityKind::Subscriber,
            "NN" | "SS" | "SC" => return Ok(None),
            _ => return Err(bad("unknown entity kind")),
        };
        if p.len() != 13 {
            return Err(bad("a publisher or subscriber token has 13 chunks"));
        }
        let domain = p[1].parse().map_err(|_| bad("the domain is not a number"))?;
        let ty = demangle_type(p[10]).ok_or_else(|| bad("the type is not <pkg>::msg::dds_::<Type>_"))?;
        let topic = demangle_name(p[9]);
        let topic = if topic.starts_with('/') { topic } else { format!("/{topic}") };
        Ok(Some(Self { kind, domain, topic, ty, hash: p[11].to_owned(), qos: p[12].to_owned() }))
    }

    /// The token of a subscriber (or publisher) `entity_id` of node `node`
    /// in session `zid`.
    #[must_use]
    pub fn to_key(&self, zid: &str, node: &str, entity_id: u64) -> String {
        let kind = match self.kind {
            EntityKind::Publisher => "MP",
            EntityKind::Subscriber => "MS",
        };
        format!(
            "@ros2_lv/{}/{zid}/0/{entity_id}/{kind}/%/%/{}/{}/{}/{}/{}",
            self.domain,
            mangle_name(node),
            mangle_name(&self.topic),
            mangle_type(&self.ty),
            self.hash,
            self.qos
        )
    }

    /// True when the QoS says transient local (durability 1).
    #[must_use]
    pub fn transient_local(&self) -> bool {
        self.qos.split(':').nth(1) == Some("1")
    }
}

/// QoS field of a reliable keep-last subscriber: volatile, or transient local.
#[must_use]
pub fn subscriber_qos(transient_local: bool, depth: u32) -> String {
    let durability = if transient_local { 1 } else { 2 };
    format!("1:{durability}:1,{depth}:,:,:,,")
}

/// A publisher token of zenoh-bridge-ros2dds, parsed: the Zenoh key its
/// data is published on and the ROS type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BridgeToken {
    /// The data key (the ROS name without its leading `/`).
    pub key: String,
    /// `pkg/msg/Type`.
    pub ty: String,
    /// The QoS field as written.
    pub qos: String,
}

/// The liveliness key expression of every bridge publisher token.
pub const BRIDGE_PUBLISHERS_KEY: &str = "@/*/@ros2_lv/MP/**";

impl BridgeToken {
    /// Parse `@/<zid>/@ros2_lv/MP/<key>/<type>/<qos>` ('/' in key and type written as '§').
    pub fn parse(token: &str) -> Result<Self, RmwError> {
        let bad = |reason| RmwError::Token { token: token.to_owned(), reason };
        let p: Vec<&str> = token.split('/').collect();
        if p.len() < 6 || p[0] != "@" || p[2] != "@ros2_lv" || p[3] != "MP" {
            return Err(bad("not @/<zid>/@ros2_lv/MP/<key>/<type>[/<qos>]"));
        }
        let key = p[4].replace('§', "/");
        let ty = p[5].replace('§', "/");
        if key.is_empty() || ty.split('/').count() != 3 {
            return Err(bad("the key or the type (pkg§msg§Type) is malformed"));
        }
        Ok(Self { key, ty, qos: p.get(6..).map(|q| q.join("/")).unwrap_or_default() })
    }

    /// The token as the bridge writes it, for bridge session `zid`.
    #[must_use]
    pub fn to_key(&self, zid: &str) -> String {
        let mut k = format!("@/{zid}/@ros2_lv/MP/{}/{}", self.key.replace('/', "§"), self.ty.replace('/', "§"));
        if !self.qos.is_empty() {
            k.push('/');
            k.push_str(&self.qos);
        }
        k
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HASH: &str = "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47";

    #[test]
    fn data_keys_roundtrip() {
        let key = format!("0/camera/camera/color/image_raw/sensor_msgs::msg::dds_::Image_/{HASH}");
        let k = RmwKey::parse(&key).unwrap();
        assert_eq!(
            (k.domain, k.topic.as_str(), k.ty.as_str()),
            (0, "/camera/camera/color/image_raw", "sensor_msgs/msg/Image")
        );
        assert_eq!(k.to_key(), key);
        assert_eq!(RmwKey::parse(&format!("3/tf/tf2_msgs::msg::dds_::TFMessage_/{HASH}")).unwrap().topic, "/tf");
        assert!(RmwKey::parse("0/tf/tf2_msgs/x").is_err());
        assert!(RmwKey::parse("x/tf/tf2_msgs::msg::dds_::TFMessage_/h").is_err());
        let fb = "control_msgs::action::dds_::FollowJointTrajectory_FeedbackMessage_";
        assert_eq!(demangle_type(fb).as_deref(), Some("control_msgs/action/FollowJointTrajectory_FeedbackMessage"));
        assert_eq!(mangle_type("control_msgs/action/FollowJointTrajectory_FeedbackMessage"), fb);
        assert_eq!(rmw_subscription_key(0, Some("/tf_static")), "0/tf_static/*/*");
    }

    #[test]
    fn attachments() {
        let a = Attachment { sequence: 42, source_timestamp_ns: 1_765_000_000_123_456_789, gid: [7; 16] };
        let b = a.to_bytes();
        assert_eq!(b.len(), 33);
        assert_eq!(b[16], 0x10);
        assert_eq!(Attachment::parse(&b).unwrap(), a);
        assert!(Attachment::parse(&b[..20]).is_err());
        let old = b"\x0fsequence_number";
        assert!(Attachment::parse(old).unwrap_err().to_string().contains("0.2.0"));
    }

    #[test]
    fn tokens_roundtrip() {
        let t = RmwToken {
            kind: EntityKind::Subscriber,
            domain: 0,
            topic: "/tf_static".into(),
            ty: "tf2_msgs/msg/TFMessage".into(),
            hash: HASH.into(),
            qos: subscriber_qos(true, 1),
        };
        let key = t.to_key("aabbcc", "donkit_recorder", 5);
        assert_eq!(
            key,
            format!("@ros2_lv/0/aabbcc/0/5/MS/%/%/donkit_recorder/%tf_static/tf2_msgs::msg::dds_::TFMessage_/{HASH}/1:1:1,1:,:,:,,")
        );
        assert_eq!(RmwToken::parse(&key).unwrap().unwrap(), t);
        assert!(t.transient_local());
        assert_eq!(RmwToken::parse("@ros2_lv/0/aa/0/0/NN/%/%/talker").unwrap(), None);
        assert!(RmwToken::parse("@ros2_lv/0/aa/0/1/MP/%/%/talker/%chatter").is_err());
        let b = BridgeToken {
            key: "camera/camera/color/image_raw".into(),
            ty: "sensor_msgs/msg/Image".into(),
            qos: ":2:1,5".into(),
        };
        let k = b.to_key("1234");
        assert_eq!(k, "@/1234/@ros2_lv/MP/camera§camera§color§image_raw/sensor_msgs§msg§Image/:2:1,5");
        assert_eq!(BridgeToken::parse(&k).unwrap(), b);
        assert!(BridgeToken::parse("@/1234/@ros2_lv/MS/x/y").is_err());
    }
}
