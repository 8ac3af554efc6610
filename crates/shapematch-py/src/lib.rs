//! `shapematch._core`: the thin PyO3 layer over the core crate.
//!
//! It holds no math. Each function takes a C-contiguous `(B, n, n)` float32/float64 array
//! (the Python layer validates and reshapes), borrows its buffer without copying, releases the
//! GIL for the batched kernel, and hands the freshly allocated outputs to NumPy without copying.

mod align;
mod linalg;
mod sim;

use pyo3::prelude::*;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    linalg::register(m)?;
    align::register(m)?;
    sim::register(m)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
