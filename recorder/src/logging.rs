//! Logging that can never stall ingest.
//!
//! Two parts:
//! - [`RateLimiter`]: per (topic, reason) the first [`RateLimiter::BURST`]
//!   lines, then at most one line per interval carrying the count of the
//!   lines it stood for, so a stream of 10⁴ bad messages gives a handful of
//!   lines; the exact counts are in the status.
//! - [`NonBlockingStderr`]: a `tracing` writer that hands each formatted
//!   line to a thread of its own through a bounded channel and drops lines
//!   (counting them) when that thread cannot keep up, e.g. when stderr is a
//!   pipe that nobody reads. A Zenoh callback never waits on stderr.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};

/// Decides which of a stream of similar log lines are written.
#[derive(Debug)]
pub struct RateLimiter {
    interval_ns: u64,
    keys: Mutex<HashMap<(String, &'static str), KeyState>>,
}

#[derive(Debug, Clone, Copy)]
struct KeyState {
    lines: u64,
    last_ns: u64,
    suppressed: u64,
}

/// What to do with one occurrence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Write the line; `suppressed` occurrences since the last line were not written.
    Log {
        /// Occurrences not written since the previous line of this key.
        suppressed: u64,
    },
    /// Do not write it.
    Suppress,
}

impl RateLimiter {
    /// Lines written per key before the limit applies.
    pub const BURST: u64 = 3;
    /// Keys tracked; occurrences beyond share one key.
    pub const MAX_KEYS: usize = 1024;

    /// A limiter that writes one line per key per `interval_ns` after the burst.
    #[must_use]
    pub fn new(interval_ns: u64) -> Self {
        Self { interval_ns, keys: Mutex::new(HashMap::new()) }
    }

    /// One occurrence of (`topic`, `reason`) at `now_ns`.
    pub fn check(&self, topic: &str, reason: &'static str, now_ns: u64) -> Verdict {
        let mut keys = self.keys.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let key = if keys.len() >= Self::MAX_KEYS && !keys.contains_key(&(topic.to_owned(), reason)) {
            ("(other topics)".to_owned(), reason)
        } else {
            (topic.to_owned(), reason)
        };
        let st = keys.entry(key).or_insert(KeyState { lines: 0, last_ns: 0, suppressed: 0 });
        if st.lines < Self::BURST || now_ns.saturating_sub(st.last_ns) >= self.interval_ns {
            let suppressed = st.suppressed;
            st.lines += 1;
            st.last_ns = now_ns;
            st.suppressed = 0;
            Verdict::Log { suppressed }
        } else {
            st.suppressed += 1;
            Verdict::Suppress
        }
    }
}

/// A `tracing_subscriber` writer to stderr that never blocks the caller.
#[derive(Debug, Clone)]
pub struct NonBlockingStderr {
    tx: SyncSender<Vec<u8>>,
    dropped: Arc<AtomicU64>,
}

impl NonBlockingStderr {
    /// Start the writer thread with room for `lines` pending lines.
    #[must_use]
    pub fn start(lines: usize) -> Self {
        Self::start_with(lines, std::io::stderr())
    }

    /// The same over any sink (tests).
    pub fn start_with(lines: usize, mut sink: impl std::io::Write + Send + 'static) -> Self {
        let (tx, rx) = sync_channel::<Vec<u8>>(lines.max(1));
        let dropped = Arc::new(AtomicU64::new(0));
        let seen = Arc::clone(&dropped);
        std::thread::Builder::new()
            .name("log-writer".into())
            .spawn(move || {
                let mut reported = 0;
                for line in rx {
                    let lost = seen.load(Ordering::Relaxed);
                    if lost > reported {
                        let note =
                            format!("… {} log line(s) dropped: stderr was not read fast enough\n", lost - reported);
                        let _ = sink.write_all(note.as_bytes());
                        reported = lost;
                    }
                    let _ = sink.write_all(&line);
                }
            })
            .expect("spawning the log writer thread");
        Self { tx, dropped }
    }

    /// Lines dropped so far.
    #[must_use]
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// One log line being formatted; sent when dropped.
#[derive(Debug)]
pub struct Line {
    buf: Vec<u8>,
    tx: SyncSender<Vec<u8>>,
    dropped: Arc<AtomicU64>,
}

impl std::io::Write for Line {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.buf.extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for Line {
    fn drop(&mut self) {
        if self.buf.is_empty() {
            return;
        }
        match self.tx.try_send(std::mem::take(&mut self.buf)) {
            Ok(()) | Err(TrySendError::Disconnected(_)) => {}
            Err(TrySendError::Full(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for NonBlockingStderr {
    type Writer = Line;
    fn make_writer(&'a self) -> Line {
        Line { buf: Vec::new(), tx: self.tx.clone(), dropped: Arc::clone(&self.dropped) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write as _;
    use tracing_subscriber::fmt::MakeWriter as _;

    #[test]
    fn ten_thousand_rejections_give_a_handful_of_lines_with_counts() {
        let l = RateLimiter::new(10_000_000_000);
        let mut lines = Vec::new();
        for i in 0..10_000u64 {
            // 10 000 messages over 30 s.
            if let Verdict::Log { suppressed } = l.check("/cam/color/image", "invalid", i * 3_000_000) {
                lines.push(suppressed);
            }
        }
        // Lines at 0, 3 and 6 ms (the burst), then at 10.008 s and 20.010 s,
        // each with the count of the lines it stands for.
        assert_eq!(lines, [0, 0, 0, 3333, 3333]);
        // Another reason on the same topic has its own budget.
        assert_eq!(l.check("/cam/color/image", "timestamp", 1), Verdict::Log { suppressed: 0 });
    }

    #[test]
    fn keys_are_bounded() {
        let l = RateLimiter::new(u64::MAX);
        for i in 0..5000 {
            let _ = l.check(&format!("/t{i}"), "bad_key", 0);
        }
        assert!(l.keys.lock().unwrap().len() <= RateLimiter::MAX_KEYS + 1);
    }

    /// A sink that blocks forever, like a pipe nobody reads.
    struct Stuck;
    impl std::io::Write for Stuck {
        fn write(&mut self, _: &[u8]) -> std::io::Result<usize> {
            std::thread::sleep(std::time::Duration::from_hours(1));
            Ok(0)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_stuck_stderr_drops_lines_instead_of_blocking() {
        let w = NonBlockingStderr::start_with(8, Stuck);
        for i in 0..10_000 {
            let mut line = w.make_writer();
            writeln!(line, "line {i}").unwrap();
        }
        // All 10 000 writes returned; all but the channel's room (and the one
        // line the stuck thread holds) were dropped and counted.
        assert!(w.dropped() >= 10_000 - 9, "{}", w.dropped());
    }
}
