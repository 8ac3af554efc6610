//! The all-vs-all RMSD matrix of float32 frames.

use numpy::{PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use shapematch::pairwise::{rmsd_matrix as core_matrix, Layout};

use crate::error::py_err;
use crate::linalg::c_order;

/// The RMSD matrix of float32 frames `a` `(F, n, d)` against `b` (or against themselves)
/// into `out` (see `shapematch::pairwise`): `layout` "block", "square" or "condensed", all
/// arrays C-contiguous float32, `weights` `(n,)` or None. `progress(pairs)` is called with
/// the GIL after each band of rows (and Python's signals checked), so Ctrl-C stops it.
#[pyfunction]
#[pyo3(signature = (a, b, weights, layout, out, progress=None))]
fn rmsd_matrix<'py>(
    py: Python<'py>,
    a: PyReadonlyArrayDyn<'py, f32>,
    b: Option<PyReadonlyArrayDyn<'py, f32>>,
    weights: Option<PyReadonlyArrayDyn<'py, f32>>,
    layout: &str,
    out: &Bound<'py, PyArrayDyn<f32>>,
    progress: Option<Py<PyAny>>,
) -> PyResult<()> {
    let layout = match layout {
        "block" => Layout::Block,
        "square" => Layout::Square,
        "condensed" => Layout::Condensed,
        other => return Err(PyValueError::new_err(format!("unknown layout {other:?}"))),
    };
    let (n, d) = match a.shape() {
        &[_, n, d] if d == 2 || d == 3 => (n, d),
        _ => {
            return Err(PyValueError::new_err(
                "frames must have shape (F, n, 2 or 3)",
            ))
        }
    };
    if let Some(b) = &b {
        if b.shape().len() != 3 || b.shape()[1..] != [n, d] {
            return Err(PyValueError::new_err(
                "a and b must have the same atoms and dimension",
            ));
        }
    }
    let a = c_order(&a, "a")?;
    let b = b.as_ref().map(|b| c_order(b, "b")).transpose()?;
    let w = weights
        .as_ref()
        .map(|w| c_order(w, "weights"))
        .transpose()?;
    let mut rw = out.try_readwrite().map_err(|_| {
        PyValueError::new_err("out must be writeable and share no memory with the frames")
    })?;
    let out = rw
        .as_slice_mut()
        .map_err(|_| PyValueError::new_err("out must be C-contiguous"))?;
    // The first error of the callback (or a signal), raised once the core has stopped.
    let mut raised: Option<PyErr> = None;
    let step = |pairs: usize| {
        Python::attach(|py| {
            let r = py.check_signals().and_then(|()| match &progress {
                Some(f) => f.call1(py, (pairs,)).map(drop),
                None => Ok(()),
            });
            r.map_err(|e| raised = Some(e)).is_ok()
        })
    };
    let done = py.detach(|| match d {
        2 => core_matrix::<2>(a, b, n, w, layout, out, step),
        _ => core_matrix::<3>(a, b, n, w, layout, out, step),
    });
    match (done, raised) {
        (_, Some(e)) => Err(e),
        (r, None) => r.map_err(py_err),
    }
}

/// Pairs of `rmsd_matrix` that took the two-pass alignment instead of the one-pass value,
/// since the process started (a diagnostic for benchmarks and tests).
#[pyfunction]
fn pair_fallbacks() -> usize {
    shapematch::pairwise::pair_fallbacks()
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(rmsd_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(pair_fallbacks, m)?)?;
    Ok(())
}
