//! Each item's weighted centroids and cross-covariance in f64, what the alignment's derivative
//! starts from (derivations/gradients.md, sections 2–4): the centroids by two passes, kept as
//! unevaluated sums (a centroid rounded to one f64 is off by offset × ε, which every centred
//! point, and so section 4's gradients, would carry), then H = Σ wᵢ x′ᵢ y′ᵢᵀ and
//! Sₓ = Σ wᵢ ‖x′ᵢ‖² over the centred points.

use rayon::prelude::*;

use crate::align::BlockMath;
use crate::lane::Real;
use crate::threads::{install, items_per_job};
use crate::Error;

/// Values per item in [`pair_moments`]'s output: x̄ (`D`), ȳ (`D`), H row-major (`D·D`) and
/// Sₓ = Σ wᵢ ‖x′ᵢ‖² (the scale's denominator).
pub const fn moments_len(d: usize) -> usize {
    2 * d + d * d + 1
}

/// The moments of a batch of `B = out.len() / moments_len(D)` pairs of `n` points, each
/// input one per item or one for all (the weights optional), into `out` (`B` rows of
/// [`moments_len`]`(D)` values).
///
/// # Errors
/// [`Error::BufferLength`] when an input matches neither one item nor the batch, or `out`
/// is not whole rows.
pub fn pair_moments<T: Real, const D: usize>(
    source: &[T],
    target: &[T],
    weights: Option<&[T]>,
    n: usize,
    out: &mut [f64],
) -> Result<(), Error> {
    let row = moments_len(D);
    let items = out.len() / row;
    let offset = |name: &str, got: usize, one: usize| -> Result<usize, Error> {
        if got == items * one {
            Ok(one)
        } else if got == one {
            Ok(0)
        } else {
            Err(Error::BufferLength {
                buffer: name.into(),
                expected: items * one,
                got,
            })
        }
    };
    if out.len() != items * row {
        return Err(Error::BufferLength {
            buffer: "moments".into(),
            expected: items * row,
            got: out.len(),
        });
    }
    let steps = [
        offset("source", source.len(), n * D)?,
        offset("target", target.len(), n * D)?,
        weights.map_or(Ok(0), |w| offset("weights", w.len(), n))?,
    ];
    if items == 0 || n == 0 {
        out.fill(0.0);
        return Ok(());
    }
    let per_job = items_per_job(n);
    let run = |(job, chunk): (usize, &mut [f64])| {
        for (i, m) in chunk.chunks_exact_mut(row).enumerate() {
            let item = job * per_job + i;
            let xs = &source[item * steps[0]..][..n * D];
            let ys = &target[item * steps[1]..][..n * D];
            let ws = weights.map(|w| &w[item * steps[2]..][..n]);
            item_moments::<T, D>(xs, ys, ws, m);
        }
    };
    if items <= per_job {
        run((0, out));
    } else {
        install(|| out.par_chunks_mut(per_job * row).enumerate().for_each(run));
    }
    Ok(())
}

/// A weighted centroid as an unevaluated sum `hi + lo`: a point less it, `(p − hi) − lo`, is
/// exact to the spread's rounding, while a centroid rounded to one f64 is off by up to
/// ε |offset|, an error every centred point shares (and each point's gradient carries).
#[derive(Clone, Copy)]
pub(super) struct Centroid<const D: usize> {
    hi: [f64; D],
    lo: [f64; D],
}

impl<const D: usize> Centroid<D> {
    /// Axis `a` of a point less the centroid.
    #[inline(always)]
    pub(super) fn centre(&self, a: usize, v: f64) -> f64 {
        (v - self.hi[a]) - self.lo[a]
    }

    /// A block of points less the centroid, axis by axis (as [`Centroid::centre`]; a plain
    /// loop, so that the block operations stay in the caller's dispatched copy).
    #[inline(always)]
    pub(super) fn centre_block<Q: BlockMath>(&self, mut p: [Q; D]) -> [Q; D] {
        for (a, v) in p.iter_mut().enumerate() {
            *v = v.sub(Q::splat(self.hi[a])).sub(Q::splat(self.lo[a]));
        }
        p
    }

    /// The centroid, rounded once.
    pub(super) fn value(&self) -> [f64; D] {
        core::array::from_fn(|a| self.hi[a] + self.lo[a])
    }
}

/// Points per step of [`centroid`]'s sums: point `j` goes into the `j % SUM_LANES`-th sum, so
/// that the additions do not each wait on the last, and a step's `SUM_LANES · D` coordinates
/// are contiguous (they vectorise).
const SUM_LANES: usize = 4;

/// The weighted centroid of one item's points, in f64: the mean, then (for f64 inputs) the
/// mean of the points less it, which corrects its rounding. For f32 inputs the f64 mean is
/// already the centroid to 2⁻²⁹ of the spread (an f32 point set resolves its spread only
/// to offsets of 2²³ times it), so `lo` is 0.
#[inline(always)]
pub(super) fn centroid<T: Real, const D: usize>(
    ps: &[T],
    ws: Option<&[T]>,
    total: f64,
) -> Centroid<D> {
    let hi = mean(ps, ws, total, &[0.0; D]);
    let lo = if T::epsilon().to_f64() > 1e-10 {
        [0.0; D]
    } else {
        mean(ps, ws, total, &hi)
    };
    Centroid { hi, lo }
}

/// Σ wᵢ (pᵢ − shift) / W in [`SUM_LANES`] interleaved sums, added pairwise at the end.
#[inline(always)]
fn mean<T: Real, const D: usize>(
    ps: &[T],
    ws: Option<&[T]>,
    total: f64,
    shift: &[f64; D],
) -> [f64; D] {
    // Element k of a step is axis k % D of its (k / D)-th point.
    let mut acc = [[0.0f64; D]; SUM_LANES];
    let step = SUM_LANES * D;
    let whole = ps.len() / step;
    // A weight of 1 multiplies exactly: the unweighted loop (which vectorises) gives the
    // same bits as the weighted one would with unit weights.
    match ws {
        None => {
            for chunk in ps.chunks_exact(step) {
                for (l, lane) in acc.iter_mut().enumerate() {
                    for a in 0..D {
                        lane[a] += chunk[l * D + a].to_f64() - shift[a];
                    }
                }
            }
        }
        Some(w) => {
            for (chunk, w) in ps.chunks_exact(step).zip(w.chunks_exact(SUM_LANES)) {
                for (l, lane) in acc.iter_mut().enumerate() {
                    let w = w[l].to_f64();
                    for a in 0..D {
                        lane[a] += w * (chunk[l * D + a].to_f64() - shift[a]);
                    }
                }
            }
        }
    }
    for (l, p) in ps[whole * step..].chunks_exact(D).enumerate() {
        let w = ws.map_or(1.0, |w| w[whole * SUM_LANES + l].to_f64());
        for a in 0..D {
            acc[l][a] += w * (p[a].to_f64() - shift[a]);
        }
    }
    core::array::from_fn(|a| ((acc[0][a] + acc[1][a]) + (acc[2][a] + acc[3][a])) / total)
}

#[inline(always)]
fn item_moments<T: Real, const D: usize>(xs: &[T], ys: &[T], ws: Option<&[T]>, out: &mut [f64]) {
    let weight = |j: usize| ws.map_or(1.0, |w| w[j].to_f64());
    let total: f64 = (0..xs.len() / D).map(weight).sum();
    let (xc, yc) = (
        centroid::<T, D>(xs, ws, total),
        centroid::<T, D>(ys, ws, total),
    );
    let mut h = [[0.0; D]; D];
    let mut sx = 0.0;
    for (j, (p, q)) in xs.chunks_exact(D).zip(ys.chunks_exact(D)).enumerate() {
        let w = weight(j);
        let x: [f64; D] = core::array::from_fn(|a| xc.centre(a, p[a].to_f64()));
        let y: [f64; D] = core::array::from_fn(|a| yc.centre(a, q[a].to_f64()));
        for a in 0..D {
            sx += w * x[a] * x[a];
            for b in 0..D {
                h[a][b] += w * x[a] * y[b];
            }
        }
    }
    out[..D].copy_from_slice(&xc.value());
    out[D..2 * D].copy_from_slice(&yc.value());
    for a in 0..D {
        out[2 * D + a * D..][..D].copy_from_slice(&h[a]);
    }
    out[2 * D + D * D] = sx;
}
