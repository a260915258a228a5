//! The `[live]` settings of the recorder: where the live view listens, how
//! images are thinned out for it, and the limits every client is held to.
//! Parsed and checked whether or not the recorder was built with the `live`
//! feature, so that a settings file means the same on every build.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::net::SocketAddr;

/// Overrides for one topic (keyed by MCAP topic, e.g. `/wrist_camera/color/image`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LiveTopic {
    /// Send this topic to the live view at all.
    pub enabled: bool,
    /// Images per second at most (0 = every image).
    pub rate_hz: Option<f64>,
    /// Widest image sent, pixels (0 = full size).
    pub max_width: Option<u32>,
}

impl Default for LiveTopic {
    fn default() -> Self {
        Self { enabled: true, rate_hz: None, max_width: None }
    }
}

/// Settings of the live view (`[live]` in the recorder's TOML, `--live ADDR`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LiveSettings {
    /// Serve the live view (off by default).
    pub enabled: bool,
    /// Address the Foxglove WebSocket clients connect to. Loopback by
    /// default: the protocol has no authentication, so a cell network
    /// address is an explicit choice.
    pub addr: String,
    /// Images per second per topic sent to the live view (0 = every image).
    pub image_rate_hz: f64,
    /// Images wider than this are subsampled by a whole factor to at most
    /// this width, pixels (0 = full size). Calibrations next to such an
    /// image are scaled with it.
    pub image_max_width: u32,
    /// Per-topic overrides.
    pub topics: BTreeMap<String, LiveTopic>,
    /// The live path's own queue, bytes. When it is full the live view's
    /// frames are dropped; the recording's queue never sees it.
    pub queue_bytes: u64,
    /// Messages buffered per client; past it the client's oldest are dropped.
    pub client_backlog: usize,
    /// Clients connected at once; more are refused with HTTP 503.
    pub max_clients: usize,
    /// A client that takes no bytes for this long is cut off, milliseconds.
    pub stall_timeout_ms: u64,
    /// A client must finish the WebSocket handshake within this, milliseconds.
    pub handshake_timeout_ms: u64,
    /// What a client may send us, bytes per second (a Foxglove client sends
    /// a few subscribe messages); past the burst it is cut off.
    pub client_inbound_bytes_per_s: u64,
    /// Burst allowance of the inbound limit, bytes.
    pub client_inbound_burst_bytes: u64,
    /// Publish the recorder's status on the live view this often, milliseconds.
    pub status_interval_ms: u64,
}

impl Default for LiveSettings {
    fn default() -> Self {
        Self {
            enabled: false,
            addr: "127.0.0.1:8765".into(),
            image_rate_hz: 5.0,
            image_max_width: 640,
            topics: BTreeMap::new(),
            queue_bytes: 32 << 20,
            client_backlog: 64,
            max_clients: 4,
            stall_timeout_ms: 5000,
            handshake_timeout_ms: 5000,
            client_inbound_bytes_per_s: 64 << 10,
            client_inbound_burst_bytes: 1 << 20,
            status_interval_ms: 500,
        }
    }
}

/// What the live view does with one topic.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TopicPlan {
    /// Sent at all.
    pub enabled: bool,
    /// Minimum spacing of images, ns (0 = every image).
    pub image_period_ns: u64,
    /// Widest image, pixels (0 = full size).
    pub max_width: u32,
}

impl LiveSettings {
    /// The listening address.
    pub fn socket_addr(&self) -> Result<SocketAddr, String> {
        self.addr.parse().map_err(|e| format!("`{}` is not an address like 127.0.0.1:8765: {e}", self.addr))
    }

    /// Check ranges; the error names the setting.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        self.socket_addr().map_err(|r| ("live.addr", r))?;
        let rate_ok = |r: f64| r.is_finite() && r >= 0.0;
        if !rate_ok(self.image_rate_hz) {
            return Err(("live.image_rate_hz", format!("{} must be a finite rate ≥ 0", self.image_rate_hz)));
        }
        for (topic, t) in &self.topics {
            if !topic.starts_with('/') {
                return Err(("live.topics", format!("`{topic}`: an MCAP topic starts with `/`")));
            }
            if let Some(r) = t.rate_hz.filter(|r| !rate_ok(*r)) {
                return Err(("live.topics.rate_hz", format!("{topic}: {r} must be a finite rate ≥ 0")));
            }
        }
        if self.queue_bytes < 1 << 20 {
            return Err(("live.queue_bytes", "must be at least 1 MiB".into()));
        }
        if self.client_backlog == 0 {
            return Err(("live.client_backlog", "must be > 0".into()));
        }
        if self.max_clients == 0 {
            return Err(("live.max_clients", "must be > 0".into()));
        }
        if self.stall_timeout_ms == 0 || self.handshake_timeout_ms == 0 {
            return Err(("live.stall_timeout_ms", "timeouts must be > 0".into()));
        }
        if self.client_inbound_burst_bytes < 64 << 10 {
            return Err(("live.client_inbound_burst_bytes", "must be at least 64 KiB".into()));
        }
        if self.status_interval_ms == 0 {
            return Err(("live.status_interval_ms", "must be > 0".into()));
        }
        Ok(())
    }

    /// The plan for `topic`: its override, else the defaults.
    #[must_use]
    pub fn plan(&self, topic: &str) -> TopicPlan {
        let t = self.topics.get(topic);
        let rate = t.and_then(|t| t.rate_hz).unwrap_or(self.image_rate_hz);
        TopicPlan {
            enabled: t.is_none_or(|t| t.enabled),
            image_period_ns: period_ns(rate),
            max_width: t.and_then(|t| t.max_width).unwrap_or(self.image_max_width),
        }
    }

    /// The widest image of the camera a calibration topic belongs to: the
    /// override of an image topic in the same folder
    /// (`/wrist_camera/color/camera_info` ↔ `/wrist_camera/color/image`), else the default.
    #[must_use]
    pub fn calibration_max_width(&self, calibration_topic: &str) -> u32 {
        let folder = parent(calibration_topic);
        self.topics
            .iter()
            .filter(|(topic, _)| parent(topic) == folder && topic.as_str() != calibration_topic)
            .find_map(|(_, t)| t.max_width)
            .unwrap_or(self.image_max_width)
    }
}

fn parent(topic: &str) -> &str {
    topic.rsplit_once('/').map_or("", |(p, _)| p)
}

#[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, reason = "a validated, finite, non-negative rate")]
fn period_ns(rate_hz: f64) -> u64 {
    if rate_hz <= 0.0 {
        0
    } else {
        (1e9 / rate_hz).min(1e18) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_overrides_and_checks() {
        let s: LiveSettings = toml::from_str(
            "enabled = true\n[topics.\"/wrist_camera/color/image\"]\nrate_hz = 10.0\nmax_width = 320\n\
             [topics.\"/bin_camera/color/image\"]\nenabled = false\n",
        )
        .unwrap();
        s.validate().unwrap();
        let w = s.plan("/wrist_camera/color/image");
        assert_eq!((w.enabled, w.image_period_ns, w.max_width), (true, 100_000_000, 320));
        assert!(!s.plan("/bin_camera/color/image").enabled);
        let d = s.plan("/wrist_camera/depth/image");
        assert_eq!((d.image_period_ns, d.max_width), (200_000_000, 640));
        assert_eq!(s.calibration_max_width("/wrist_camera/color/camera_info"), 320);
        assert_eq!(s.calibration_max_width("/wrist_camera/depth/camera_info"), 640);
        let bad = |t: &str| toml::from_str::<LiveSettings>(t).unwrap().validate().unwrap_err().0;
        assert_eq!(bad("addr = \"localhost\""), "live.addr");
        assert_eq!(bad("image_rate_hz = -1.0"), "live.image_rate_hz");
        assert_eq!(bad("max_clients = 0"), "live.max_clients");
        assert_eq!(bad("[topics.cam]\nrate_hz = 1.0"), "live.topics");
        assert!(toml::from_str::<LiveSettings>("clients = 3").is_err(), "unknown keys are errors");
    }
}
