//! The gate in front of the Foxglove server: it accepts the clients on the
//! live address and relays each to the server's own loopback listener,
//! holding every client to the limits of [`LiveSettings`]:
//!
//! - at most `max_clients` at once; one more gets `503 Service Unavailable`;
//! - the WebSocket handshake answered within `handshake_timeout_ms`, or the
//!   client is cut off (a connection that never speaks holds nothing long);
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
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

/// Why a client was let go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Cut {
    /// It closed, or the server did.
    Closed,
    /// No handshake in time.
    Handshake,
    /// It stopped taking bytes.
    Stalled,
    /// It sent more than the inbound limit.
    Flood,
}

impl Cut {
    fn reason(self) -> &'static str {
        match self {
            Self::Closed => "closed",
            Self::Handshake => "no WebSocket handshake in time",
            Self::Stalled => "stopped reading",
            Self::Flood => "sent more than the inbound limit",
        }
    }
}

/// The limits one client is held to.
#[derive(Debug, Clone, Copy)]
struct Limits {
    handshake: Duration,
    stall: Duration,
    inbound_per_s: u64,
    inbound_burst: u64,
}

/// Accept clients on `listener` and relay them to `upstream` until the task is dropped.
pub(super) async fn serve(
    listener: TcpListener,
    upstream: SocketAddr,
    settings: &LiveSettings,
    counters: Arc<LiveCounters>,
) {
    let limits = Limits {
        handshake: Duration::from_millis(settings.handshake_timeout_ms),
        stall: Duration::from_millis(settings.stall_timeout_ms),
        inbound_per_s: settings.client_inbound_bytes_per_s,
        inbound_burst: settings.client_inbound_burst_bytes,
    };
    let max = settings.max_clients as u64;
    loop {
        let (mut client, peer) = match listener.accept().await {
            Ok(x) => x,
            Err(e) => {
                // Out of file descriptors and the like: back off, keep serving.
                tracing::warn!(error = %e, "live view: accept failed");
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        if counters.clients.fetch_add(1, Ordering::SeqCst) >= max {
            counters.clients.fetch_sub(1, Ordering::SeqCst);
            counters.refused.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(%peer, max, "live view: too many clients, refused");
            tokio::spawn(async move {
                // Take the request first (bounded in size and time), so the
                // client reads the answer rather than a reset.
                let _ = tokio::time::timeout(Duration::from_secs(1), async {
                    let mut head = Vec::new();
                    let mut buf = [0u8; 1024];
                    while head.len() < 8 << 10 && !head.windows(4).any(|w| w == b"\r\n\r\n") {
                        match client.read(&mut buf).await {
                            Ok(0) | Err(_) => return,
                            Ok(n) => head.extend_from_slice(&buf[..n]),
                        }
                    }
                    let busy = b"HTTP/1.1 503 Service Unavailable\r\nContent-Length: 0\r\nConnection: close\r\n\r\n";
                    let _ = client.write_all(busy).await;
                    let _ = client.shutdown().await;
                })
                .await;
            });
            continue;
        }
        counters.connections.fetch_add(1, Ordering::Relaxed);
        let counters = Arc::clone(&counters);
        tokio::spawn(async move {
            let cut = relay(client, upstream, limits).await;
            counters.clients.fetch_sub(1, Ordering::SeqCst);
            if cut == Cut::Closed {
                tracing::info!(%peer, "live view: client left");
            } else {
                counters.cut_off.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(%peer, reason = cut.reason(), "live view: client cut off");
            }
        });
    }
}

/// Relay one client until either side closes or the client breaks a limit.
async fn relay(client: TcpStream, upstream: SocketAddr, limits: Limits) -> Cut {
    let Ok(server) = TcpStream::connect(upstream).await else {
        return Cut::Closed;
    };
    let _ = client.set_nodelay(true);
    let _ = server.set_nodelay(true);
    let (mut client_rx, mut client_tx) = client.into_split();
    let (mut server_rx, mut server_tx) = server.into_split();
    let inbound = async move {
        let mut buf = vec![0u8; 16 << 10];
        let mut bucket = Bucket::new(limits.inbound_per_s, limits.inbound_burst);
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
        let first = match tokio::time::timeout(limits.handshake, server_rx.read(&mut buf)).await {
            Err(_) => return Cut::Handshake,
            Ok(Ok(0) | Err(_)) => return Cut::Closed,
            Ok(Ok(n)) => n,
        };
        let mut n = first;
        loop {
            match tokio::time::timeout(limits.stall, client_tx.write_all(&buf[..n])).await {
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
