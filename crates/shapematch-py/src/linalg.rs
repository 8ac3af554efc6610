//! Batched decompositions: `svd`, `eigh`, `polar`, `det`, `inv`.

use numpy::PyUntypedArrayMethods;
use numpy::{Element, IntoPyArray, PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArray3};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use shapematch::{batch, Error, Real};

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(svd, m)?)?;
    m.add_function(wrap_pyfunction!(eigh, m)?)?;
    m.add_function(wrap_pyfunction!(polar, m)?)?;
    m.add_function(wrap_pyfunction!(det, m)?)?;
    m.add_function(wrap_pyfunction!(inv, m)?)?;
    Ok(())
}

/// The core's refusals as Python exceptions: a singular item is NumPy's `LinAlgError`
/// (args: message, flat index of the item), everything else a `ValueError`.
fn to_py_err(py: Python<'_>, e: Error) -> PyErr {
    match e {
        Error::Singular { index } => {
            let exc = py
                .import("numpy.linalg")
                .and_then(|m| m.getattr("LinAlgError"))
                .and_then(|cls| cls.call1((e.to_string(), index)));
            match exc {
                Ok(exc) => PyErr::from_value(exc),
                Err(err) => err,
            }
        }
        other => PyValueError::new_err(other.to_string()),
    }
}

/// A validated batch: its buffer, item count and matrix size.
struct Stack<'a, T> {
    data: &'a [T],
    count: usize,
    n: usize,
}

fn stack<'a, T: Element>(a: &'a PyReadonlyArray3<'_, T>) -> PyResult<Stack<'a, T>> {
    let shape = a.shape();
    let (count, n) = (shape[0], shape[1]);
    if shape[2] != n || !(n == 2 || n == 3) {
        return Err(PyValueError::new_err(format!(
            "expected a (B, 2, 2) or (B, 3, 3) stack, got shape {shape:?}"
        )));
    }
    let data = a
        .as_slice()
        .map_err(|_| PyValueError::new_err("expected a C-contiguous array"))?;
    Ok(Stack { data, count, n })
}

/// A new array of `shape` for a kernel to fill. NumPy allocates it and asks the kernel for
/// huge pages on large arrays, so writing a large output the first time takes a few page
/// faults rather than one per 4 kB (a `Vec` handed to NumPy takes the latter, and costs a
/// capsule and a reshape on top).
fn output<'py, T: Element>(py: Python<'py>, shape: &[usize]) -> Bound<'py, PyArrayDyn<T>> {
    PyArrayDyn::<T>::zeros(py, shape, false)
}

/// The elements of a new array from [`output`] (always contiguous).
fn contiguous<T>(r: Result<&mut [T], numpy::AsSliceError>) -> &mut [T] {
    r.expect("a new array is contiguous")
}

pub(crate) fn shaped<'py, T: Element>(
    py: Python<'py>,
    v: Vec<T>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    v.into_pyarray(py).reshape(shape)
}

fn tuple<'py, T: Element, const K: usize>(
    py: Python<'py>,
    items: [Bound<'py, PyArrayDyn<T>>; K],
) -> PyResult<Bound<'py, PyAny>> {
    tuple_any(py, items.map(|a| a.into_any()))
}

/// A tuple of already converted objects.
pub(crate) fn tuple_any<'py, const K: usize>(
    py: Python<'py>,
    items: [Bound<'py, PyAny>; K],
) -> PyResult<Bound<'py, PyAny>> {
    Ok(PyTuple::new(py, items)?.into_any())
}

/// Runs `f` with the GIL released on a validated f32 or f64 stack.
macro_rules! dispatch {
    ($py:expr, $a:expr, $f:ident $(, $arg:expr)*) => {{
        // A type check first: a failed `extract` builds a Python exception (about 1 µs).
        if let Ok(a) = $a.cast::<numpy::PyArray3<f32>>() {
            $f::<f32>($py, &a.readonly() $(, $arg)*)
        } else if let Ok(a) = $a.cast::<numpy::PyArray3<f64>>() {
            $f::<f64>($py, &a.readonly() $(, $arg)*)
        } else {
            Err(PyTypeError::new_err("expected a 3-d float32 or float64 NumPy array"))
        }
    }};
}

fn svd_typed<'py, T: Real + Element>(
    py: Python<'py>,
    a: &PyReadonlyArray3<'_, T>,
    rotations: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let Stack { data, count, n } = stack(a)?;
    let [u, s, vt] = [&[count, n, n][..], &[count, n], &[count, n, n]].map(|d| output::<T>(py, d));
    {
        // SAFETY: the three arrays were just created here and nothing else refers to them.
        #[allow(unsafe_code)]
        let (us, ss, vs) = unsafe { (u.as_slice_mut(), s.as_slice_mut(), vt.as_slice_mut()) };
        let (us, ss, vs) = (contiguous(us), contiguous(ss), contiguous(vs));
        py.detach(|| match n {
            2 => batch::svd::<T, 2>(data, rotations, us, ss, vs),
            _ => batch::svd::<T, 3>(data, rotations, us, ss, vs),
        })
        .map_err(|e| to_py_err(py, e))?;
    }
    tuple(py, [u, s, vt])
}

/// SVD of a `(B, n, n)` stack: `(U, S, Vh)` with `A = U diag(S) Vh`.
#[pyfunction]
#[pyo3(signature = (a, rotations))]
fn svd<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    rotations: bool,
) -> PyResult<Bound<'py, PyAny>> {
    dispatch!(py, a, svd_typed, rotations)
}

fn eigh_typed<'py, T: Real + Element>(
    py: Python<'py>,
    a: &PyReadonlyArray3<'_, T>,
) -> PyResult<Bound<'py, PyAny>> {
    let Stack { data, count, n } = stack(a)?;
    let (w, v) = py
        .detach(|| {
            let mut w = vec![T::default(); count * n];
            let mut v = vec![T::default(); data.len()];
            match n {
                2 => batch::eigh::<T, 2>(data, &mut w, &mut v),
                _ => batch::eigh::<T, 3>(data, &mut w, &mut v),
            }
            .map(|()| (w, v))
        })
        .map_err(|e| to_py_err(py, e))?;
    tuple(
        py,
        [shaped(py, w, &[count, n])?, shaped(py, v, &[count, n, n])?],
    )
}

/// Symmetric eigendecomposition (lower triangle) of a `(B, n, n)` stack: `(w, V)`.
#[pyfunction]
#[pyo3(signature = (a))]
fn eigh<'py>(py: Python<'py>, a: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    dispatch!(py, a, eigh_typed)
}

fn polar_typed<'py, T: Real + Element>(
    py: Python<'py>,
    a: &PyReadonlyArray3<'_, T>,
) -> PyResult<Bound<'py, PyAny>> {
    let Stack { data, count, n } = stack(a)?;
    let [r, st] = [[count, n, n]; 2].map(|d| output::<T>(py, &d));
    {
        // SAFETY: both arrays were just created here and nothing else refers to them.
        #[allow(unsafe_code)]
        let (rs, ss) = unsafe { (r.as_slice_mut(), st.as_slice_mut()) };
        let (rs, ss) = (contiguous(rs), contiguous(ss));
        py.detach(|| match n {
            2 => batch::polar::<T, 2>(data, rs, ss),
            _ => batch::polar::<T, 3>(data, rs, ss),
        })
        .map_err(|e| to_py_err(py, e))?;
    }
    tuple(py, [r, st])
}

/// Right polar decomposition of a `(B, n, n)` stack: `(R, S)` with `A = R S`.
#[pyfunction]
#[pyo3(signature = (a))]
fn polar<'py>(py: Python<'py>, a: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    dispatch!(py, a, polar_typed)
}

fn det_typed<'py, T: Real + Element>(
    py: Python<'py>,
    a: &PyReadonlyArray3<'_, T>,
) -> PyResult<Bound<'py, PyAny>> {
    let Stack { data, count, n } = stack(a)?;
    let d = py
        .detach(|| {
            let mut d = vec![T::default(); count];
            match n {
                2 => batch::det::<T, 2>(data, &mut d),
                _ => batch::det::<T, 3>(data, &mut d),
            }
            .map(|()| d)
        })
        .map_err(|e| to_py_err(py, e))?;
    Ok(PyArray1::from_vec(py, d).into_any())
}

/// Determinants of a `(B, n, n)` stack, shape `(B,)`.
#[pyfunction]
#[pyo3(signature = (a))]
fn det<'py>(py: Python<'py>, a: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    dispatch!(py, a, det_typed)
}

fn inv_typed<'py, T: Real + Element>(
    py: Python<'py>,
    a: &PyReadonlyArray3<'_, T>,
) -> PyResult<Bound<'py, PyAny>> {
    let Stack { data, count, n } = stack(a)?;
    let out = py
        .detach(|| {
            let mut out = vec![T::default(); data.len()];
            match n {
                2 => batch::inv2(data, &mut out),
                _ => batch::inv3(data, &mut out),
            }
            .map(|()| out)
        })
        .map_err(|e| to_py_err(py, e))?;
    Ok(shaped(py, out, &[count, n, n])?.into_any())
}

/// Inverses of a `(B, n, n)` stack; `LinAlgError(message, index)` for the first singular item.
#[pyfunction]
#[pyo3(signature = (a))]
fn inv<'py>(py: Python<'py>, a: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    dispatch!(py, a, inv_typed)
}
