//! Point-set alignment: `align`, `rmsd`, `align_affine` over `(B, n, d)` batches whose
//! leading size is 1 (broadcast) or B, or over single `(n, d)` point sets (then the results
//! have no batch dimension: the fast path of one call).

use crate::error::py_err;
use crate::linalg::{c_order, elements, shaped, tuple_any, zeros};
use numpy::{Element, PyArray2, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use shapematch::align::batch::{self, PointBatch};
use shapematch::alloc::with_capacity;
use shapematch::{AffineAlignment, AlignOptions, Error, Real};

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(align, m)?)?;
    m.add_function(wrap_pyfunction!(align_pair, m)?)?;
    m.add_function(wrap_pyfunction!(rmsd_pair, m)?)?;
    m.add_function(wrap_pyfunction!(rmsd, m)?)?;
    m.add_function(wrap_pyfunction!(align_affine, m)?)?;
    m.add_function(wrap_pyfunction!(transform, m)?)?;
    m.add_function(wrap_pyfunction!(superpose, m)?)?;
    Ok(())
}

struct Inputs<'a, T> {
    source: PointBatch<'a, T>,
    target: PointBatch<'a, T>,
    weights: Option<PointBatch<'a, T>>,
    d: usize,
    /// The batch dimension of the results: `[B]`, or none for single point sets.
    batch: Vec<usize>,
}

/// A `(B, n, …)` or single `(n, …)` array as a batch; `core_ndim` is 2 for points, 1 for
/// weights.
fn batch_of<'a, T: Element>(
    a: &'a PyReadonlyArrayDyn<'_, T>,
    core_ndim: usize,
    what: &str,
) -> PyResult<(PointBatch<'a, T>, bool)> {
    let shape = a.shape();
    let single = shape.len() == core_ndim;
    if !single && shape.len() != core_ndim + 1 {
        return Err(PyValueError::new_err(format!(
            "{what} has {} dimensions",
            shape.len()
        )));
    }
    let data = c_order(a, what)?;
    let items = if single { 1 } else { shape[0] };
    Ok((PointBatch { data, items }, single))
}

fn inputs<'a, T: Element>(
    s: &'a PyReadonlyArrayDyn<'_, T>,
    t: &'a PyReadonlyArrayDyn<'_, T>,
    w: Option<&'a PyReadonlyArrayDyn<'_, T>>,
) -> PyResult<Inputs<'a, T>> {
    let (source, single_s) = batch_of(s, 2, "source")?;
    let (target, single_t) = batch_of(t, 2, "target")?;
    let (ps, pt) = (&s.shape()[s.ndim() - 2..], &t.shape()[t.ndim() - 2..]);
    let d = ps[1];
    if !(d == 2 || d == 3) || ps != pt {
        return Err(PyValueError::new_err(format!(
            "expected point sets (..., n, 2) or (..., n, 3) of equal n and d, got {:?} and {:?}",
            s.shape(),
            t.shape()
        )));
    }
    let (weights, single_w) = match w {
        None => (None, true),
        Some(w) => {
            let (b, single) = batch_of(w, 1, "weights")?;
            (Some(b), single)
        }
    };
    let count = source
        .items
        .max(target.items)
        .max(weights.as_ref().map_or(1, |w| w.items));
    let batch = if single_s && single_t && single_w {
        vec![]
    } else {
        vec![count]
    };
    Ok(Inputs {
        source,
        target,
        weights,
        d,
        batch,
    })
}

/// Read-only borrows of the three inputs (the dtype was checked by `by_dtype!`).
type Borrowed<'py, T> = (
    PyReadonlyArrayDyn<'py, T>,
    PyReadonlyArrayDyn<'py, T>,
    Option<PyReadonlyArrayDyn<'py, T>>,
);

fn readonly<'py, T: Element>(
    s: &Bound<'py, PyAny>,
    t: &Bound<'py, PyAny>,
    w: Option<&Bound<'py, PyAny>>,
) -> PyResult<Borrowed<'py, T>> {
    Ok((
        s.extract()?,
        t.extract()?,
        w.map(|w| w.extract()).transpose()?,
    ))
}

/// `batch + tail` as a shape.
fn dims(batch: &[usize], tail: &[usize]) -> Vec<usize> {
    batch.iter().chain(tail).copied().collect()
}

fn align_typed<'py, T: Real + Element>(
    py: Python<'py>,
    s: &Bound<'py, PyAny>,
    t: &Bound<'py, PyAny>,
    w: Option<&Bound<'py, PyAny>>,
    opts: AlignOptions,
) -> PyResult<Bound<'py, PyAny>> {
    let (s, t, w) = readonly::<T>(s, t, w)?;
    let inp = inputs(&s, &t, w.as_ref())?;
    let (b, d) = (&inp.batch, inp.d);
    alignment_arrays::<T>(py, b, d, |out| match d {
        2 => batch::align_into::<T, 2>(inp.source, inp.target, inp.weights, opts, out),
        _ => batch::align_into::<T, 3>(inp.source, inp.target, inp.weights, opts, out),
    })
}

/// The five new arrays of a batch's alignments (`batch` their leading shape: rotation,
/// translation, scale, rmsd and rank) as a tuple, filled by `fill` with the GIL released.
fn alignment_arrays<'py, T: Real + Element>(
    py: Python<'py>,
    batch: &[usize],
    d: usize,
    fill: impl FnOnce(batch::AlignmentColumns<'_, T>) -> Result<(), Error> + Send,
) -> PyResult<Bound<'py, PyAny>> {
    let rotation = zeros::<T>(py, &dims(batch, &[d, d]))?;
    let translation = zeros::<T>(py, &dims(batch, &[d]))?;
    let (scale, rmsd) = (zeros::<T>(py, batch)?, zeros::<T>(py, batch)?);
    let rank = zeros::<i64>(py, batch)?;
    {
        let (mut r, mut t) = (rotation.readwrite(), translation.readwrite());
        let (mut c, mut e, mut k) = (scale.readwrite(), rmsd.readwrite(), rank.readwrite());
        let out = batch::AlignmentColumns {
            rotation: elements(&mut r)?,
            translation: elements(&mut t)?,
            scale: elements(&mut c)?,
            rmsd: elements(&mut e)?,
            rank: elements(&mut k)?,
        };
        py.detach(|| fill(out)).map_err(py_err)?;
    }
    tuple_any(
        py,
        [
            rotation.into_any(),
            translation.into_any(),
            scale.into_any(),
            rmsd.into_any(),
            rank.into_any(),
        ],
    )
}

/// The columns of a batch's affine fits, filled item after item.
struct Outputs<T> {
    linear: Vec<T>,
    translation: Vec<T>,
    rmsd: Vec<T>,
    rank: Vec<i64>,
}

impl<T: Copy> Outputs<T> {
    fn new(b: usize, d: usize) -> Result<Self, Error> {
        Ok(Outputs {
            linear: with_capacity(b * d * d)?,
            translation: with_capacity(b * d)?,
            rmsd: with_capacity(b)?,
            rank: with_capacity(b)?,
        })
    }
    fn push(&mut self, linear: &[T], translation: &[T], rmsd: T, rank: u32) {
        self.linear.extend_from_slice(linear);
        self.translation.extend_from_slice(translation);
        self.rmsd.push(rmsd);
        self.rank.push(i64::from(rank));
    }
}

fn affine_columns<T: Copy, const D: usize>(
    fits: &[AffineAlignment<T, D>],
) -> Result<Outputs<T>, Error> {
    let mut out = Outputs::new(fits.len(), D)?;
    for f in fits {
        out.push(f.linear.0.as_flattened(), &f.translation.0, f.rmsd, f.rank);
    }
    Ok(out)
}

/// A new array of `shape` holding `values` (row-major). Allocated by NumPy and filled in
/// place: a `Vec` handed over to NumPy costs a capsule object and a reshape on top.
fn filled<'py, T: Element + Copy>(
    py: Python<'py>,
    shape: &[usize],
    values: &[T],
) -> PyResult<Bound<'py, PyAny>> {
    let a = zeros::<T>(py, shape)?;
    // SAFETY: the array was just created here, C-ordered with `values.len()` elements, and no
    // other reference to it exists yet.
    #[allow(unsafe_code)]
    let elements = unsafe { a.as_slice_mut() };
    elements
        .map_err(|_| PyValueError::new_err("a new array is not contiguous"))?
        .copy_from_slice(values);
    Ok(a.into_any())
}

/// What the fast path of one call computes.
#[derive(Clone, Copy)]
enum PairWork {
    Align(AlignOptions),
    Rmsd { superpose: bool },
}

fn pair_typed<'py, T: Real + Element, const D: usize>(
    py: Python<'py>,
    s: &[T],
    t: &[T],
    work: PairWork,
) -> PyResult<Bound<'py, PyAny>>
where
    shapematch::Mat<f64, D>: shapematch::Decompose<f64, D>,
    shapematch::Mat<<f64 as Real>::Wide, D>: shapematch::Decompose<<f64 as Real>::Wide, D>,
{
    let opts = match work {
        PairWork::Align(opts) => opts,
        PairWork::Rmsd { superpose: true } => AlignOptions::default(),
        PairWork::Rmsd { superpose: false } => {
            let one = |data| PointBatch { data, items: 1 };
            let r = batch::rmsd::<T, D>(one(s), one(t), None, false).map_err(py_err)?;
            return filled(py, &[], &r);
        }
    };
    let fit = shapematch::align::<T, D>(
        shapematch::Points {
            coords: s,
            weights: None,
        },
        t,
        opts,
    )
    .map_err(py_err)?;
    if let PairWork::Rmsd { .. } = work {
        return filled(py, &[], &[fit.rmsd]);
    }
    let rotation: Vec<T> = fit.rotation.0.iter().flatten().copied().collect();
    tuple_any(
        py,
        [
            filled(py, &[D, D], &rotation)?,
            filled(py, &[D], &fit.translation.0)?,
            filled(py, &[], &[fit.scale])?,
            filled(py, &[], &[fit.rmsd])?,
            filled(py, &[], &[i64::from(fit.rank)])?,
        ],
    )
}

fn pair_of<'py, T: Real + Element>(
    py: Python<'py>,
    s: &Bound<'py, PyArray2<T>>,
    t: &Bound<'py, PyAny>,
    work: PairWork,
) -> PyResult<Option<Bound<'py, PyAny>>> {
    let Ok(t) = t.cast::<PyArray2<T>>() else {
        return Ok(None);
    };
    let (n, d) = (s.shape()[0], s.shape()[1]);
    // C order, not merely contiguous: `as_slice` also takes Fortran-ordered arrays.
    let fits = |a: &Bound<'py, PyArray2<T>>| {
        a.is_c_contiguous() && a.data().align_offset(align_of::<T>()) == 0
    };
    if t.shape() != s.shape() || n == 0 || !fits(s) || !fits(t) {
        return Ok(None);
    }
    // The GIL stays held to the end (handing it over and back costs more than aligning a
    // small set), so no Python code can write to the arrays while they are read; that makes
    // the borrow tracker of `readonly()` (a sizeable part of this call) unnecessary.
    // SAFETY: the GIL is held while the slices live, and only shared slices are taken.
    #[allow(unsafe_code)]
    let (Ok(sv), Ok(tv)) = (unsafe { s.as_slice() }, unsafe { t.as_slice() }) else {
        return Ok(None);
    };
    match d {
        2 => pair_typed::<T, 2>(py, sv, tv, work).map(Some),
        3 => pair_typed::<T, 3>(py, sv, tv, work).map(Some),
        _ => Ok(None),
    }
}

/// `pair_of` for a float32 or float64 `source`; `None` for anything else.
fn pair<'py>(
    py: Python<'py>,
    source: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    work: PairWork,
) -> PyResult<Option<Bound<'py, PyAny>>> {
    if let Ok(s) = source.cast::<PyArray2<f64>>() {
        pair_of::<f64>(py, s, target, work)
    } else if let Ok(s) = source.cast::<PyArray2<f32>>() {
        pair_of::<f32>(py, s, target, work)
    } else {
        Ok(None)
    }
}

/// The fast path of one call: rigid or similarity alignment of two aligned C-ordered `(n, d)`
/// arrays of one float dtype, as `(R, t, c, rmsd, rank)`; `None` for anything else (the
/// caller then takes the general path).
#[pyfunction]
#[pyo3(signature = (source, target, scale, reflection))]
fn align_pair<'py>(
    py: Python<'py>,
    source: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    scale: bool,
    reflection: bool,
) -> PyResult<Option<Bound<'py, PyAny>>> {
    pair(
        py,
        source,
        target,
        PairWork::Align(AlignOptions { scale, reflection }),
    )
}

/// The fast path of one `rmsd` call, as `align_pair`: a 0-d array, or `None`.
#[pyfunction]
#[pyo3(signature = (source, target, superpose))]
fn rmsd_pair<'py>(
    py: Python<'py>,
    source: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    superpose: bool,
) -> PyResult<Option<Bound<'py, PyAny>>> {
    pair(py, source, target, PairWork::Rmsd { superpose })
}

/// Rigid or similarity alignment of `(B, n, d)` batches or `(n, d)` sets: `(R, t, c, rmsd, rank)`.
#[pyfunction]
#[pyo3(signature = (source, target, weights, scale, reflection))]
fn align<'py>(
    py: Python<'py>,
    source: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    weights: Option<&Bound<'py, PyAny>>,
    scale: bool,
    reflection: bool,
) -> PyResult<Bound<'py, PyAny>> {
    by_dtype!(
        align_typed,
        py,
        source,
        target,
        weights,
        AlignOptions { scale, reflection }
    )
}

fn rmsd_typed<'py, T: Real + Element>(
    py: Python<'py>,
    s: &Bound<'py, PyAny>,
    t: &Bound<'py, PyAny>,
    w: Option<&Bound<'py, PyAny>>,
    superpose: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let (s, t, w) = readonly::<T>(s, t, w)?;
    let inp = inputs(&s, &t, w.as_ref())?;
    let out = py
        .detach(|| match inp.d {
            2 => batch::rmsd::<T, 2>(inp.source, inp.target, inp.weights, superpose),
            _ => batch::rmsd::<T, 3>(inp.source, inp.target, inp.weights, superpose),
        })
        .map_err(py_err)?;
    Ok(shaped(py, out, &inp.batch)?.into_any())
}

/// RMSD of `(B, n, d)` batches, after rigid superposition when `superpose`.
#[pyfunction]
#[pyo3(signature = (source, target, weights, superpose))]
fn rmsd<'py>(
    py: Python<'py>,
    source: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    weights: Option<&Bound<'py, PyAny>>,
    superpose: bool,
) -> PyResult<Bound<'py, PyAny>> {
    by_dtype!(rmsd_typed, py, source, target, weights, superpose)
}

fn affine_typed<'py, T: Real + Element>(
    py: Python<'py>,
    s: &Bound<'py, PyAny>,
    t: &Bound<'py, PyAny>,
    w: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let (s, t, w) = readonly::<T>(s, t, w)?;
    let inp = inputs(&s, &t, w.as_ref())?;
    let (b, d) = (&inp.batch, inp.d);
    let fits = py
        .detach(|| match d {
            2 => batch::align_affine::<T, 2>(inp.source, inp.target, inp.weights)
                .and_then(|v| affine_columns(&v)),
            _ => batch::align_affine::<T, 3>(inp.source, inp.target, inp.weights)
                .and_then(|v| affine_columns(&v)),
        })
        .map_err(py_err)?;
    tuple_any(
        py,
        [
            shaped(py, fits.linear, &dims(b, &[d, d]))?.into_any(),
            shaped(py, fits.translation, &dims(b, &[d]))?.into_any(),
            shaped(py, fits.rmsd, b)?.into_any(),
            shaped(py, fits.rank, b)?.into_any(),
        ],
    )
}

/// Affine least squares of `(B, n, d)` batches: `(M, t, rmsd, rank)`.
#[pyfunction]
#[pyo3(signature = (source, target, weights))]
fn align_affine<'py>(
    py: Python<'py>,
    source: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    weights: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    by_dtype!(affine_typed, py, source, target, weights)
}

/// `x ↦ M x + t` for every point of a C-contiguous `(B, n, d)` batch `dst`, in place, or
/// written from `src` (same shape and dtype, sharing no memory); `linear` `(B or 1, d, d)`,
/// `translation` `(B or 1, d)` in the coordinates' dtype.
#[pyfunction]
#[pyo3(signature = (dst, linear, translation, src=None))]
fn transform<'py>(
    py: Python<'py>,
    dst: &Bound<'py, PyAny>,
    linear: &Bound<'py, PyAny>,
    translation: &Bound<'py, PyAny>,
    src: Option<&Bound<'py, PyAny>>,
) -> PyResult<()> {
    by_dtype!(transform_typed, py, dst, linear, translation, src)
}

fn transform_typed<'py, T: Real + Element>(
    py: Python<'py>,
    dst: &Bound<'py, PyAny>,
    linear: &Bound<'py, PyAny>,
    translation: &Bound<'py, PyAny>,
    src: Option<&Bound<'py, PyAny>>,
) -> PyResult<()> {
    let linear: PyReadonlyArrayDyn<'py, T> = linear.extract()?;
    let translation: PyReadonlyArrayDyn<'py, T> = translation.extract()?;
    let src: Option<PyReadonlyArrayDyn<'py, T>> = src.map(|s| s.extract()).transpose()?;
    let mut rw = writable::<T>(dst)?;
    let shape = rw.shape().to_vec();
    let (n, d) = match shape[..] {
        [_, n, d] if d == 2 || d == 3 => (n, d),
        _ => {
            return Err(PyValueError::new_err(
                "coordinates must have shape (B, n, 2 or 3)",
            ))
        }
    };
    if !rw.is_c_contiguous() {
        return Err(PyValueError::new_err("the output must be C-contiguous"));
    }
    let linear = c_order(&linear, "linear")?;
    let translation = c_order(&translation, "translation")?;
    let src = match &src {
        Some(s) if s.shape() != &shape[..] => {
            return Err(PyValueError::new_err("source and output shapes differ"))
        }
        Some(s) => Some(c_order(s, "source")?),
        None => None,
    };
    let out = rw
        .as_slice_mut()
        .map_err(|_| PyValueError::new_err("the output must be C-contiguous"))?;
    py.detach(|| match d {
        2 => batch::transform::<T, 2>(src, out, n, linear, translation),
        _ => batch::transform::<T, 3>(src, out, n, linear, translation),
    })
    .map_err(py_err)
}

/// The write borrow of an output array, or the reason there is none.
pub(crate) fn writable<'py, T: Element>(
    dst: &Bound<'py, PyAny>,
) -> PyResult<numpy::PyReadwriteArrayDyn<'py, T>> {
    let dst = dst.cast::<numpy::PyArrayDyn<T>>()?;
    dst.try_readwrite().map_err(|e| {
        PyValueError::new_err(match e {
            numpy::BorrowError::NotWriteable => "the output is read-only".to_string(),
            _ => "the output overlaps the input".to_string(),
        })
    })
}

/// Frames `(B, n, d)` moved onto `target` (`(1, n, d)`) by their fits: `src`'s frames written
/// into `dst`, or `dst`'s moved in place; returns the fits' five columns as `align` does.
#[pyfunction]
#[pyo3(signature = (dst, target, weights, scale, src=None))]
fn superpose<'py>(
    py: Python<'py>,
    dst: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    weights: Option<&Bound<'py, PyAny>>,
    scale: bool,
    src: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    by_dtype!(superpose_typed, py, dst, target, weights, scale, src)
}

fn superpose_typed<'py, T: Real + Element>(
    py: Python<'py>,
    dst: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    weights: Option<&Bound<'py, PyAny>>,
    scale: bool,
    src: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let target: PyReadonlyArrayDyn<'py, T> = target.extract()?;
    let weights: Option<PyReadonlyArrayDyn<'py, T>> = weights.map(|w| w.extract()).transpose()?;
    let src: Option<PyReadonlyArrayDyn<'py, T>> = src.map(|s| s.extract()).transpose()?;
    let mut rw = writable::<T>(dst)?;
    let shape = rw.shape().to_vec();
    let (b, d) = match shape[..] {
        [b, n, d] if (d == 2 || d == 3) && target.shape() == [1, n, d] => (b, d),
        _ => {
            return Err(PyValueError::new_err(
                "expected frames (B, n, 2 or 3) and one target (1, n, d)",
            ))
        }
    };
    if src.as_ref().is_some_and(|s| s.shape() != &shape[..]) {
        return Err(PyValueError::new_err("source and output shapes differ"));
    }
    let reference = c_order(&target, "target")?;
    let weights = weights
        .as_ref()
        .map(|w| batch_of(w, 1, "weights").map(|(w, _)| w))
        .transpose()?;
    let src = src.as_ref().map(|s| c_order(s, "source")).transpose()?;
    let out = rw
        .as_slice_mut()
        .map_err(|_| PyValueError::new_err("the output must be C-contiguous"))?;
    let opts = AlignOptions {
        scale,
        reflection: false,
    };
    alignment_arrays::<T>(py, &[b], d, |cols| match d {
        2 => batch::superpose_into::<T, 2>(src, out, reference, weights, opts, cols),
        _ => batch::superpose_into::<T, 3>(src, out, reference, weights, opts, cols),
    })
}
