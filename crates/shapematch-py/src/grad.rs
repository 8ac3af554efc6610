//! The gradients of `shapematch.torch`'s CPU path: the core's `grad` kernels on the tensors'
//! own memory (NumPy views of them), the GIL released.

use crate::align::writable;
use crate::error::py_err;
use crate::linalg::{c_order, elements};
use numpy::{Element, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use shapematch::grad::{
    eigh_gradient as eigh_kernel, pair_moments as moments_kernel, polar_gradient as polar_kernel,
    rmsd_gradient as kernel, svd_gradient as svd_kernel, FactorGradients, Gradients, RmsdFits,
};
use shapematch::Real;

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(rmsd_gradient, m)?)?;
    m.add_function(wrap_pyfunction!(polar_gradient, m)?)?;
    m.add_function(wrap_pyfunction!(pair_moments, m)?)?;
    m.add_function(wrap_pyfunction!(factors_gradient, m)?)?;
    Ok(())
}

/// ∂(Σ upstream · rmsd) written into `grad_source`, `grad_target`, `grad_weights` (each the
/// shape of its input, C-contiguous; None: not wanted) from the forward's fits. `source`
/// and `target` `(B or 1, n, d)`, `weights` `(B or 1, n)` or None, `linear` (`c R`)
/// `(B, d, d)`, `rmsd` and `upstream` `(B,)`, all of one dtype;
/// `align` `(B, 2d + d² + 1)` float64 or None: the rest of the alignment's derivative
/// (`grad::align_terms_len`).
#[pyfunction]
#[pyo3(signature = (source, target, weights, linear, rmsd, upstream,
    grad_source=None, grad_target=None, grad_weights=None, align=None))]
#[allow(clippy::too_many_arguments)]
fn rmsd_gradient<'py>(
    py: Python<'py>,
    source: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    weights: Option<&Bound<'py, PyAny>>,
    linear: &Bound<'py, PyAny>,
    rmsd: &Bound<'py, PyAny>,
    upstream: &Bound<'py, PyAny>,
    grad_source: Option<&Bound<'py, PyAny>>,
    grad_target: Option<&Bound<'py, PyAny>>,
    grad_weights: Option<&Bound<'py, PyAny>>,
    align: Option<&Bound<'py, PyAny>>,
) -> PyResult<()> {
    let fits = [linear, rmsd, upstream];
    let grads = [grad_source, grad_target, grad_weights];
    by_dtype!(rmsd_typed, py, source, target, weights, fits, grads, align)
}

/// A read-only borrow of an input array of dtype `T`.
fn read<'py, T: Element>(a: &Bound<'py, PyAny>) -> PyResult<PyReadonlyArrayDyn<'py, T>> {
    a.extract()
}

/// `(n, d)` of a `(B, n, d)` point stack.
fn points_shape(shape: &[usize]) -> PyResult<(usize, usize)> {
    match shape[..] {
        [_, n, d] if d == 2 || d == 3 => Ok((n, d)),
        _ => Err(PyValueError::new_err(
            "source must have shape (B, n, 2 or 3)",
        )),
    }
}

/// `n` of a `(B, n, n)` matrix stack, `n` 2 or 3.
fn matrix_size(what: &str, shape: &[usize]) -> PyResult<usize> {
    match shape[..] {
        [_, n, m] if n == m && (n == 2 || n == 3) => Ok(n),
        _ => Err(PyValueError::new_err(format!(
            "{what} must have shape (B, 2, 2) or (B, 3, 3)"
        ))),
    }
}

#[allow(clippy::too_many_arguments)]
fn rmsd_typed<'py, T: Real + Element>(
    py: Python<'py>,
    source: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    weights: Option<&Bound<'py, PyAny>>,
    fits: [&Bound<'py, PyAny>; 3],
    grads: [Option<&Bound<'py, PyAny>>; 3],
    align: Option<&Bound<'py, PyAny>>,
) -> PyResult<()> {
    let align = align.map(read::<f64>).transpose()?;
    let (source, target) = (read::<T>(source)?, read::<T>(target)?);
    let weights = weights.map(read::<T>).transpose()?;
    let fits = fits.map(read::<T>);
    let (n, d) = points_shape(source.shape())?;
    let [gs, gt, gw] = grads.map(|g| g.map(writable::<T>).transpose());
    let (mut gs, mut gt, mut gw) = (gs?, gt?, gw?);
    let [linear, rmsd, upstream] = fits;
    let (linear, rmsd, upstream) = (linear?, rmsd?, upstream?);
    let fits = RmsdFits {
        linear: c_order(&linear, "linear")?,
        rmsd: c_order(&rmsd, "rmsd")?,
        upstream: c_order(&upstream, "upstream")?,
        align: align
            .as_ref()
            .map(|a| c_order(a, "align terms"))
            .transpose()?,
    };
    let out = Gradients {
        source: gs.as_mut().map(elements).transpose()?,
        target: gt.as_mut().map(elements).transpose()?,
        weights: gw.as_mut().map(elements).transpose()?,
    };
    let source = c_order(&source, "source")?;
    let target = c_order(&target, "target")?;
    let weights = weights
        .as_ref()
        .map(|w| c_order(w, "weights"))
        .transpose()?;
    py.detach(|| match d {
        2 => kernel::<T, 2>(source, target, weights, n, fits, out),
        _ => kernel::<T, 3>(source, target, weights, n, fits, out),
    })
    .map_err(py_err)
}

/// Ā of the polar decomposition of every matrix of `a` `(B, n, n)` from the loss's
/// derivatives in the rotation and the stretch (each `(B, n, n)` or None), written into
/// `out` `(B, n, n)`; all C-contiguous, of one dtype.
#[pyfunction]
#[pyo3(signature = (a, grad_rotation, grad_stretch, out))]
fn polar_gradient<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    grad_rotation: Option<&Bound<'py, PyAny>>,
    grad_stretch: Option<&Bound<'py, PyAny>>,
    out: &Bound<'py, PyAny>,
) -> PyResult<()> {
    by_dtype!(polar_typed, py, a, grad_rotation, grad_stretch, out)
}

fn polar_typed<'py, T: Real + Element>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    grad_rotation: Option<&Bound<'py, PyAny>>,
    grad_stretch: Option<&Bound<'py, PyAny>>,
    out: &Bound<'py, PyAny>,
) -> PyResult<()> {
    let a = read::<T>(a)?;
    let n = matrix_size("a", a.shape())?;
    let g_r = grad_rotation.map(read::<T>).transpose()?;
    let g_s = grad_stretch.map(read::<T>).transpose()?;
    let mut o = writable::<T>(out)?;
    let o = elements(&mut o)?;
    let a = c_order(&a, "a")?;
    let g_r = g_r
        .as_ref()
        .map(|g| c_order(g, "rotation gradient"))
        .transpose()?;
    let g_s = g_s
        .as_ref()
        .map(|g| c_order(g, "stretch gradient"))
        .transpose()?;
    py.detach(|| match n {
        2 => polar_kernel::<T, 2>(a, g_r, g_s, o),
        _ => polar_kernel::<T, 3>(a, g_r, g_s, o),
    })
    .map_err(py_err)
}

/// Each item's x̄, ȳ and H = Σ wᵢ x′ᵢ y′ᵢᵀ in float64, written into `out` `(B, 2d + d²)`:
/// `source` and `target` `(B or 1, n, d)`, `weights` `(B or 1, n)` or None, of one dtype,
/// C-contiguous.
#[pyfunction]
#[pyo3(signature = (source, target, weights, out))]
fn pair_moments<'py>(
    py: Python<'py>,
    source: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    weights: Option<&Bound<'py, PyAny>>,
    out: &Bound<'py, PyAny>,
) -> PyResult<()> {
    by_dtype!(moments_typed, py, source, target, weights, out)
}

fn moments_typed<'py, T: Real + Element>(
    py: Python<'py>,
    source: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    weights: Option<&Bound<'py, PyAny>>,
    out: &Bound<'py, PyAny>,
) -> PyResult<()> {
    let (source, target) = (read::<T>(source)?, read::<T>(target)?);
    let weights = weights.map(read::<T>).transpose()?;
    let (n, d) = points_shape(source.shape())?;
    let mut o = writable::<f64>(out)?;
    let o = elements(&mut o)?;
    let source = c_order(&source, "source")?;
    let target = c_order(&target, "target")?;
    let weights = weights
        .as_ref()
        .map(|w| c_order(w, "weights"))
        .transpose()?;
    py.detach(|| match d {
        2 => moments_kernel::<T, 2>(source, target, weights, n, o),
        _ => moments_kernel::<T, 3>(source, target, weights, n, o),
    })
    .map_err(py_err)
}

/// Ā of the SVD (`factors` = `(U, S, Vh)`, `grads` their derivatives or None) or of the
/// symmetric eigendecomposition (`factors` = `(eigenvalues, eigenvectors)`, `grads` likewise,
/// Ā on the lower triangle), written into `out` `(B, n, n)`; all C-contiguous, of one dtype.
#[pyfunction]
#[pyo3(signature = (factors, grads, out))]
fn factors_gradient<'py>(
    py: Python<'py>,
    factors: Vec<Bound<'py, PyAny>>,
    grads: Vec<Option<Bound<'py, PyAny>>>,
    out: &Bound<'py, PyAny>,
) -> PyResult<()> {
    by_dtype!(factors_typed, py, out, &factors, &grads)
}

fn factors_typed<'py, T: Real + Element>(
    py: Python<'py>,
    out: &Bound<'py, PyAny>,
    factors: &[Bound<'py, PyAny>],
    grads: &[Option<Bound<'py, PyAny>>],
) -> PyResult<()> {
    if !matches!(factors.len(), 2 | 3) || grads.len() != factors.len() {
        return Err(PyValueError::new_err(
            "expected (U, S, Vh) or (eigenvalues, eigenvectors) and one gradient each",
        ));
    }
    let f = factors
        .iter()
        .map(read::<T>)
        .collect::<PyResult<Vec<_>>>()?;
    let g = grads
        .iter()
        .map(|g| g.as_ref().map(read::<T>).transpose())
        .collect::<PyResult<Vec<_>>>()?;
    let mut o = writable::<T>(out)?;
    let n = matrix_size("out", o.shape())?;
    let o = elements(&mut o)?;
    let f = f
        .iter()
        .map(|a| c_order(a, "factor"))
        .collect::<PyResult<Vec<_>>>()?;
    let g = g
        .iter()
        .map(|a| {
            a.as_ref()
                .map(|a| c_order(a, "factor gradient"))
                .transpose()
        })
        .collect::<PyResult<Vec<_>>>()?;
    py.detach(|| {
        if f.len() == 3 {
            let grads = FactorGradients {
                vectors: g[0],
                values: g[1],
                right: g[2],
            };
            let factors = (f[0], f[1], f[2]);
            match n {
                2 => svd_kernel::<T, 2>(factors, grads, o),
                _ => svd_kernel::<T, 3>(factors, grads, o),
            }
        } else {
            let grads = FactorGradients {
                vectors: g[1],
                values: g[0],
                right: None,
            };
            match n {
                2 => eigh_kernel::<T, 2>((f[0], f[1]), grads, o),
                _ => eigh_kernel::<T, 3>((f[0], f[1]), grads, o),
            }
        }
    })
    .map_err(py_err)
}
