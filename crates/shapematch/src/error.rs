//! The one error type of the core.

use core::fmt;

/// Everything the core can refuse, each variant saying what went wrong.
#[derive(Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Error {
    /// A buffer's length does not fit the batch: `expected` elements were needed.
    BufferLength {
        /// Which buffer (`"input"`, `"u"`, ...).
        buffer: String,
        /// Elements required by the batch size.
        expected: usize,
        /// Elements given.
        got: usize,
    },
    /// The input's length is not a whole number of items.
    PartialItem {
        /// Elements given.
        len: usize,
        /// Elements per item.
        item_len: usize,
    },
    /// An item of a batched inverse is exactly singular (the first such item).
    Singular {
        /// Index of the item in the batch.
        index: usize,
    },
    /// A point set has no points.
    NoPoints,
    /// A coordinate (or weight) is NaN or infinite: the first such one.
    NonFinite {
        /// Which input (`"source"`, `"target"`, `"weights"`).
        argument: String,
        /// Item of the batch.
        item: usize,
        /// Point within the item.
        point: usize,
    },
    /// A weight is negative: the first such one.
    NegativeWeight {
        /// Item of the batch.
        item: usize,
        /// Point within the item.
        point: usize,
    },
    /// Every weight of an item is zero, so the fit is undefined.
    ZeroWeights {
        /// Item of the batch.
        item: usize,
    },
    /// A thread count of zero, or above the cap ([`crate::threads::MAX_THREADS`]), was
    /// asked for.
    InvalidThreadCount {
        /// The cap.
        max: usize,
    },
    /// The system refused the threads of a new pool (the old pool stays in use).
    ThreadPool {
        /// Threads asked for.
        threads: usize,
        /// The system's reason.
        reason: String,
    },
    /// The memory for a batch's results could not be allocated.
    OutOfMemory {
        /// Bytes asked for.
        bytes: usize,
    },
    /// A body given to the simulator is not valid (the simulator's own error converted).
    InvalidBody {
        /// What is wrong with it.
        reason: String,
    },
    /// A parameter is out of range: a simulator setting (world setting, time step, force) or
    /// a voxel grid's side or origin.
    InvalidParameter {
        /// The parameter's name (`"contact_radius"`, `"h"`, ...).
        name: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A simulation step would have left a non-finite position or velocity (values near the
    /// largest float); the world is left as it was before the step (the simulator's own
    /// error converted).
    Overflow {
        /// The first particle affected.
        particle: usize,
    },
    /// The caller's progress callback asked to stop (the output is partly written).
    Interrupted,
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::BufferLength {
                buffer,
                expected,
                got,
            } => {
                write!(
                    f,
                    "buffer `{buffer}` has {got} elements, the batch needs {expected}"
                )
            }
            Error::PartialItem { len, item_len } => write!(
                f,
                "input of {len} elements is not a whole number of items of {item_len}"
            ),
            Error::Singular { index } => write!(f, "matrix {index} of the batch is singular"),
            Error::NoPoints => write!(f, "the point sets have no points"),
            Error::NonFinite {
                argument,
                item,
                point,
            } => write!(
                f,
                "{argument} item {item}, point {point} is not finite (NaN or infinite)"
            ),
            Error::NegativeWeight { item, point } => {
                write!(f, "weights item {item}, point {point} is negative")
            }
            Error::ZeroWeights { item } => write!(f, "weights of item {item} are all zero"),
            Error::InvalidBody { reason } => write!(f, "invalid body: {reason}"),
            Error::InvalidParameter { name, reason } => write!(f, "{name} {reason}"),
            Error::Overflow { particle } => write!(
                f,
                "the step would make particle {particle}'s position or velocity overflow; \
                 the world is left as it was"
            ),
            Error::Interrupted => write!(f, "interrupted"),
            Error::InvalidThreadCount { max } => {
                write!(f, "the number of threads must be from 1 to {max}")
            }
            Error::ThreadPool { threads, reason } => {
                write!(f, "could not start a pool of {threads} threads: {reason}")
            }
            Error::OutOfMemory { bytes } => {
                write!(f, "could not allocate {bytes} bytes for the results")
            }
        }
    }
}

impl std::error::Error for Error {}
