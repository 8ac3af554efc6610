//! The items of a batch of point-set pairs: broadcasting, shape checks, validation of each
//! item, and the lanes of the SVD that aligns a group of them together.

use crate::decomp::Svd;
use crate::error::Error;
use crate::lane::{Real, WideLane};
use crate::mat::{Mat, Vector};

/// A batch of point sets: `items` sets of `n` points of dimension `D`, flat and row-major.
/// `items == 1` broadcasts the one set against every item of the other inputs.
#[derive(Clone, Copy, Debug)]
pub struct PointBatch<'a, T> {
    /// `items·n·D` coordinates (or `items·n` weights).
    pub data: &'a [T],
    /// Number of items: 1 (broadcast) or the batch size.
    pub items: usize,
}

/// Item `i` of a (possibly broadcast) batch with `per` values per item.
pub(super) fn item<'a, T>(b: PointBatch<'a, T>, i: usize, per: usize) -> &'a [T] {
    let j = if b.items == 1 { 0 } else { i };
    &b.data[j * per..(j + 1) * per]
}

/// Check the shapes of a batch of pairs (broadcasting single items): the item count and the
/// points per item.
pub(super) fn check_pairs<T: Copy>(
    d: usize,
    source: PointBatch<'_, T>,
    target: PointBatch<'_, T>,
    weights: Option<PointBatch<'_, T>>,
) -> Result<(usize, usize), Error> {
    let count = source
        .items
        .max(target.items)
        .max(weights.map_or(1, |w| w.items));
    let n = source.data.len() / (source.items.max(1) * d);
    for (name, b, per) in [
        ("source", Some(source), n * d),
        ("target", Some(target), n * d),
        ("weights", weights, n),
    ] {
        let Some(b) = b else { continue };
        if b.items != 1 && b.items != count {
            return Err(Error::BufferLength {
                buffer: name.into(),
                expected: count * per,
                got: b.data.len(),
            });
        }
        if b.data.len() != b.items * per {
            return Err(Error::BufferLength {
                buffer: name.into(),
                expected: b.items * per,
                got: b.data.len(),
            });
        }
    }
    if n == 0 {
        return Err(Error::NoPoints);
    }
    Ok((count, n))
}

/// One pair of a batch: source and target coordinates, optional weights.
pub(super) type Pair<'a, T> = (&'a [T], &'a [T], Option<&'a [T]>);

/// Item `i` of a batch already checked by [`check_pairs`], its weights validated, and its
/// coordinates too where `coordinates` (the alignments check them in their first pass).
pub(super) fn pair<'a, T: Real>(
    d: usize,
    n: usize,
    (source, target, weights): Batches<'a, T>,
    i: usize,
    coordinates: bool,
) -> Result<Pair<'a, T>, Error> {
    let (s, t) = (item(source, i, n * d), item(target, i, n * d));
    let w = weights.map(|w| item(w, i, n));
    if coordinates {
        super::validate(s, t, w, d, i)?;
    } else {
        super::validate_weights(w, i)?;
    }
    Ok((s, t, w))
}

/// Source, target and optional weights of a batch.
pub(super) type Batches<'a, T> = (
    PointBatch<'a, T>,
    PointBatch<'a, T>,
    Option<PointBatch<'a, T>>,
);

/// The error of the first bad item: rayon reports some failing item, this one is
/// deterministic.
pub(super) fn first_error<T: Real>(
    d: usize,
    n: usize,
    batches: Batches<'_, T>,
    count: usize,
) -> Error {
    (0..count)
        .find_map(|i| pair(d, n, batches, i, true).err())
        .expect("a failing item exists")
}

/// Pairs aligned together: the lanes of one lane-parallel SVD of their `H` matrices.
pub(super) const ALIGN_GROUP: usize = <<f64 as Real>::Wide as WideLane>::LANES;

/// Lane `l` of a group's matrix set to `m`.
#[inline(always)]
pub(super) fn set_lane<const D: usize>(
    h: &mut Mat<<f64 as Real>::Wide, D>,
    l: usize,
    m: &Mat<f64, D>,
) {
    for i in 0..D {
        for j in 0..D {
            h.0[i][j].set_lane(l, m.0[i][j]);
        }
    }
}

/// Lane `l` of a group's SVD: the SVD of the matrix set in that lane.
#[inline(always)]
pub(super) fn svd_lane<const D: usize>(svd: &Svd<<f64 as Real>::Wide, D>, l: usize) -> Svd<f64, D> {
    let mut one = Svd {
        u: Mat::<f64, D>::zero(),
        s: Vector::<f64, D>::zero(),
        v: Mat::<f64, D>::zero(),
    };
    for i in 0..D {
        for j in 0..D {
            one.u.0[i][j] = svd.u.0[i][j].lane(l);
            one.v.0[i][j] = svd.v.0[i][j].lane(l);
        }
        one.s.0[i] = svd.s.0[i].lane(l);
    }
    one
}
