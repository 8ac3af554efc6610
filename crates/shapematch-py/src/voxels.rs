//! Voxel downsampling: the core's `voxel_centroids` over one `(n, d)` point array of one
//! float dtype (the Python layer validates and converts).

use crate::error::py_err;
use crate::linalg::{c_order, shaped};
use numpy::{Element, PyArrayDyn, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use shapematch::alloc::with_capacity;
use shapematch::Real;

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(voxel_centroids, m)?)
}

type Cells<'py> = (Bound<'py, PyArrayDyn<f64>>, Bound<'py, PyArrayDyn<u64>>);

/// `(centroids (m, d) in f64, counts (m,))` of the occupied cells of the grid of cubes of
/// side `voxel` anchored at `origin` (`d` values), in the order of the cells' first points;
/// the GIL released while the core works.
#[pyfunction]
fn voxel_centroids<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    voxel: f64,
    origin: Vec<f64>,
) -> PyResult<Cells<'py>> {
    if points.cast::<numpy::PyArray2<f32>>().is_ok() {
        typed::<f32>(py, points, voxel, &origin)
    } else if points.cast::<numpy::PyArray2<f64>>().is_ok() {
        typed::<f64>(py, points, voxel, &origin)
    } else {
        Err(PyTypeError::new_err(
            "expected a float32 or float64 (n, d) point array",
        ))
    }
}

fn typed<'py, T: Real + Element>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    voxel: f64,
    origin: &[f64],
) -> PyResult<Cells<'py>> {
    let p: PyReadonlyArray2<'py, T> = points.extract()?;
    let d = p.shape()[1];
    if origin.len() != d {
        return Err(PyValueError::new_err(format!(
            "origin must have {d} coordinates, got {}",
            origin.len()
        )));
    }
    let values = c_order(&p, "points")?;
    match d {
        2 => run::<T, 2>(py, values, voxel, origin),
        3 => run::<T, 3>(py, values, voxel, origin),
        _ => Err(PyValueError::new_err("points must be 2- or 3-dimensional")),
    }
}

fn run<'py, T: Real, const D: usize>(
    py: Python<'py>,
    points: &[T],
    voxel: f64,
    origin: &[f64],
) -> PyResult<Cells<'py>> {
    let origin: [f64; D] = core::array::from_fn(|a| origin[a]);
    let cells = py
        .detach(|| shapematch::voxel_centroids::<T, D>(points, voxel, origin))
        .map_err(py_err)?;
    let m = cells.counts.len();
    let mut flat = with_capacity(m * D).map_err(py_err)?;
    flat.extend_from_slice(cells.centroids.as_flattened());
    let mut counts = with_capacity(m).map_err(py_err)?;
    counts.extend(cells.counts.iter().map(|&c| c as u64));
    Ok((shaped(py, flat, &[m, D])?, shaped(py, counts, &[m])?))
}
