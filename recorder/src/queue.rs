//! The bounded queue between the Zenoh callbacks and the writer thread,
//! bounded in bytes. Large messages block or drop by policy when it is
//! full; small ones have a reserve on top and never block.

use crate::config::OverflowPolicy;
use std::collections::VecDeque;
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

/// What was done with a pushed item.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pushed {
    /// Queued.
    Queued,
    /// Dropped (queue full under the drop policy, or small-message reserve exhausted).
    Dropped,
    /// The queue is closed.
    Closed,
}

struct State<T> {
    items: VecDeque<(T, u64)>,
    bytes: u64,
    peak_bytes: u64,
    closed: bool,
}

/// A FIFO bounded in bytes.
pub struct ByteQueue<T> {
    state: Mutex<State<T>>,
    not_empty: Condvar,
    not_full: Condvar,
    cap_bytes: u64,
    reserve_bytes: u64,
    small_bytes: u64,
}

impl<T> ByteQueue<T> {
    /// A queue of `cap_bytes` for everything plus `reserve_bytes` that only
    /// messages of at most `small_bytes` may use.
    #[must_use]
    pub fn new(cap_bytes: u64, reserve_bytes: u64, small_bytes: u64) -> Self {
        Self {
            state: Mutex::new(State { items: VecDeque::new(), bytes: 0, peak_bytes: 0, closed: false }),
            not_empty: Condvar::new(),
            not_full: Condvar::new(),
            cap_bytes,
            reserve_bytes,
            small_bytes,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State<T>> {
        // A panic while holding the lock leaves consistent state (plain
        // pushes and pops), so poisoning is not fatal.
        self.state.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Push an item of `size` bytes. Control items (`size` 0) always go in.
    pub fn push(&self, item: T, size: u64, policy: OverflowPolicy) -> Pushed {
        let mut st = self.lock();
        loop {
            if st.closed {
                return Pushed::Closed;
            }
            let fits = st.bytes + size <= self.cap_bytes || size == 0 || st.bytes == 0;
            let fits_reserve = size <= self.small_bytes && st.bytes + size <= self.cap_bytes + self.reserve_bytes;
            if fits || fits_reserve {
                break;
            }
            if size <= self.small_bytes || policy == OverflowPolicy::Drop {
                return Pushed::Dropped;
            }
            st = self.not_full.wait(st).unwrap_or_else(std::sync::PoisonError::into_inner);
        }
        st.bytes += size;
        st.peak_bytes = st.peak_bytes.max(st.bytes);
        st.items.push_back((item, size));
        drop(st);
        self.not_empty.notify_one();
        Pushed::Queued
    }

    /// Pop the oldest item, waiting at most until `deadline`. `None` on
    /// timeout, or when closed and drained.
    pub fn pop_until(&self, deadline: Instant) -> Option<T> {
        let mut st = self.lock();
        loop {
            if let Some((item, size)) = st.items.pop_front() {
                st.bytes -= size;
                drop(st);
                self.not_full.notify_all();
                return Some(item);
            }
            if st.closed {
                return None;
            }
            let now = Instant::now();
            if now >= deadline {
                return None;
            }
            st = self.not_empty.wait_timeout(st, deadline - now).unwrap_or_else(std::sync::PoisonError::into_inner).0;
        }
    }

    /// Refuse further pushes; pops drain what is queued.
    pub fn close(&self) {
        self.lock().closed = true;
        self.not_empty.notify_all();
        self.not_full.notify_all();
    }

    /// True once closed and empty.
    #[must_use]
    pub fn is_drained(&self) -> bool {
        let st = self.lock();
        st.closed && st.items.is_empty()
    }

    /// (items, bytes, peak bytes) queued now.
    #[must_use]
    pub fn depth(&self) -> (usize, u64, u64) {
        let st = self.lock();
        (st.items.len(), st.bytes, st.peak_bytes)
    }
}

/// A deadline `d` from now.
#[must_use]
pub fn after(d: Duration) -> Instant {
    Instant::now() + d
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn drop_policy_counts_and_small_messages_use_the_reserve() {
        let q = ByteQueue::new(100, 20, 10);
        assert_eq!(q.push(1, 60, OverflowPolicy::Drop), Pushed::Queued);
        assert_eq!(q.push(2, 50, OverflowPolicy::Drop), Pushed::Dropped);
        assert_eq!(q.push(3, 40, OverflowPolicy::Drop), Pushed::Queued);
        // Full for large messages; small ones still fit in the reserve...
        assert_eq!(q.push(4, 10, OverflowPolicy::Block), Pushed::Queued);
        assert_eq!(q.push(5, 10, OverflowPolicy::Block), Pushed::Queued);
        // ...until it is exhausted: then they drop rather than block.
        assert_eq!(q.push(6, 10, OverflowPolicy::Block), Pushed::Dropped);
        let got: Vec<i32> = std::iter::from_fn(|| q.pop_until(Instant::now())).collect();
        assert_eq!(got, vec![1, 3, 4, 5]);
    }

    #[test]
    fn block_policy_waits_for_the_writer() {
        let q = Arc::new(ByteQueue::new(100, 0, 0));
        assert_eq!(q.push(1, 90, OverflowPolicy::Block), Pushed::Queued);
        let q2 = Arc::clone(&q);
        let t = std::thread::spawn(move || q2.push(2, 90, OverflowPolicy::Block));
        std::thread::sleep(Duration::from_millis(50));
        assert_eq!(q.depth().0, 1, "second push is blocked");
        assert_eq!(q.pop_until(after(Duration::from_secs(1))), Some(1));
        assert_eq!(t.join().unwrap(), Pushed::Queued);
        assert_eq!(q.pop_until(after(Duration::from_secs(1))), Some(2));
        q.close();
        assert_eq!(q.push(3, 1, OverflowPolicy::Block), Pushed::Closed);
        assert!(q.pop_until(after(Duration::from_secs(1))).is_none());
    }
}
