//! Zenoh session configurations: a standard zenoh json5 file, or a
//! loopback default built from a few flags (peer or client mode, listen and
//! connect endpoints, multicast scouting off).

use thiserror::Error;

/// A zenoh configuration that cannot be built.
#[derive(Debug, Error)]
#[error("zenoh config: {what}: {reason}")]
pub struct ZenohConfigError {
    /// What was being set.
    pub what: String,
    /// Zenoh's message.
    pub reason: String,
}

/// How to build a session config without a file.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct SessionSpec {
    /// `peer`, `client` or `router`; `None` keeps zenoh's default (peer).
    pub mode: Option<String>,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// Turn multicast scouting off (tests and loopback demos).
    pub no_multicast: bool,
}

impl SessionSpec {
    /// A peer on loopback listening on `port`, connecting to `connect_ports`,
    /// multicast scouting off.
    #[must_use]
    pub fn loopback_peer(listen_port: Option<u16>, connect_ports: &[u16]) -> Self {
        Self {
            mode: Some("peer".into()),
            listen: listen_port.map(|p| format!("tcp/127.0.0.1:{p}")).into_iter().collect(),
            connect: connect_ports.iter().map(|p| format!("tcp/127.0.0.1:{p}")).collect(),
            no_multicast: true,
        }
    }
    /// A client of the router at `port` on loopback.
    #[must_use]
    pub fn loopback_client(router_port: u16) -> Self {
        Self {
            mode: Some("client".into()),
            listen: Vec::new(),
            connect: vec![format!("tcp/127.0.0.1:{router_port}")],
            no_multicast: true,
        }
    }
    /// A router listening on loopback `port`.
    #[must_use]
    pub fn loopback_router(port: u16) -> Self {
        Self {
            mode: Some("router".into()),
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            connect: Vec::new(),
            no_multicast: true,
        }
    }

    /// Build the zenoh config, starting from `file` if given.
    pub fn build(&self, file: Option<&std::path::Path>) -> Result<zenoh::Config, ZenohConfigError> {
        let err = |what: &str, e: zenoh::Error| ZenohConfigError { what: what.into(), reason: e.to_string() };
        let mut c = match file {
            Some(p) => zenoh::Config::from_file(p).map_err(|e| err(&p.display().to_string(), e))?,
            None => zenoh::Config::default(),
        };
        if let Some(m) = &self.mode {
            c.insert_json5("mode", &format!("\"{m}\"")).map_err(|e| err("mode", e))?;
        }
        let list = |v: &[String]| serde_json::to_string(v).expect("strings serialise");
        if !self.listen.is_empty() {
            c.insert_json5("listen/endpoints", &list(&self.listen)).map_err(|e| err("listen/endpoints", e))?;
        }
        if !self.connect.is_empty() {
            c.insert_json5("connect/endpoints", &list(&self.connect)).map_err(|e| err("connect/endpoints", e))?;
        }
        if self.no_multicast {
            c.insert_json5("scouting/multicast/enabled", "false").map_err(|e| err("scouting/multicast/enabled", e))?;
        }
        Ok(c)
    }
}

/// A TCP port on 127.0.0.1 that was free a moment ago (bind to port 0 and
/// release). Tests use it to avoid collisions between parallel runs.
#[must_use]
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map_or(0, |a| a.port())
}
