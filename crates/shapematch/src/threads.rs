//! The thread pool that every parallel entry point runs on.
//!
//! Its size is `SHAPEMATCH_NUM_THREADS` when set (a positive integer), otherwise the number of
//! available cores, and can be changed at run time with [`set_num_threads`]. A dedicated pool
//! rather than rayon's global one keeps the library's setting independent of the caller's.

use crate::error::Error;
use rayon::{ThreadPool, ThreadPoolBuilder};
use std::sync::{Arc, OnceLock, RwLock};

static POOL: OnceLock<RwLock<Arc<ThreadPool>>> = OnceLock::new();

fn build(n: usize) -> Arc<ThreadPool> {
    Arc::new(
        ThreadPoolBuilder::new()
            .num_threads(n)
            .thread_name(|i| format!("shapematch-{i}"))
            .build()
            .expect("a thread pool of at least one thread can be built"),
    )
}

fn pool() -> &'static RwLock<Arc<ThreadPool>> {
    POOL.get_or_init(|| {
        let from_env = std::env::var("SHAPEMATCH_NUM_THREADS")
            .ok()
            .and_then(|v| v.parse().ok());
        let n = from_env
            .filter(|&n: &usize| n > 0)
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        RwLock::new(build(n))
    })
}

/// Number of threads batched work runs on.
pub fn num_threads() -> usize {
    pool().read().expect("pool lock").current_num_threads()
}

/// Run batched work on `n` threads from now on.
///
/// # Errors
/// [`Error::InvalidThreadCount`] for `n = 0`.
pub fn set_num_threads(n: usize) -> Result<(), Error> {
    if n == 0 {
        return Err(Error::InvalidThreadCount);
    }
    *pool().write().expect("pool lock") = build(n);
    Ok(())
}

/// Run `f` on the pool (rayon parallel iterators inside it use the pool's threads).
pub(crate) fn install<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    let p = pool().read().expect("pool lock").clone();
    p.install(f)
}
