//! The simulator's own errors, turned into the crate's [`Error`] at its face (`?` or `into`
//! in a caller that returns it; the binding maps that to Python's exceptions).

use core::fmt;

use crate::alloc::OutOfMemory;
use crate::error::Error;

/// Everything the simulator can refuse.
#[derive(Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum SimError {
    /// A body given to the world is not valid.
    InvalidBody {
        /// What is wrong with it.
        reason: String,
    },
    /// A parameter (world setting, time step, force, state array) is out of range.
    InvalidParameter {
        /// The parameter's name (`"contact_radius"`, `"h"`, ...).
        name: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A step would have left a non-finite position or velocity (values near the largest
    /// float); the world is left as it was before the step.
    Overflow {
        /// The first particle affected.
        particle: usize,
    },
    /// The memory for a body, a step's buffers or its contacts could not be allocated; the
    /// world is left as it was.
    OutOfMemory {
        /// Bytes asked for.
        bytes: usize,
    },
}

impl From<OutOfMemory> for SimError {
    fn from(e: OutOfMemory) -> Self {
        SimError::OutOfMemory { bytes: e.bytes }
    }
}

impl From<SimError> for Error {
    fn from(e: SimError) -> Self {
        match e {
            SimError::InvalidBody { reason } => Error::InvalidBody { reason },
            SimError::InvalidParameter { name, reason } => Error::InvalidParameter { name, reason },
            SimError::Overflow { particle } => Error::Overflow { particle },
            SimError::OutOfMemory { bytes } => Error::OutOfMemory { bytes },
        }
    }
}

/// The message of the crate's [`Error`] it becomes, so that both say the same.
impl fmt::Display for SimError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        Error::from(self.clone()).fmt(f)
    }
}

impl std::error::Error for SimError {}
