//! The gate in front of the Foxglove server: it accepts the clients on the
//! live address and relays each to the server's own loopback listener,
//! holding every client to the limits of [`LiveSettings`]:
//!
//! - with `tls_cert`, the gate speaks TLS (`wss://`); a client that does
//!   not complete a TLS handshake (a plain `ws://` one among them) is let go;
//! - with `token_file`, the WebSocket request must carry the token (`?token=`
//!   or `Authorization: Bearer`): without it the answer is `401
//!   Unauthorized`, with a wrong one `403 Forbidden`, and the Foxglove
//!   server never sees the client;
//! - at most `max_clients` at once; one more gets `503 Service Unavailable`;
//! - the request and the WebSocket handshake within `handshake_timeout_ms`,
//!   or the client is cut off (a connection that never speaks holds nothing long);
//! - a client that takes no bytes for `stall_timeout_ms` is cut off. Until
//!   then the server's backlog for it drops its oldest messages;
//! - what a client sends is limited by a token bucket
//!   (`client_inbound_bytes_per_s`, `client_inbound_burst_bytes`); a
//!   client past it is cut off. Garbage within it gets the server's error
//!   status or closes the WebSocket.
//!
//! None of this touches the recorder's queue or writer: the gate and the
//! server run on the live view's own runtime.

use super::settings::LiveSettings;
use super::LiveCounters;
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

/// Why a client was let go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Cut {
    /// It closed, or the server did.
    Closed,
    /// No TLS handshake.
    Tls,
    /// No request or WebSocket handshake in time.
    Handshake,
    /// No token, or a wrong one.
    Unauthorized,
    /// Over the client limit.
    Busy,
    /// It stopped taking bytes.
    Stalled,
    /// It sent more than the inbound limit.
    Flood,
}

impl Cut {
    fn reason(self) -> &'static str {
        match self {
            Self::Closed => "closed",
            Self::Tls => "no TLS handshake",
            Self::Handshake => "no WebSocket handshake in time",
            Self::Unauthorized => "no token or a wrong one",
            Self::Busy => "too many clients",
            Self::Stalled => "stopped reading",
            Self::Flood => "sent more than the inbound limit",
        }
    }
}

/// The limits one client is held to, and what it must present.
#[derive(Clone)]
pub(super) struct Guard {
    handshake: Duration,
    stall: Duration,
    inbound_per_s: u64,
    inbound_burst: u64,
    tls: Option<tokio_rustls::TlsAcceptor>,
    token: Option<Arc<str>>,
}

impl Guard {
    /// The guard of `settings`, with the TLS configuration and token already loaded.
    pub(super) fn new(settings: &LiveSettings, tls: Option<Arc<rustls::ServerConfig>>, token: Option<String>) -> Self {
        Self {
            handshake: Duration::from_millis(settings.handshake_timeout_ms),
            stall: Duration::from_millis(settings.stall_timeout_ms),
            inbound_per_s: settings.client_inbound_bytes_per_s,
            inbound_burst: settings.client_inbound_burst_bytes,
            tls: tls.map(tokio_rustls::TlsAcceptor::from),
            token: token.map(Arc::from),
        }
    }
}

/// A client's byte stream, plain or TLS.
trait Stream: AsyncRead + AsyncWrite + Unpin + Send {}
impl<T: AsyncRead + AsyncWrite + Unpin + Send> Stream for T {}

/// Accept clients on `listener` and relay them to `upstream` until the task is dropped.
pub(super) async fn serve(
    listener: TcpListener,
    upstream: SocketAddr,
    max_clients: usize,
    guard: Guard,
    counters: Arc<LiveCounters>,
) {
    let max = max_clients as u64;
    loop {
        let (client, peer) = match listener.accept().await {
            Ok(x) => x,
            Err(e) => {
                // Out of file descriptors and the like: back off, keep serving.
                tracing::warn!(error = %e, "live view: accept failed");
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        // A client over the limit holds no slot while it is answered.
        let busy = counters.clients.fetch_add(1, Ordering::SeqCst) >= max;
        if busy {
            counters.clients.fetch_sub(1, Ordering::SeqCst);
        }
        let counters = Arc::clone(&counters);
        let guard = guard.clone();
        tokio::spawn(async move {
            let cut = admit(client, upstream, busy, &guard, &counters).await;
            if !busy {
                counters.clients.fetch_sub(1, Ordering::SeqCst);
            }
            match cut {
                Cut::Closed => tracing::info!(%peer, "live view: client left"),
                Cut::Busy => tracing::warn!(%peer, max, "live view: too many clients, refused"),
                Cut::Tls => tracing::warn!(%peer, "live view: refused, no TLS handshake (a plain ws:// client?)"),
                Cut::Unauthorized => tracing::warn!(%peer, "live view: refused, no token or a wrong one"),
                cut => {
                    counters.cut_off.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(%peer, reason = cut.reason(), "live view: client cut off");
                }
            }
        });
    }
}

/// TLS, the request and its token, then the relay. A refusal is counted
/// before the client reads it, so the status agrees with what it saw.
async fn admit(client: TcpStream, upstream: SocketAddr, busy: bool, guard: &Guard, counters: &LiveCounters) -> Cut {
    let _ = client.set_nodelay(true);
    let mut stream: Box<dyn Stream> = match &guard.tls {
        Some(acceptor) => {
            if let Ok(Ok(s)) = tokio::time::timeout(guard.handshake, acceptor.accept(client)).await {
                Box::new(s)
            } else {
                counters.tls_failed.fetch_add(1, Ordering::Relaxed);
                return Cut::Tls;
            }
        }
        None => Box::new(client),
    };
    // The request head (bounded in size and time), so that a refused client
    // reads the answer rather than a reset.
    let Ok(Some(head)) = tokio::time::timeout(guard.handshake, read_head(&mut stream)).await else {
        return Cut::Handshake;
    };
    if busy {
        counters.refused.fetch_add(1, Ordering::Relaxed);
        answer(&mut stream, "503 Service Unavailable", "").await;
        return Cut::Busy;
    }
    if let Some(token) = &guard.token {
        match check_token(&head, token) {
            Access::Granted => {}
            Access::Missing => {
                counters.unauthorized.fetch_add(1, Ordering::Relaxed);
                answer(&mut stream, "401 Unauthorized", "WWW-Authenticate: Bearer\r\n").await;
                return Cut::Unauthorized;
            }
            Access::Wrong => {
                counters.unauthorized.fetch_add(1, Ordering::Relaxed);
                answer(&mut stream, "403 Forbidden", "").await;
                return Cut::Unauthorized;
            }
        }
    }
    counters.connections.fetch_add(1, Ordering::Relaxed);
    relay(stream, &head, upstream, guard).await
}

async fn answer(stream: &mut Box<dyn Stream>, status: &str, headers: &str) {
    let text = format!("HTTP/1.1 {status}\r\n{headers}Content-Length: 0\r\nConnection: close\r\n\r\n");
    let _ = tokio::time::timeout(Duration::from_secs(1), async {
        let _ = stream.write_all(text.as_bytes()).await;
        let _ = stream.shutdown().await;
    })
    .await;
}

/// The bytes up to and including the blank line that ends an HTTP request
/// head (at most 8 KiB), or `None` if the client closed or sent more.
async fn read_head(stream: &mut Box<dyn Stream>) -> Option<Vec<u8>> {
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    // A byte at a time: whatever follows the head is the WebSocket's, and
    // stays in the stream for the relay.
    while !head.ends_with(b"\r\n\r\n") {
        if head.len() >= 8 << 10 {
            return None;
        }
        match stream.read(&mut byte).await {
            Ok(0) | Err(_) => return None,
            Ok(_) => head.push(byte[0]),
        }
    }
    Some(head)
}

/// What a request presents.
#[derive(Debug, PartialEq, Eq)]
enum Access {
    Granted,
    Missing,
    Wrong,
}

/// The token of a request head: `token=` in the request target's query, or
/// an `Authorization: Bearer` header.
fn check_token(head: &[u8], token: &str) -> Access {
    let text = String::from_utf8_lossy(head);
    let mut lines = text.split("\r\n");
    let target = lines.next().and_then(|l| l.split(' ').nth(1)).unwrap_or("");
    let from_query = target
        .split_once('?')
        .into_iter()
        .flat_map(|(_, q)| q.split('&'))
        .find_map(|kv| kv.strip_prefix("token="))
        .map(str::to_owned);
    let from_header = lines.find_map(|l| {
        let (name, value) = l.split_once(':')?;
        let value = value.trim();
        if !name.trim().eq_ignore_ascii_case("authorization") {
            return None;
        }
        let (scheme, rest) = value.split_once(' ')?;
        scheme.eq_ignore_ascii_case("bearer").then(|| rest.trim().to_owned())
    });
    let presented: Vec<String> = from_query.into_iter().chain(from_header).collect();
    if presented.is_empty() {
        return Access::Missing;
    }
    if presented.iter().any(|p| same(p.as_bytes(), token.as_bytes())) {
        Access::Granted
    } else {
        Access::Wrong
    }
}

/// Equal bytes, in a time that does not depend on where they differ.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Relay one client (its request head already read) until either side
/// closes or the client breaks a limit.
async fn relay(client: Box<dyn Stream>, head: &[u8], upstream: SocketAddr, guard: &Guard) -> Cut {
    let Ok(mut server) = TcpStream::connect(upstream).await else {
        return Cut::Closed;
    };
    let _ = server.set_nodelay(true);
    if server.write_all(head).await.is_err() {
        return Cut::Closed;
    }
    let (mut client_rx, mut client_tx) = tokio::io::split(client);
    let (mut server_rx, mut server_tx) = server.into_split();
    let (handshake, stall) = (guard.handshake, guard.stall);
    let mut bucket = Bucket::new(guard.inbound_per_s, guard.inbound_burst);
    let _ = bucket.take(head.len() as u64, std::time::Instant::now());
    let inbound = async move {
        let mut buf = vec![0u8; 16 << 10];
        loop {
            let n = match client_rx.read(&mut buf).await {
                Ok(0) | Err(_) => return Cut::Closed,
                Ok(n) => n,
            };
            if !bucket.take(n as u64, std::time::Instant::now()) {
                return Cut::Flood;
            }
            if server_tx.write_all(&buf[..n]).await.is_err() {
                return Cut::Closed;
            }
        }
    };
    let outbound = async move {
        let mut buf = vec![0u8; 256 << 10];
        // The server speaks first only once the client's upgrade request is complete.
        let first = match tokio::time::timeout(handshake, server_rx.read(&mut buf)).await {
            Err(_) => return Cut::Handshake,
            Ok(Ok(0) | Err(_)) => return Cut::Closed,
            Ok(Ok(n)) => n,
        };
        let mut n = first;
        loop {
            let sent = tokio::time::timeout(stall, async {
                client_tx.write_all(&buf[..n]).await?;
                client_tx.flush().await
            })
            .await;
            match sent {
                Err(_) => return Cut::Stalled,
                Ok(Err(_)) => return Cut::Closed,
                Ok(Ok(())) => {}
            }
            n = match server_rx.read(&mut buf).await {
                Ok(0) | Err(_) => return Cut::Closed,
                Ok(n) => n,
            };
        }
    };
    tokio::select! {
        cut = inbound => cut,
        cut = outbound => cut,
    }
}

/// A token bucket over bytes, refilled continuously.
struct Bucket {
    per_s: u64,
    burst: u64,
    tokens: f64,
    at: std::time::Instant,
}

impl Bucket {
    #[allow(clippy::cast_precision_loss, reason = "byte rates far below 2^52")]
    fn new(per_s: u64, burst: u64) -> Self {
        Self { per_s, burst, tokens: burst as f64, at: std::time::Instant::now() }
    }

    #[allow(clippy::cast_precision_loss, reason = "byte counts far below 2^52")]
    fn take(&mut self, n: u64, now: std::time::Instant) -> bool {
        let refill = now.duration_since(self.at).as_secs_f64() * self.per_s as f64;
        self.at = now;
        self.tokens = (self.tokens + refill).min(self.burst as f64);
        if self.tokens < n as f64 {
            return false;
        }
        self.tokens -= n as f64;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_from_the_query_or_the_bearer_header() {
        let t = "0123456789abcdef";
        let req = |target: &str, extra: &str| {
            format!("GET {target} HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\n{extra}\r\n").into_bytes()
        };
        assert_eq!(check_token(&req("/", ""), t), Access::Missing);
        assert_eq!(check_token(&req("/?other=1", ""), t), Access::Missing);
        assert_eq!(check_token(&req("/?token=0123456789abcdef", ""), t), Access::Granted);
        assert_eq!(check_token(&req("/?a=1&token=0123456789abcdef&b=2", ""), t), Access::Granted);
        assert_eq!(check_token(&req("/?token=0123456789abcdeF", ""), t), Access::Wrong);
        assert_eq!(check_token(&req("/?token=", ""), t), Access::Wrong);
        assert_eq!(check_token(&req("/", "authorization: bearer 0123456789abcdef\r\n"), t), Access::Granted);
        assert_eq!(check_token(&req("/", "Authorization: Bearer nope\r\n"), t), Access::Wrong);
        assert_eq!(check_token(&req("/", "Authorization: Basic 0123456789abcdef\r\n"), t), Access::Missing);
        assert!(same(b"abc", b"abc") && !same(b"abc", b"abd") && !same(b"abc", b"abcd"));
    }

    #[test]
    fn the_bucket_allows_its_burst_then_its_rate() {
        let mut b = Bucket::new(1000, 4000);
        let t0 = b.at;
        assert!(b.take(4000, t0));
        assert!(!b.take(1, t0));
        let t1 = t0 + Duration::from_millis(500);
        assert!(b.take(500, t1));
        assert!(!b.take(10, t1));
        // The bucket never holds more than its burst.
        assert!(!b.take(4001, t1 + Duration::from_hours(1)));
    }
}
