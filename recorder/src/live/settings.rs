//! The `[live]` settings of the recorder: where the live view listens, how
//! images are thinned out for it, and the limits every client is held to.
//! Parsed and checked whether or not the recorder was built with the `live`
//! feature, so that a settings file means the same on every build.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;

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
    /// default. The Foxglove WebSocket protocol has no authentication of
    /// its own: an address beyond loopback needs `tls_cert`, `tls_key` and
    /// `token_file`, or `insecure`.
    pub addr: String,
    /// Serve `wss://` with this certificate chain (PEM), with `tls_key`.
    pub tls_cert: Option<PathBuf>,
    /// The private key of `tls_cert` (PEM).
    pub tls_key: Option<PathBuf>,
    /// A file holding the token every client must present, as `?token=…`
    /// in its URL or as `Authorization: Bearer …` (at least 16 characters
    /// of `[A-Za-z0-9._~-]`; surrounding whitespace is ignored). Without
    /// the token a client gets HTTP 401, with a wrong one 403.
    pub token_file: Option<PathBuf>,
    /// Serve an address beyond loopback without TLS or a token
    /// (`--insecure-live`); a warning says so once, at start.
    pub insecure: bool,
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
            tls_cert: None,
            tls_key: None,
            token_file: None,
            insecure: false,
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

    /// Serves `wss://`.
    #[must_use]
    pub fn tls(&self) -> bool {
        self.tls_cert.is_some()
    }

    /// Check ranges; the error names the setting.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let addr = self.socket_addr().map_err(|r| ("live.addr", r))?;
        if self.tls_cert.is_some() != self.tls_key.is_some() {
            return Err(("live.tls_cert", "give both live.tls_cert and live.tls_key, or neither".into()));
        }
        let guarded = self.tls() && self.token_file.is_some();
        if self.enabled && !addr.ip().is_loopback() && !self.insecure && !guarded {
            return Err((
                "live.addr",
                format!(
                    "{addr} is beyond loopback, and the Foxglove WebSocket protocol has no authentication: give \
                     live.tls_cert, live.tls_key and live.token_file (--live-tls-cert, --live-tls-key, \
                     --live-token-file), or --insecure-live to serve anyone who reaches it"
                ),
            ));
        }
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
        // Beyond loopback: TLS and a token, or an explicit `insecure`.
        assert_eq!(bad("enabled = true\naddr = \"0.0.0.0:8765\""), "live.addr");
        assert_eq!(
            bad("enabled = true\naddr = \"0.0.0.0:8765\"\ntls_cert = \"c.pem\"\ntls_key = \"k.pem\""),
            "live.addr"
        );
        assert_eq!(bad("enabled = true\naddr = \"0.0.0.0:8765\"\ntoken_file = \"t\""), "live.addr");
        assert_eq!(bad("tls_cert = \"c.pem\""), "live.tls_cert");
        let ok = |t: &str| toml::from_str::<LiveSettings>(t).unwrap().validate().unwrap();
        ok("enabled = true\naddr = \"0.0.0.0:8765\"\ntls_cert = \"c.pem\"\ntls_key = \"k.pem\"\ntoken_file = \"t\"");
        ok("enabled = true\naddr = \"0.0.0.0:8765\"\ninsecure = true");
        ok("enabled = true\naddr = \"[::1]:8765\"");
    }
}
