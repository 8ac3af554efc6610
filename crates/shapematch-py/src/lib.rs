//! `shapematch._core`: the thin PyO3 layer over the core crate.
//!
//! It holds no math. Each function takes a C-contiguous `(B, n, n)` float32/float64 array
//! (the Python layer validates and reshapes), borrows its buffer without copying, releases the
//! GIL for the batched kernel, and hands the freshly allocated outputs to NumPy without copying.
//!
//! Nothing here may panic: a panic reaches Python as `PanicException`, a `BaseException`
//! that `except Exception` does not catch. Every failure is a `PyErr` instead.
#![deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

/// Runs `f::<T>(py, first, args…)` for the dtype `T` of the array `first` (the Python layer
/// makes all the arrays of one call share it).
macro_rules! by_dtype {
    ($f:ident, $py:expr, $first:expr $(, $arg:expr)*) => {{
        if $first.cast::<numpy::PyArrayDyn<f32>>().is_ok() {
            $f::<f32>($py, $first $(, $arg)*)
        } else if $first.cast::<numpy::PyArrayDyn<f64>>().is_ok() {
            $f::<f64>($py, $first $(, $arg)*)
        } else {
            Err(pyo3::exceptions::PyTypeError::new_err(
                "expected float32 or float64 arrays",
            ))
        }
    }};
}

mod align;
mod error;
mod grad;
mod icp;
mod linalg;
mod pairwise;
mod sim;
mod voxels;

use pyo3::prelude::*;

/// Number of threads batched work runs on.
///
/// Returns
/// -------
/// int
///     From 1 to 1024: ``SHAPEMATCH_NUM_THREADS``, the number of cores, or what
///     :func:`set_num_threads` set.
///
/// Examples
/// --------
/// >>> import shapematch
/// >>> 1 <= shapematch.num_threads() <= 1024
/// True
#[pyfunction]
fn num_threads() -> usize {
    shapematch::threads::num_threads()
}

/// Run batched work on `n` threads from now on (also set by `SHAPEMATCH_NUM_THREADS`).
///
/// Parameters
/// ----------
/// n : int
///     From 1 to 1024.
///
/// Raises
/// ------
/// ValueError
///     For `n` out of range; `TypeError` for a value that is not an integer.
/// RuntimeError
///     Where the system refuses the threads; the pool in use stays.
///
/// Examples
/// --------
/// >>> import shapematch
/// >>> before = shapematch.num_threads()
/// >>> shapematch.set_num_threads(1)
/// >>> shapematch.num_threads()
/// 1
/// >>> shapematch.set_num_threads(before)
#[pyfunction]
fn set_num_threads(n: &Bound<'_, PyAny>) -> PyResult<()> {
    // Any integer (Python's, NumPy's: `__index__`), and one outside usize is out of range like
    // any other (a bare `usize` argument would make -1 an `OverflowError`).
    let index = n
        .call_method0("__index__")
        .ok()
        .filter(|_| !n.is_instance_of::<pyo3::types::PyBool>());
    let Some(index) = index else {
        return Err(pyo3::exceptions::PyTypeError::new_err(format!(
            "n (the number of threads) must be an integer, got {}",
            n.get_type().name()?
        )));
    };
    let n: usize = index.extract().unwrap_or(0);
    shapematch::threads::set_num_threads(n).map_err(error::py_err)
}

/// The instruction set the batched kernels use: "avx512", "avx2" or "baseline".
///
/// Every level gives the same results bit for bit; `SHAPEMATCH_SIMD=avx2` or
/// `SHAPEMATCH_SIMD=baseline` caps it.
///
/// Returns
/// -------
/// str
///     The level.
///
/// Examples
/// --------
/// >>> import shapematch
/// >>> shapematch.simd_level() in ("avx512", "avx2", "baseline")
/// True
#[pyfunction]
fn simd_level() -> &'static str {
    match shapematch::simd::simd_level() {
        shapematch::simd::SimdLevel::Avx512 => "avx512",
        shapematch::simd::SimdLevel::Avx2 => "avx2",
        shapematch::simd::SimdLevel::Baseline => "baseline",
    }
}

/// Float32 frames aligned against one reference that took the two-pass way instead of the
/// one-pass sums, since the process started (a diagnostic for benchmarks and tests).
#[pyfunction]
fn frame_fallbacks() -> usize {
    shapematch::align::batch::frame_fallbacks()
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(set_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(simd_level, m)?)?;
    m.add_function(wrap_pyfunction!(frame_fallbacks, m)?)?;
    linalg::register(m)?;
    align::register(m)?;
    icp::register_functions(m)?;
    sim::register(m)?;
    pairwise::register(m)?;
    grad::register(m)?;
    voxels::register(m)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
