//! A small Foxglove WebSocket client (`foxglove.sdk.v1`) on a blocking TCP
//! stream, plain (`ws://`) or TLS (`wss://`, [`Target`]), with a request
//! path that may carry the live view's token: enough to subscribe to every
//! channel a live view advertises and count what arrives. The recorder benchmark and the live view's tests use
//! it; the independent check is the Python `websockets` client of the tests.
//!
//! ```no_run
//! let mut c = donkit_cell_tools::live_client::LiveClient::connect("127.0.0.1:8765".parse()?, std::time::Duration::from_secs(2))?;
//! loop {
//!     if let donkit_cell_tools::live_client::Event::Message { channel, payload, .. } = c.next_event()? {
//!         println!("{}: {} bytes", c.topic(channel).unwrap_or("?"), payload.len());
//!     }
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::collections::HashMap;
use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

/// What the server sent.
#[derive(Debug)]
pub enum Event {
    /// A JSON control message (`serverInfo`, `advertise`, `status`, …), parsed.
    Control(serde_json::Value),
    /// A message on a subscribed channel.
    Message {
        /// The channel id (subscriptions use the channel id as their id).
        channel: u64,
        /// Log time, ns.
        log_time_ns: u64,
        /// The message bytes.
        payload: Vec<u8>,
    },
    /// The server closed the connection.
    Closed,
}

/// Where and how to connect beyond a plain `ws://HOST:PORT/`.
#[derive(Clone, Default)]
pub struct Target {
    /// The request target, e.g. `/?token=…` (`/` when empty).
    pub path: String,
    /// `wss://`: the client configuration (the CA it trusts) and the name
    /// the server's certificate must carry.
    pub tls: Option<(std::sync::Arc<rustls::ClientConfig>, String)>,
}

/// The byte stream under the WebSocket.
enum Conn {
    Plain(TcpStream),
    Tls(Box<rustls::StreamOwned<rustls::ClientConnection, TcpStream>>),
}

impl Conn {
    fn tcp(&self) -> &TcpStream {
        match self {
            Self::Plain(s) => s,
            Self::Tls(s) => &s.sock,
        }
    }
}

impl Read for Conn {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self {
            Self::Plain(s) => s.read(buf),
            Self::Tls(s) => s.read(buf),
        }
    }
}

impl Write for Conn {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        match self {
            Self::Plain(s) => s.write(buf),
            Self::Tls(s) => s.write(buf),
        }
    }
    fn flush(&mut self) -> io::Result<()> {
        match self {
            Self::Plain(s) => s.flush(),
            Self::Tls(s) => s.flush(),
        }
    }
}

/// A connected client that subscribes to every channel it is told of.
pub struct LiveClient {
    stream: Conn,
    topics: HashMap<u64, String>,
    /// Subscribe to channels as they are advertised.
    pub auto_subscribe: bool,
}

fn bad(what: impl Into<String>) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidData, what.into())
}

impl LiveClient {
    /// Connect to `ws://ADDR/` and complete the WebSocket handshake with the `foxglove.sdk.v1` subprotocol.
    pub fn connect(addr: SocketAddr, timeout: Duration) -> io::Result<Self> {
        Self::connect_to(addr, timeout, &Target::default())
    }

    /// Connect to `target` at `addr`. An answer other than `101 Switching
    /// Protocols` is an error with the server's status line (`401 Unauthorized`, …).
    pub fn connect_to(addr: SocketAddr, timeout: Duration, target: &Target) -> io::Result<Self> {
        let tcp = TcpStream::connect_timeout(&addr, timeout)?;
        tcp.set_read_timeout(Some(timeout))?;
        tcp.set_write_timeout(Some(timeout))?;
        tcp.set_nodelay(true)?;
        let mut stream = match &target.tls {
            None => Conn::Plain(tcp),
            Some((config, name)) => {
                let server_name =
                    rustls_pki_types::ServerName::try_from(name.clone()).map_err(|e| bad(e.to_string()))?;
                let conn = rustls::ClientConnection::new(std::sync::Arc::clone(config), server_name)
                    .map_err(|e| bad(e.to_string()))?;
                let mut s = rustls::StreamOwned::new(conn, tcp);
                while s.conn.is_handshaking() {
                    s.conn.complete_io(&mut s.sock)?;
                }
                Conn::Tls(Box::new(s))
            }
        };
        let path = if target.path.is_empty() { "/" } else { target.path.as_str() };
        write!(
            stream,
            "GET {path} HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
             Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
             Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
        )?;
        stream.flush()?;
        let mut head = Vec::new();
        let mut byte = [0u8; 1];
        while !head.ends_with(b"\r\n\r\n") {
            if stream.read(&mut byte)? == 0 {
                return Err(bad(format!("{addr}: closed during the handshake: {:?}", String::from_utf8_lossy(&head))));
            }
            head.push(byte[0]);
            if head.len() > 16 << 10 {
                return Err(bad("handshake response over 16 KiB"));
            }
        }
        let text = String::from_utf8_lossy(&head);
        if !text.starts_with("HTTP/1.1 101") {
            return Err(bad(format!("{addr}: no upgrade: {}", text.lines().next().unwrap_or(""))));
        }
        Ok(Self { stream, topics: HashMap::new(), auto_subscribe: true })
    }

    /// The topic of an advertised channel.
    #[must_use]
    pub fn topic(&self, channel: u64) -> Option<&str> {
        self.topics.get(&channel).map(String::as_str)
    }

    /// Channels advertised so far: id → topic.
    #[must_use]
    pub fn channels(&self) -> &HashMap<u64, String> {
        &self.topics
    }

    /// Set the read timeout (`None` blocks).
    pub fn set_read_timeout(&self, t: Option<Duration>) -> io::Result<()> {
        self.stream.tcp().set_read_timeout(t)
    }

    /// Send a text message (masked, as a client must).
    pub fn send_text(&mut self, text: &str) -> io::Result<()> {
        self.send_frame(0x1, text.as_bytes())
    }

    /// Send one frame with `opcode` (masked).
    pub fn send_frame(&mut self, opcode: u8, payload: &[u8]) -> io::Result<()> {
        let mut f = vec![0x80 | opcode];
        let n = payload.len();
        if n < 126 {
            f.push(0x80 | u8::try_from(n).expect("< 126"));
        } else if let Ok(n16) = u16::try_from(n) {
            f.push(0x80 | 0x7e);
            f.extend_from_slice(&n16.to_be_bytes());
        } else {
            f.push(0x80 | 0x7f);
            f.extend_from_slice(&(n as u64).to_be_bytes());
        }
        let mask = [0x5a, 0x13, 0xc7, 0x2e];
        f.extend_from_slice(&mask);
        f.extend(payload.iter().enumerate().map(|(i, b)| b ^ mask[i % 4]));
        self.stream.write_all(&f)?;
        self.stream.flush()
    }

    /// Subscribe to channels (subscription id = channel id).
    pub fn subscribe(&mut self, channels: &[u64]) -> io::Result<()> {
        let subs: Vec<_> = channels.iter().map(|c| serde_json::json!({"id": c, "channelId": c})).collect();
        self.send_text(&serde_json::json!({"op": "subscribe", "subscriptions": subs}).to_string())
    }

    /// The next event; advertisements are remembered (and subscribed to,
    /// with `auto_subscribe`), pings answered.
    pub fn next_event(&mut self) -> io::Result<Event> {
        loop {
            let (opcode, payload) = match self.read_frame() {
                Ok(f) => f,
                Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => return Ok(Event::Closed),
                Err(e) => return Err(e),
            };
            match opcode {
                0x1 => {
                    let v: serde_json::Value = serde_json::from_slice(&payload).map_err(|e| bad(e.to_string()))?;
                    if v["op"] == "advertise" {
                        let mut new = Vec::new();
                        for c in v["channels"].as_array().into_iter().flatten() {
                            if let (Some(id), Some(topic)) = (c["id"].as_u64(), c["topic"].as_str()) {
                                self.topics.insert(id, topic.to_owned());
                                new.push(id);
                            }
                        }
                        if self.auto_subscribe && !new.is_empty() {
                            self.subscribe(&new)?;
                        }
                    }
                    return Ok(Event::Control(v));
                }
                0x2 => {
                    if payload.len() < 13 || payload[0] != 0x01 {
                        continue; // other binary server messages (time, service responses)
                    }
                    let channel = u64::from(u32::from_le_bytes(payload[1..5].try_into().expect("4 bytes")));
                    let log_time_ns = u64::from_le_bytes(payload[5..13].try_into().expect("8 bytes"));
                    return Ok(Event::Message { channel, log_time_ns, payload: payload[13..].to_vec() });
                }
                0x8 => return Ok(Event::Closed),
                0x9 => self.send_frame(0xA, &payload)?,
                _ => {}
            }
        }
    }

    fn read_frame(&mut self) -> io::Result<(u8, Vec<u8>)> {
        let mut h = [0u8; 2];
        self.stream.read_exact(&mut h)?;
        if h[0] & 0x80 == 0 {
            return Err(bad("fragmented frames are not expected from the live view"));
        }
        let len = match h[1] & 0x7f {
            126 => {
                let mut b = [0u8; 2];
                self.stream.read_exact(&mut b)?;
                u64::from(u16::from_be_bytes(b))
            }
            127 => {
                let mut b = [0u8; 8];
                self.stream.read_exact(&mut b)?;
                u64::from_be_bytes(b)
            }
            n => u64::from(n),
        };
        if len > 1 << 30 {
            return Err(bad(format!("frame of {len} bytes")));
        }
        let mut payload = vec![0u8; usize::try_from(len).map_err(|e| bad(e.to_string()))?];
        self.stream.read_exact(&mut payload)?;
        Ok((h[0] & 0x0f, payload))
    }
}
