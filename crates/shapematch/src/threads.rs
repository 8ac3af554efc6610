//! The thread pool that every parallel entry point runs on.
//!
//! Its size is `SHAPEMATCH_NUM_THREADS` when set (an integer from 1 to [`MAX_THREADS`]),
//! otherwise the number of available cores, and can be changed at run time with
//! [`set_num_threads`]. A dedicated pool rather than rayon's global one keeps the library's
//! setting independent of the caller's.

use crate::error::Error;
use crate::lane::Real;
use rayon::prelude::*;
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
        return Err(Error::InvalidThreadCount { max: MAX_THREADS });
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

/// Items per parallel job: large enough to amortise scheduling, small enough to balance.
const CHUNK_ITEMS: usize = 2048;

/// Split `input` and `outputs` into matching chunks of whole items and run `f` on each,
/// in parallel when there is more than one chunk. `f` gets the index of the chunk's first item.
pub(crate) fn run_chunked<T: Real, const K: usize>(
    input: &[T],
    item_len: usize,
    outputs: [(&str, &mut [T], usize); K],
    f: impl Fn(usize, &[T], [&mut [T]; K]) + Sync,
) -> Result<(), Error> {
    if !input.len().is_multiple_of(item_len) {
        return Err(Error::PartialItem {
            len: input.len(),
            item_len,
        });
    }
    let count = input.len() / item_len;
    for (name, buf, stride) in &outputs {
        if buf.len() != count * stride {
            return Err(Error::BufferLength {
                buffer: (*name).to_string(),
                expected: count * stride,
                got: buf.len(),
            });
        }
    }
    let strides = outputs.each_ref().map(|o| o.2);
    let mut rest = outputs.map(|o| o.1);
    let mut jobs = Vec::with_capacity(count.div_ceil(CHUNK_ITEMS));
    for first in (0..count).step_by(CHUNK_ITEMS) {
        let n = CHUNK_ITEMS.min(count - first);
        let mut k = 0;
        let chunk = rest.each_mut().map(|buf| {
            let (head, tail) = core::mem::take(buf).split_at_mut(n * strides[k]);
            *buf = tail;
            k += 1;
            head
        });
        jobs.push((
            first,
            &input[first * item_len..(first + n) * item_len],
            chunk,
        ));
    }
    if jobs.len() <= 1 {
        jobs.into_iter()
            .for_each(|(first, a, out)| f(first, a, out));
    } else {
        install(|| {
            jobs.into_par_iter()
                .for_each(|(first, a, out)| f(first, a, out))
        });
    }
    Ok(())
}

/// Items per parallel job for point sets of `n` points: about 16k points.
pub(crate) fn items_per_job(n: usize) -> usize {
    (16_384 / n).max(1)
}

/// Items per parallel job of [`by_jobs`]: [`items_per_job`] rounded up to whole groups of
/// `group` items.
pub(crate) fn group_items_per_job(n: usize, group: usize) -> usize {
    items_per_job(n).next_multiple_of(group)
}

/// `run(first, chunk)` over `out` (one slot per item of `n` points) in parallel jobs of
/// whole groups of `group` items, or in one where the batch is small.
pub(crate) fn by_jobs<O: Send>(
    out: &mut [O],
    n: usize,
    group: usize,
    run: impl Fn(usize, &mut [O]) -> Result<(), Error> + Sync,
) -> Result<(), Error> {
    let per_job = group_items_per_job(n, group);
    if out.len() <= per_job {
        return run(0, out);
    }
    install(|| {
        out.par_chunks_mut(per_job)
            .enumerate()
            .try_for_each(|(j, chunk)| run(j * per_job, chunk))
    })
}
