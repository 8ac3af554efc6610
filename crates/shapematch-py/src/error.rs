//! The core's errors as Python exceptions: the one place that decides, by the error's
//! variant, which exception a refusal becomes.
//!
//! - memory that cannot be had: `MemoryError`;
//! - threads the system refused: `RuntimeError`;
//! - a singular item of a batched inverse: NumPy's `LinAlgError` (args: message, flat index
//!   of the item);
//! - a simulation step that would overflow: `OverflowError`;
//! - everything else: `ValueError`. Refusals of an input's values (a non-finite coordinate
//!   or weight, a negative weight, all-zero weights) also carry what they are about as the
//!   attributes `kind` (`"non_finite"`, `"negative_weight"`, `"zero_weights"`), `argument`,
//!   `item` (in the flat batch) and `point` (-1 where none), so that the Python layer can
//!   name the index in the caller's own shapes without reading the message.

use pyo3::exceptions::{PyMemoryError, PyOverflowError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use shapematch::Error;

/// `e` as the Python exception the module docs give for its variant; any of the core's error
/// types (an allocation's, the simulator's) goes through the core's [`Error`] it becomes.
pub(crate) fn py_err(e: impl Into<Error>) -> PyErr {
    let e: Error = e.into();
    let message = e.to_string();
    let input = match &e {
        Error::NonFinite {
            argument,
            item,
            point,
        } => Some(("non_finite", argument.as_str(), *item as i64, *point as i64)),
        Error::NegativeWeight { item, point } => {
            Some(("negative_weight", "weights", *item as i64, *point as i64))
        }
        Error::ZeroWeights { item } => Some(("zero_weights", "weights", *item as i64, -1)),
        _ => None,
    };
    match e {
        Error::OutOfMemory { .. } => PyMemoryError::new_err(message),
        Error::ThreadPool { .. } => PyRuntimeError::new_err(message),
        Error::Overflow { .. } => PyOverflowError::new_err(message),
        Error::Singular { index } => Python::attach(|py| {
            let exc = py
                .import("numpy.linalg")
                .and_then(|m| m.getattr("LinAlgError"))
                .and_then(|cls| cls.call1((message, index)));
            match exc {
                Ok(exc) => PyErr::from_value(exc),
                Err(err) => err,
            }
        }),
        _ => {
            let err = PyValueError::new_err(message);
            if let Some((kind, argument, item, point)) = input {
                Python::attach(|py| {
                    let value = err.value(py);
                    let set = [
                        value.setattr("kind", kind),
                        value.setattr("argument", argument),
                        value.setattr("item", item),
                        value.setattr("point", point),
                    ];
                    set.into_iter().find_map(Result::err).unwrap_or(err)
                })
            } else {
                err
            }
        }
    }
}
