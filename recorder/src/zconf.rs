//! Zenoh session configurations: a standard zenoh json5 file, or a
//! loopback default built from a few flags (peer or client mode, listen and
//! connect endpoints, multicast scouting off, mutual TLS).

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
    /// Mutual TLS: this node's certificate and key, and the cell's CA
    /// (endpoints are then `tls/…`).
    pub tls: Option<TlsFiles>,
}

/// The PEM files of one node's identity on a mutual-TLS cell network.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    /// The cell's certificate authority: peers whose certificates it did not sign are refused.
    pub ca: std::path::PathBuf,
    /// This node's certificate (its common name is its identity in the access-control policy).
    pub cert: std::path::PathBuf,
    /// This node's private key.
    pub key: std::path::PathBuf,
}

impl TlsFiles {
    /// The files `<dir>/ca.pem`, `<dir>/<name>.pem` and `<dir>/<name>.key`
    /// (the layout `recorder/dist/security/make-certs.sh` writes).
    #[must_use]
    pub fn in_dir(dir: &std::path::Path, name: &str) -> Self {
        Self { ca: dir.join("ca.pem"), cert: dir.join(format!("{name}.pem")), key: dir.join(format!("{name}.key")) }
    }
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
            tls: None,
        }
    }

    /// The same spec over mutual TLS: every `tcp/` endpoint becomes `tls/`.
    #[must_use]
    pub fn with_tls(mut self, tls: TlsFiles) -> Self {
        let to_tls = |e: &mut String| {
            if let Some(rest) = e.strip_prefix("tcp/") {
                *e = format!("tls/{rest}");
            }
        };
        self.listen.iter_mut().for_each(to_tls);
        self.connect.iter_mut().for_each(to_tls);
        self.tls = Some(tls);
        self
    }

    /// A client of the router at `port` on loopback.
    #[must_use]
    pub fn loopback_client(router_port: u16) -> Self {
        Self {
            mode: Some("client".into()),
            listen: Vec::new(),
            connect: vec![format!("tcp/127.0.0.1:{router_port}")],
            no_multicast: true,
            tls: None,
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
            tls: None,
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
        if let Some(t) = &self.tls {
            let path = |p: &std::path::Path| serde_json::to_string(&p.to_string_lossy()).expect("strings serialise");
            for (key, value) in [
                ("root_ca_certificate", path(&t.ca)),
                ("listen_certificate", path(&t.cert)),
                ("listen_private_key", path(&t.key)),
                ("connect_certificate", path(&t.cert)),
                ("connect_private_key", path(&t.key)),
                ("enable_mtls", "true".to_owned()),
            ] {
                let what = format!("transport/link/tls/{key}");
                c.insert_json5(&what, &value).map_err(|e| err(&what, e))?;
            }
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
