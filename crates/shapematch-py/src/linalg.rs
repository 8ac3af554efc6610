//! Batched decompositions: `svd`, `eigh`, `polar`, `det`, `inv`.

use crate::error::py_err;
use numpy::npyffi::{npy_intp, PY_ARRAY_API};
use numpy::PyUntypedArrayMethods;
use numpy::{
    Element, IntoPyArray, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArray3,
};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use shapematch::decomp::batch;
use shapematch::Real;

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(svd, m)?)?;
    m.add_function(wrap_pyfunction!(eigh, m)?)?;
    m.add_function(wrap_pyfunction!(polar, m)?)?;
    m.add_function(wrap_pyfunction!(det, m)?)?;
    m.add_function(wrap_pyfunction!(inv, m)?)?;
    Ok(())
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
    Ok(Stack {
        data: c_order(a, "a")?,
        count,
        n,
    })
}

/// The elements of `a`, which must be C-contiguous (`as_slice` also takes Fortran order,
/// whose elements would then be read in the wrong order).
pub(crate) fn c_order<'a, T: Element, D: numpy::ndarray::Dimension>(
    a: &'a numpy::PyReadonlyArray<'_, T, D>,
    what: &str,
) -> PyResult<&'a [T]> {
    let not_c = || PyValueError::new_err(format!("{what} must be C-contiguous"));
    if !a.is_c_contiguous() {
        return Err(not_c());
    }
    a.as_slice().map_err(|_| not_c())
}

/// A new zeroed C-ordered array of `shape`, allocated by NumPy; `MemoryError` where the
/// memory is refused (the numpy crate's `zeros` panics then).
pub(crate) fn zeros<'py, T: Element>(
    py: Python<'py>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    let mut dims: Vec<npy_intp> = shape.iter().map(|&d| d as npy_intp).collect();
    // SAFETY: `dims` holds `nd` dimensions and outlives the call; `PyArray_Zeros` steals the
    // new reference to the descriptor and returns a new array or NULL with an exception set.
    #[allow(unsafe_code)]
    unsafe {
        let ptr = PY_ARRAY_API.PyArray_Zeros(
            py,
            dims.len() as std::ffi::c_int,
            dims.as_mut_ptr(),
            T::get_dtype(py).into_dtype_ptr(),
            0,
        );
        Ok(Bound::from_owned_ptr_or_err(py, ptr)?.cast_into_unchecked())
    }
}

/// A new array of `shape` for a kernel to fill. NumPy allocates it and asks the kernel for
/// huge pages on large arrays, so writing a large output the first time takes a few page
/// faults rather than one per 4 kB (a `Vec` handed to NumPy takes the latter, and costs a
/// capsule and a reshape on top).
fn output<'py, T: Element>(
    py: Python<'py>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    zeros::<T>(py, shape)
}

/// The arrays a kernel fills, of `shapes`: new ones from [`output`], or the caller's `out`
/// (a tuple of as many arrays), each checked for dtype and shape.
fn outputs<'py, T: Element, const K: usize>(
    py: Python<'py>,
    shapes: [&[usize]; K],
    out: Option<&Bound<'py, PyTuple>>,
) -> PyResult<[Bound<'py, PyArrayDyn<T>>; K]> {
    let Some(out) = out else {
        let mut arrays = Vec::with_capacity(K);
        for shape in shapes {
            arrays.push(output::<T>(py, shape)?);
        }
        return exactly(arrays);
    };
    if out.len() != K {
        return Err(PyValueError::new_err(format!(
            "out must be a tuple of {K} arrays, got {} items",
            out.len()
        )));
    }
    let mut arrays = Vec::with_capacity(K);
    for (k, shape) in shapes.iter().enumerate() {
        let item = out.get_item(k)?;
        let a = item.cast::<PyArrayDyn<T>>().map_err(|_| {
            PyTypeError::new_err(format!(
                "out[{k}] must be a NumPy array of the input's dtype ({})",
                numpy::dtype::<T>(py)
            ))
        })?;
        if a.shape() != *shape {
            return Err(PyValueError::new_err(format!(
                "out[{k}] must have shape {shape:?}, got {:?}",
                a.shape()
            )));
        }
        arrays.push(a.clone());
    }
    exactly(arrays)
}

/// `K` values as an array.
fn exactly<X, const K: usize>(v: Vec<X>) -> PyResult<[X; K]> {
    v.try_into()
        .map_err(|_| PyRuntimeError::new_err(format!("expected {K} arrays")))
}

/// Exclusive access to the outputs' elements while the kernel writes them: refused for an
/// array that is read-only, not C-contiguous, or overlaps the input or another output (the
/// borrow of the input is alive meanwhile, and NumPy's borrow tracking sees the overlap).
fn writable<'py, T: Element, const K: usize>(
    arrays: &[Bound<'py, PyArrayDyn<T>>; K],
) -> PyResult<[numpy::PyReadwriteArrayDyn<'py, T>; K]> {
    let mut out = Vec::with_capacity(K);
    for (k, a) in arrays.iter().enumerate() {
        let rw = a.try_readwrite().map_err(|e| {
            PyValueError::new_err(match e {
                numpy::BorrowError::NotWriteable => format!("out[{k}] is read-only"),
                _ => format!("out[{k}] overlaps the input or another output"),
            })
        })?;
        if !rw.is_c_contiguous() {
            return Err(PyValueError::new_err(format!(
                "out[{k}] must be C-contiguous"
            )));
        }
        out.push(rw);
    }
    exactly(out)
}

/// The elements of a C-contiguous array borrowed by [`writable`].
pub(crate) fn elements<'a, T: Element>(
    a: &'a mut numpy::PyReadwriteArrayDyn<'_, T>,
) -> PyResult<&'a mut [T]> {
    a.as_slice_mut()
        .map_err(|_| PyValueError::new_err("outputs must be C-contiguous"))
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
macro_rules! by_dtype {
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
    out: Option<&Bound<'py, PyTuple>>,
) -> PyResult<Bound<'py, PyAny>> {
    let Stack { data, count, n } = stack(a)?;
    let arrays = outputs::<T, 3>(py, [&[count, n, n], &[count, n], &[count, n, n]], out)?;
    {
        let [mut u, mut s, mut vt] = writable(&arrays)?;
        let (us, ss, vs) = (elements(&mut u)?, elements(&mut s)?, elements(&mut vt)?);
        py.detach(|| match n {
            2 => batch::svd::<T, 2>(data, rotations, us, ss, vs),
            _ => batch::svd::<T, 3>(data, rotations, us, ss, vs),
        })
        .map_err(py_err)?;
    }
    tuple(py, arrays)
}

/// SVD of a `(B, n, n)` stack: `(U, S, Vh)` with `A = U diag(S) Vh`, written into `out`
/// (`(U, S, Vh)` arrays of those shapes and `a`'s dtype) when given.
#[pyfunction]
#[pyo3(signature = (a, rotations, out=None))]
fn svd<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    rotations: bool,
    out: Option<&Bound<'py, PyTuple>>,
) -> PyResult<Bound<'py, PyAny>> {
    by_dtype!(py, a, svd_typed, rotations, out)
}

fn eigh_typed<'py, T: Real + Element>(
    py: Python<'py>,
    a: &PyReadonlyArray3<'_, T>,
    out: Option<&Bound<'py, PyTuple>>,
) -> PyResult<Bound<'py, PyAny>> {
    let Stack { data, count, n } = stack(a)?;
    let arrays = outputs::<T, 2>(py, [&[count, n], &[count, n, n]], out)?;
    {
        let [mut w, mut v] = writable(&arrays)?;
        let (ws, vs) = (elements(&mut w)?, elements(&mut v)?);
        py.detach(|| match n {
            2 => batch::eigh::<T, 2>(data, ws, vs),
            _ => batch::eigh::<T, 3>(data, ws, vs),
        })
        .map_err(py_err)?;
    }
    tuple(py, arrays)
}

/// Symmetric eigendecomposition (lower triangle) of a `(B, n, n)` stack: `(w, V)`, written
/// into `out` when given.
#[pyfunction]
#[pyo3(signature = (a, out=None))]
fn eigh<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    out: Option<&Bound<'py, PyTuple>>,
) -> PyResult<Bound<'py, PyAny>> {
    by_dtype!(py, a, eigh_typed, out)
}

fn polar_typed<'py, T: Real + Element>(
    py: Python<'py>,
    a: &PyReadonlyArray3<'_, T>,
    out: Option<&Bound<'py, PyTuple>>,
) -> PyResult<Bound<'py, PyAny>> {
    let Stack { data, count, n } = stack(a)?;
    let arrays = outputs::<T, 2>(py, [&[count, n, n]; 2], out)?;
    {
        let [mut r, mut st] = writable(&arrays)?;
        let (rs, ss) = (elements(&mut r)?, elements(&mut st)?);
        py.detach(|| match n {
            2 => batch::polar::<T, 2>(data, rs, ss),
            _ => batch::polar::<T, 3>(data, rs, ss),
        })
        .map_err(py_err)?;
    }
    tuple(py, arrays)
}

/// Right polar decomposition of a `(B, n, n)` stack: `(R, S)` with `A = R S`, written into
/// `out` when given.
#[pyfunction]
#[pyo3(signature = (a, out=None))]
fn polar<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    out: Option<&Bound<'py, PyTuple>>,
) -> PyResult<Bound<'py, PyAny>> {
    by_dtype!(py, a, polar_typed, out)
}

fn det_typed<'py, T: Real + Element>(
    py: Python<'py>,
    a: &PyReadonlyArray3<'_, T>,
) -> PyResult<Bound<'py, PyAny>> {
    let Stack { data, count, n } = stack(a)?;
    let out = zeros::<T>(py, &[count])?;
    {
        let mut rw = out
            .try_readwrite()
            .map_err(|_| PyRuntimeError::new_err("a new array is borrowed"))?;
        let d = elements(&mut rw)?;
        py.detach(|| match n {
            2 => batch::det::<T, 2>(data, d),
            _ => batch::det::<T, 3>(data, d),
        })
        .map_err(py_err)?;
    }
    Ok(out.into_any())
}

/// Determinants of a `(B, n, n)` stack, shape `(B,)`.
#[pyfunction]
#[pyo3(signature = (a))]
fn det<'py>(py: Python<'py>, a: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    by_dtype!(py, a, det_typed)
}

fn inv_typed<'py, T: Real + Element>(
    py: Python<'py>,
    a: &PyReadonlyArray3<'_, T>,
) -> PyResult<Bound<'py, PyAny>> {
    let Stack { data, count, n } = stack(a)?;
    let out = zeros::<T>(py, &[count, n, n])?;
    {
        let mut rw = out
            .try_readwrite()
            .map_err(|_| PyRuntimeError::new_err("a new array is borrowed"))?;
        let o = elements(&mut rw)?;
        py.detach(|| match n {
            2 => batch::inv2(data, o),
            _ => batch::inv3(data, o),
        })
        .map_err(py_err)?;
    }
    Ok(out.into_any())
}

/// Inverses of a `(B, n, n)` stack; `LinAlgError(message, index)` for the first singular item.
#[pyfunction]
#[pyo3(signature = (a))]
fn inv<'py>(py: Python<'py>, a: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    by_dtype!(py, a, inv_typed)
}
