//! Fallible allocation: every buffer whose size the caller's input decides is had through
//! these, so that a batch or a world too large for memory is an [`Error::OutOfMemory`] (a
//! `MemoryError` in Python) instead of an abort that takes the process with it.

use crate::error::Error;

/// An empty `Vec` with room for `n` values, or [`Error::OutOfMemory`] (a huge batch must not
/// abort the process).
pub fn with_capacity<R>(n: usize) -> Result<Vec<R>, Error> {
    let mut v = Vec::new();
    v.try_reserve_exact(n).map_err(|_| Error::OutOfMemory {
        bytes: n.saturating_mul(size_of::<R>()),
    })?;
    Ok(v)
}

/// Room for `extra` more values in `v`, or [`Error::OutOfMemory`] (nothing to do where the
/// room is there already, as in every step after the first).
pub(crate) fn reserve<T>(v: &mut Vec<T>, extra: usize) -> Result<(), Error> {
    v.try_reserve(extra).map_err(|_| Error::OutOfMemory {
        bytes: extra.saturating_mul(size_of::<T>()),
    })
}

/// `n` copies of `value`, or [`Error::OutOfMemory`].
pub(crate) fn filled<T: Clone>(value: T, n: usize) -> Result<Vec<T>, Error> {
    let mut v = with_capacity(n)?;
    v.resize(n, value);
    Ok(v)
}
