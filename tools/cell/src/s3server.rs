//! A real S3-compatible server for the tests and benchmarks: Garage
//! (<https://garagehq.deuxfleurs.fr>, a store people run in production),
//! one node on loopback with free ports, its data in a directory of its
//! own, access keys and buckets made with its own command line.
//!
//! The binary comes from `.ci/garage` (a `cargo install` cached in the
//! target directory), or `$DONKIT_GARAGE`.

use std::collections::BTreeMap;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The region the server's S3 API answers to.
pub const REGION: &str = "garage";

/// An access key of the server.
#[derive(Debug, Clone)]
pub struct AccessKey {
    /// Key ID (`AWS_ACCESS_KEY_ID`).
    pub id: String,
    /// Secret (`AWS_SECRET_ACCESS_KEY`).
    pub secret: String,
}

/// A Garage node on loopback. Killed when dropped.
#[derive(Debug)]
pub struct S3Server {
    bin: PathBuf,
    config: PathBuf,
    dir: PathBuf,
    child: Option<Child>,
    /// The S3 endpoint, `http://127.0.0.1:PORT`.
    pub endpoint: String,
    s3_port: u16,
}

/// Why the server could not be started or driven.
#[derive(Debug, thiserror::Error)]
pub enum S3ServerError {
    /// A `garage` command failed.
    #[error("garage {args}: {detail}")]
    Command {
        /// The command's arguments.
        args: String,
        /// Its stderr, or the I/O error.
        detail: String,
    },
    /// The server did not come up in time.
    #[error("garage did not answer on {what} within {secs} s (its log: {log})")]
    NotReady {
        /// What was waited for.
        what: String,
        /// The wait.
        secs: u64,
        /// The server's log file.
        log: String,
    },
    /// Files of the server's directory.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The error.
        #[source]
        source: std::io::Error,
    },
}

/// The Garage binary: `$DONKIT_GARAGE`, or the one `.ci/garage` installs
/// (its progress on this process's stderr).
///
/// # Panics
/// If `.ci/garage` fails: the object-store tests are part of the suite.
#[must_use]
pub fn garage_binary(workspace_root: &Path) -> PathBuf {
    find_garage(workspace_root).unwrap_or_else(|e| panic!("{e}"))
}

/// [`garage_binary`], or why there is none.
pub fn find_garage(workspace_root: &Path) -> Result<PathBuf, S3ServerError> {
    if let Ok(p) = std::env::var("DONKIT_GARAGE") {
        return Ok(PathBuf::from(p));
    }
    let script = workspace_root.join(".ci/garage");
    let fail = |detail: String| S3ServerError::Command { args: script.display().to_string(), detail };
    let out = Command::new("bash").arg(&script).stderr(Stdio::inherit()).output().map_err(|e| fail(e.to_string()))?;
    if !out.status.success() {
        return Err(fail(format!("{} (its messages are above)", out.status)));
    }
    let path = String::from_utf8(out.stdout).map_err(|e| fail(e.to_string()))?;
    Ok(PathBuf::from(path.trim()))
}

fn free_port() -> Result<u16, S3ServerError> {
    let l =
        TcpListener::bind("127.0.0.1:0").map_err(|source| S3ServerError::Io { path: "127.0.0.1:0".into(), source })?;
    l.local_addr().map(|a| a.port()).map_err(|source| S3ServerError::Io { path: "127.0.0.1:0".into(), source })
}

impl S3Server {
    /// Start a node with its data under `dir` (made if missing), lay out
    /// its one zone, and wait until its S3 API answers.
    pub fn start(bin: &Path, dir: &Path) -> Result<Self, S3ServerError> {
        let io = |path: &Path| {
            let path = path.to_owned();
            move |source| S3ServerError::Io { path, source }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let (rpc, s3, admin) = (free_port()?, free_port()?, free_port()?);
        let secret: String = blake3::hash(dir.as_os_str().as_encoded_bytes()).to_hex().to_string();
        let config = dir.join("garage.toml");
        let text = format!(
            "metadata_dir = \"{meta}\"\ndata_dir = \"{data}\"\ndb_engine = \"sqlite\"\nreplication_factor = 1\n\
             rpc_bind_addr = \"127.0.0.1:{rpc}\"\nrpc_public_addr = \"127.0.0.1:{rpc}\"\nrpc_secret = \"{secret}\"\n\n\
             [s3_api]\ns3_region = \"{REGION}\"\napi_bind_addr = \"127.0.0.1:{s3}\"\nroot_domain = \".s3.garage.localhost\"\n\n\
             [admin]\napi_bind_addr = \"127.0.0.1:{admin}\"\n",
            meta = dir.join("meta").display(),
            data = dir.join("data").display(),
        );
        std::fs::write(&config, text).map_err(io(&config))?;
        let mut me = Self {
            bin: bin.to_owned(),
            config,
            dir: dir.to_owned(),
            child: None,
            endpoint: format!("http://127.0.0.1:{s3}"),
            s3_port: s3,
        };
        me.spawn()?;
        let id = me.garage(&["node", "id", "-q"])?;
        let id = id.trim().split('@').next().unwrap_or_default().to_owned();
        me.garage(&["layout", "assign", "-z", "dc1", "-c", "1G", &id])?;
        me.garage(&["layout", "apply", "--version", "1"])?;
        me.wait_s3()?;
        Ok(me)
    }

    fn log(&self) -> PathBuf {
        self.dir.join("garage.log")
    }

    fn spawn(&mut self) -> Result<(), S3ServerError> {
        let log = self.log();
        let io = |source| S3ServerError::Io { path: log.clone(), source };
        let out = std::fs::OpenOptions::new().create(true).append(true).open(&log).map_err(io)?;
        let err = out.try_clone().map_err(io)?;
        let child = Command::new(&self.bin)
            .arg("-c")
            .arg(&self.config)
            .arg("server")
            .env("RUST_LOG", "garage=warn")
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .map_err(|e| S3ServerError::Command { args: "server".into(), detail: e.to_string() })?;
        self.child = Some(child);
        // The node answers its own command line once its RPC is up.
        let start = Instant::now();
        loop {
            match self.garage(&["status"]) {
                Ok(_) => return Ok(()),
                Err(_) if start.elapsed() < Duration::from_secs(30) => std::thread::sleep(Duration::from_millis(100)),
                Err(_) => {
                    return Err(S3ServerError::NotReady {
                        what: "its RPC port".into(),
                        secs: 30,
                        log: log.display().to_string(),
                    })
                }
            }
        }
    }

    /// Wait until the S3 port accepts and the layout is served (a request
    /// gets an HTTP answer).
    fn wait_s3(&self) -> Result<(), S3ServerError> {
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(30) {
            if std::net::TcpStream::connect(("127.0.0.1", self.s3_port)).is_ok() {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Err(S3ServerError::NotReady { what: self.endpoint.clone(), secs: 30, log: self.log().display().to_string() })
    }

    /// Run `garage ARGS` against this node; its stdout.
    pub fn garage(&self, args: &[&str]) -> Result<String, S3ServerError> {
        let out = Command::new(&self.bin)
            .arg("-c")
            .arg(&self.config)
            .args(args)
            .env("RUST_LOG", "garage=warn")
            .output()
            .map_err(|e| S3ServerError::Command { args: args.join(" "), detail: e.to_string() })?;
        if !out.status.success() {
            return Err(S3ServerError::Command {
                args: args.join(" "),
                detail: String::from_utf8_lossy(&out.stderr).trim().to_owned(),
            });
        }
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    }

    /// A new access key named `name`.
    pub fn create_key(&self, name: &str) -> Result<AccessKey, S3ServerError> {
        let out = self.garage(&["key", "create", name])?;
        let field = |label: &str| {
            out.lines()
                .find_map(|l| l.trim().strip_prefix(label).map(|v| v.trim().trim_start_matches(':').trim().to_owned()))
                .ok_or_else(|| S3ServerError::Command {
                    args: format!("key create {name}"),
                    detail: format!("no {label:?} in its output: {out}"),
                })
        };
        Ok(AccessKey { id: field("Key ID")?, secret: field("Secret key")? })
    }

    /// A new bucket.
    pub fn create_bucket(&self, name: &str) -> Result<(), S3ServerError> {
        self.garage(&["bucket", "create", name]).map(drop)
    }

    /// Give `key` read (and with `write`, write) access to `bucket`.
    pub fn allow(&self, bucket: &str, key: &AccessKey, write: bool) -> Result<(), S3ServerError> {
        let mut args = vec!["bucket", "allow", "--read"];
        if write {
            args.push("--write");
        }
        args.extend([bucket, "--key", &key.id]);
        self.garage(&args).map(drop)
    }

    /// Take `write` away from `key` on `bucket` (reads stay allowed).
    pub fn deny_writes(&self, bucket: &str, key: &AccessKey) -> Result<(), S3ServerError> {
        self.garage(&["bucket", "deny", "--write", bucket, "--key", &key.id]).map(drop)
    }

    /// The object-store settings of `key` on this server, as
    /// `donkit_storage::Location::parse_with` takes them.
    #[must_use]
    pub fn options(&self, key: &AccessKey) -> BTreeMap<String, String> {
        self.env(key).into_iter().map(|(k, v)| (k.to_ascii_lowercase(), v)).collect()
    }

    /// The environment a process needs to reach this server with `key`
    /// (the AWS tools' variables).
    #[must_use]
    pub fn env(&self, key: &AccessKey) -> Vec<(String, String)> {
        vec![
            ("AWS_ACCESS_KEY_ID".into(), key.id.clone()),
            ("AWS_SECRET_ACCESS_KEY".into(), key.secret.clone()),
            ("AWS_ENDPOINT_URL".into(), self.endpoint.clone()),
            ("AWS_REGION".into(), REGION.into()),
        ]
    }

    /// Kill the server (SIGKILL: as a crash or a power cut would).
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// Start the killed server again on the same ports and data.
    pub fn restart(&mut self) -> Result<(), S3ServerError> {
        self.kill();
        self.spawn()?;
        self.wait_s3()
    }
}

impl Drop for S3Server {
    fn drop(&mut self) {
        self.kill();
    }
}
