//! Fallible allocation: every buffer whose size the caller's input decides is had through
//! these, so that a batch or a world too large for memory is an [`OutOfMemory`] (the core's
//! [`Error::OutOfMemory`], a `MemoryError` in Python) instead of an abort that takes the
//! process with it.

use crate::error::Error;

/// An allocation the system refused: the error of this module's functions, which `?` turns
/// into [`Error::OutOfMemory`] (or the simulator's own error).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct OutOfMemory {
    /// Bytes asked for.
    pub bytes: usize,
}

impl From<OutOfMemory> for Error {
    fn from(e: OutOfMemory) -> Self {
        Error::OutOfMemory { bytes: e.bytes }
    }
}

/// An empty `Vec` with room for `n` values, or [`OutOfMemory`] (a huge batch must not
/// abort the process).
pub fn with_capacity<R>(n: usize) -> Result<Vec<R>, OutOfMemory> {
    let mut v = Vec::new();
    v.try_reserve_exact(n).map_err(|_| OutOfMemory {
        bytes: n.saturating_mul(size_of::<R>()),
    })?;
    Ok(v)
}

/// Room for `extra` more values in `v`, or [`OutOfMemory`] (nothing to do where the
/// room is there already, as in every step after the first).
pub(crate) fn reserve<T>(v: &mut Vec<T>, extra: usize) -> Result<(), OutOfMemory> {
    v.try_reserve(extra).map_err(|_| OutOfMemory {
        bytes: extra.saturating_mul(size_of::<T>()),
    })
}

/// `n` copies of `value`, or [`OutOfMemory`].
pub(crate) fn filled<T: Clone>(value: T, n: usize) -> Result<Vec<T>, OutOfMemory> {
    let mut v = with_capacity(n)?;
    v.resize(n, value);
    Ok(v)
}
