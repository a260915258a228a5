//! The crate's own async runtime, so that its callers stay synchronous
//! (rayon workers, the recorder's uploader thread, command-line tools).

use std::future::Future;
use std::sync::Mutex;
use tokio::runtime::Runtime;

/// The runtime of every request (two workers: requests wait on the
/// network, not on the CPU), one per process: a child forked after the
/// runtime started (a PyTorch DataLoader worker) has none of its threads,
/// so it makes its own (the parent's is left alone, never dropped).
pub(crate) fn runtime() -> &'static Runtime {
    static RT: Mutex<Option<(u32, &'static Runtime)>> = Mutex::new(None);
    let pid = std::process::id();
    let mut slot = RT.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    match *slot {
        Some((owner, rt)) if owner == pid => rt,
        _ => {
            let rt: &'static Runtime = Box::leak(Box::new(
                tokio::runtime::Builder::new_multi_thread()
                    .worker_threads(2)
                    .thread_name("donkit-storage")
                    .enable_all()
                    .build()
                    .expect("the storage runtime starts (threads and the I/O driver)"),
            ));
            *slot = Some((pid, rt));
            rt
        }
    }
}

/// Run `f` to completion from synchronous code. From inside another
/// runtime (where blocking on a future would panic) it runs on a scoped
/// thread of its own.
pub(crate) fn block_on<F>(f: F) -> F::Output
where
    F: Future + Send,
    F::Output: Send,
{
    if tokio::runtime::Handle::try_current().is_ok() {
        std::thread::scope(|s| s.spawn(|| runtime().block_on(f)).join().expect("the storage thread does not panic"))
    } else {
        runtime().block_on(f)
    }
}

/// rustls' process-wide crypto provider: ring, the workspace's one (the
/// HTTP client is built without a provider of its own).
#[allow(deprecated, reason = "zenoh's TLS transport links ring; aws-lc-rs would add a C and CMake build")]
pub(crate) fn install_crypto_provider() {
    // An error means one is installed already (ours, or the process's own).
    let _ = rustls::crypto::ring::default_provider().install_default();
}
