//! The thread pool that every parallel entry point runs on.
//!
//! Its size is `SHAPEMATCH_NUM_THREADS` when set (an integer from 1 to [`MAX_THREADS`]),
//! otherwise the number of available cores, and can be changed at run time with
//! [`set_num_threads`]. A dedicated pool rather than rayon's global one keeps the library's
//! setting independent of the caller's.

use crate::error::Error;
use rayon::{ThreadPool, ThreadPoolBuilder};
use std::sync::{Arc, Mutex, OnceLock, RwLock};

/// The most threads a pool may have: far more than any machine has cores. Without a cap, a
/// pool of 10⁵ or 2⁴⁰ threads gave no answer in 40 s (reported; rayon sizes its registry up
/// front and the system is asked for every thread and its stack before it refuses).
pub const MAX_THREADS: usize = 1024;

/// The pool, or `None` where the system refused even one thread at start-up: then batched
/// work runs on the calling thread.
static POOL: OnceLock<RwLock<Option<Arc<ThreadPool>>>> = OnceLock::new();

fn build(n: usize) -> Result<Arc<ThreadPool>, Error> {
    let started = Mutex::new(Vec::new());
    let built = ThreadPoolBuilder::new()
        .num_threads(n)
        .spawn_handler(|worker| {
            let name = format!("shapematch-{}", worker.index());
            let handle = std::thread::Builder::new()
                .name(name)
                .spawn(|| worker.run())?;
            started
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push(handle);
            Ok(())
        })
        .build();
    match built {
        // The workers live as long as the pool; their handles are not needed.
        Ok(pool) => Ok(Arc::new(pool)),
        Err(e) => {
            // The workers already started are told to stop; wait until they have, so that
            // their stacks are given back before the caller goes on (a pool refused for want
            // of memory must not leave less of it behind).
            for handle in started.into_inner().unwrap_or_else(|e| e.into_inner()) {
                let _ = handle.join();
            }
            Err(Error::ThreadPool {
                threads: n,
                reason: e.to_string(),
            })
        }
    }
}

fn pool() -> &'static RwLock<Option<Arc<ThreadPool>>> {
    POOL.get_or_init(|| {
        let from_env = std::env::var("SHAPEMATCH_NUM_THREADS")
            .ok()
            .and_then(|v| v.parse().ok());
        let n = from_env
            .filter(|n: &usize| (1..=MAX_THREADS).contains(n))
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        RwLock::new(build(n).or_else(|_| build(1)).ok())
    })
}

/// The current pool. A poisoned lock (a panic while replacing the pool) still holds a valid
/// pool, so it is used as it is.
fn current() -> Option<Arc<ThreadPool>> {
    pool().read().unwrap_or_else(|e| e.into_inner()).clone()
}

/// Number of threads batched work runs on.
pub fn num_threads() -> usize {
    current().map_or(1, |p| p.current_num_threads())
}

/// Run batched work on `n` threads from now on.
///
/// # Errors
/// [`Error::InvalidThreadCount`] for `n = 0` or above [`MAX_THREADS`]; [`Error::ThreadPool`]
/// where the system refuses the threads, and then the pool in use stays as it was.
pub fn set_num_threads(n: usize) -> Result<(), Error> {
    if !(1..=MAX_THREADS).contains(&n) {
        return Err(Error::InvalidThreadCount);
    }
    let new = build(n)?;
    *pool().write().unwrap_or_else(|e| e.into_inner()) = Some(new);
    Ok(())
}

/// Run `f` on the calling thread with a scope whose spawned jobs run on the pool (`None`
/// where there is no pool), so that the caller can watch the work while it runs; the scope
/// ends once every job has.
pub(crate) fn in_place_scope<'scope, R>(f: impl FnOnce(Option<&rayon::Scope<'scope>>) -> R) -> R {
    match current() {
        Some(p) => p.in_place_scope(|s| f(Some(s))),
        None => f(None),
    }
}

/// Run `f` on the pool (rayon parallel iterators inside it use the pool's threads).
pub(crate) fn install<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    match current() {
        Some(p) => p.install(f),
        None => f(),
    }
}
