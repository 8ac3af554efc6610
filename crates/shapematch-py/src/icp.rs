//! Registration without correspondences: `icp` over one `(n, d)` source and one `(m, d)`
//! target of one float dtype (the Python layer validates and converts).

use crate::error::py_err;
use crate::linalg::{c_order, shaped, tuple_any};
use numpy::{Element, PyReadonlyArray1, PyReadonlyArray2};
use numpy::{PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::{PyMemoryError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyBool;
use shapematch::icp::{icp_with_progress as register, IcpOptions, Kernel, Method, Search, Tree};
use shapematch::{Decompose, Mat, Pose, Real, Registration, Starts, Target, Vector};

pub fn register_functions(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(icp, m)?)?;
    Ok(())
}

/// The starting pose `(rotation (d, d), translation (d,), scale)`, in f64.
type Init<'py> = (PyReadonlyArray2<'py, f64>, PyReadonlyArray1<'py, f64>, f64);

/// The options as they arrive from Python.
struct Args<'py> {
    init: Option<Init<'py>>,
    rotations: Option<PyReadonlyArray3<'py, f64>>,
    starts: usize,
    opts: IcpOptions,
    progress: Option<Py<PyAny>>,
}

fn pose<const D: usize>(init: &Init<'_>) -> PyResult<Pose<D>> {
    let (r, t, c) = init;
    let (r, t) = (
        c_order(r, "init rotation")?,
        c_order(t, "init translation")?,
    );
    if r.len() != D * D || t.len() != D {
        return Err(PyValueError::new_err(
            "init does not match the points' dimension",
        ));
    }
    Ok(Pose {
        rotation: Mat(core::array::from_fn(|i| {
            core::array::from_fn(|j| r[i * D + j])
        })),
        translation: Vector(core::array::from_fn(|i| t[i])),
        scale: *c,
    })
}

fn rotations<const D: usize>(a: &PyReadonlyArray3<'_, f64>) -> PyResult<Vec<Mat<f64, D>>> {
    let v = c_order(a, "starts")?;
    if a.shape()[1..] != [D, D] {
        return Err(PyValueError::new_err(
            "starts do not match the points' dimension",
        ));
    }
    let mut out = Vec::new();
    out.try_reserve_exact(v.len() / (D * D))
        .map_err(|_| PyMemoryError::new_err("no memory for the starting rotations"))?;
    out.extend(v.chunks_exact(D * D).map(|m| {
        Mat(core::array::from_fn(|i| {
            core::array::from_fn(|j| m[i * D + j])
        }))
    }));
    Ok(out)
}

fn run<'py, T: Real + Element, const D: usize>(
    py: Python<'py>,
    (s, t, normals): (&[T], &[T], Option<&[T]>),
    args: &Args<'py>,
) -> PyResult<Bound<'py, PyAny>>
where
    Tree<D>: Search<D>,
    Mat<f64, D>: Decompose<f64, D>,
    Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
    Mat<<f64 as Real>::Wide512, D>: Decompose<<f64 as Real>::Wide512, D>,
{
    let init = args.init.as_ref().map(pose::<D>).transpose()?;
    let rots = args.rotations.as_ref().map(rotations::<D>).transpose()?;
    let starts = match &rots {
        Some(r) => Starts::Rotations(r),
        None => Starts::Count(args.starts),
    };
    let opts = args.opts;
    // The first error of the callback (or a signal), raised once the core has stopped.
    let mut raised: Option<PyErr> = None;
    let progress = &args.progress;
    let step = |ended: usize| {
        Python::attach(|py| {
            let r = py.check_signals().and_then(|()| match progress {
                Some(f) => f.call1(py, (ended,)).map(drop),
                None => Ok(()),
            });
            r.map_err(|e| raised = Some(e)).is_ok()
        })
    };
    let done = py.detach(|| {
        let mut target = Target::<D>::new(t)?;
        match normals {
            Some(n) => target.set_normals(n)?,
            None if opts.method == Method::Plane => target.estimate_normals()?,
            None => {}
        }
        register::<T, D>(s, &target, init, starts, &opts, step)
    });
    let fit: Registration<T, D> = match (done, raised) {
        (_, Some(e)) => return Err(e),
        (r, None) => r.map_err(py_err)?,
    };
    let rotation: Vec<T> = fit.rotation.0.iter().flatten().copied().collect();
    let scalar = |x: T| -> PyResult<Bound<'py, PyAny>> { Ok(shaped(py, vec![x], &[])?.into_any()) };
    let n = fit.correspondences.len();
    tuple_any(
        py,
        [
            shaped(py, rotation, &[D, D])?.into_any(),
            shaped(py, fit.translation.0.to_vec(), &[D])?.into_any(),
            scalar(fit.scale)?,
            scalar(fit.rmsd)?,
            scalar(fit.inlier_rmse)?,
            scalar(fit.fitness)?,
            scalar(fit.objective)?,
            shaped(py, fit.correspondences, &[n])?.into_any(),
            fit.iterations.into_pyobject(py)?.into_any(),
            fit.coarse_iterations.into_pyobject(py)?.into_any(),
            PyBool::new(py, fit.converged).to_owned().into_any(),
            fit.status.as_str().into_pyobject(py)?.into_any(),
            fit.start.into_pyobject(py)?.into_any(),
            scalar(fit.max_distance)?,
        ],
    )
}

fn typed<'py, T: Real + Element>(
    py: Python<'py>,
    source: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    normals: Option<&Bound<'py, PyAny>>,
    args: &Args<'py>,
) -> PyResult<Bound<'py, PyAny>> {
    let s: PyReadonlyArray2<'py, T> = source.extract()?;
    let t: PyReadonlyArray2<'py, T> = target.extract()?;
    let nrm: Option<PyReadonlyArray2<'py, T>> = normals.map(|n| n.extract()).transpose()?;
    let d = s.shape()[1];
    if t.shape()[1] != d || nrm.as_ref().is_some_and(|n| n.shape() != t.shape()) {
        return Err(PyValueError::new_err(
            "source, target and normals must share the dimension (normals the target's shape)",
        ));
    }
    let (sv, tv) = (c_order(&s, "source")?, c_order(&t, "target")?);
    let nv = nrm.as_ref().map(|n| c_order(n, "normals")).transpose()?;
    match d {
        2 => run::<T, 2>(py, (sv, tv, nv), args),
        3 => run::<T, 3>(py, (sv, tv, nv), args),
        _ => Err(PyValueError::new_err("points must be 2- or 3-dimensional")),
    }
}

fn method_of(name: &str) -> PyResult<Method> {
    match name {
        "point" => Ok(Method::Point),
        "plane" => Ok(Method::Plane),
        _ => Err(PyValueError::new_err(format!("unknown method {name:?}"))),
    }
}

fn kernel_of(name: Option<&str>) -> PyResult<Option<Kernel>> {
    match name {
        None => Ok(None),
        Some("huber") => Ok(Some(Kernel::Huber)),
        Some("tukey") => Ok(Some(Kernel::Tukey)),
        Some(other) => Err(PyValueError::new_err(format!("unknown kernel {other:?}"))),
    }
}

/// Register `source` onto `target`: `(R, t, c, rmsd, inlier_rmse, fitness, objective,
/// correspondences, iterations, coarse_iterations, converged, status, start, max_distance)`.
/// `init` is `(R, t, c)` in f64; `rotations`, a `(k, d, d)` f64 array, replaces the `starts`
/// count. `progress(ended)` is called with the GIL while the starts run (see
/// `icp_with_progress`), and Python's signals checked, so Ctrl-C stops it.
#[pyfunction]
#[pyo3(signature = (source, target, normals, init, rotations, starts, method, scale, max_distance, kernel, max_iterations, tolerance, progress=None))]
#[allow(clippy::too_many_arguments)]
fn icp<'py>(
    py: Python<'py>,
    source: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    normals: Option<&Bound<'py, PyAny>>,
    init: Option<Init<'py>>,
    rotations: Option<PyReadonlyArray3<'py, f64>>,
    starts: usize,
    method: &str,
    scale: bool,
    max_distance: Option<f64>,
    kernel: Option<&str>,
    max_iterations: usize,
    tolerance: f64,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let args = Args {
        init,
        rotations,
        starts,
        opts: IcpOptions {
            method: method_of(method)?,
            scale,
            max_distance,
            kernel: kernel_of(kernel)?,
            max_iterations,
            tolerance,
        },
        progress,
    };
    if source.cast::<numpy::PyArray2<f32>>().is_ok() {
        typed::<f32>(py, source, target, normals, &args)
    } else if source.cast::<numpy::PyArray2<f64>>().is_ok() {
        typed::<f64>(py, source, target, normals, &args)
    } else {
        Err(PyTypeError::new_err(
            "expected float32 or float64 (n, d) point arrays",
        ))
    }
}
