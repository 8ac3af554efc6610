//! The sums of the one-pass frames path: a reference centred once, and each frame's
//! uncentred sums against it in runs of [`FRAME_RUN`] blocks.

use super::point::{centroids, Centre};
use super::{sum, sums, BlockMath, Pass, Weights, P};
use crate::align::weight;
use crate::lane::Real;
use crate::mat::{Mat, Vector};

/// A reference point set centred once for many frames: its weighted, centred coordinates
/// `wᵢ r′ᵢ` in f64, full blocks side by side by coordinate (`P` values of `x`, then of `y`,
/// …: the lanes the frame's blocks meet), then the last points row by row.
#[derive(Clone, Debug)]
pub(crate) struct Reference<const D: usize> {
    pub(crate) weighted: Vec<f64>,
    pub(crate) centre: Centre<D>,
    pub(crate) total: f64,
    /// `Σ wᵢ ‖r′ᵢ‖²`.
    pub(crate) variance: f64,
    /// `Σ wᵢ r′ᵢ`: zero but for rounding, which the frames' `H` takes out.
    pub(crate) first: Vector<f64, D>,
}

impl<const D: usize> Reference<D> {
    /// `r′ᵢ = (rᵢ − hi) − lo`, accurate to the rounding of the centred value itself.
    pub(crate) fn new<T: Real>(r: &[T], w: Option<&[T]>) -> Result<Self, crate::error::Error> {
        let (centre, _, total) = centroids::<T, D>(r, r, w);
        let n = r.len() / D;
        let full = n / P;
        let mut weighted = crate::alloc::with_capacity(n * D)?;
        weighted.resize(n * D, 0.0);
        let (mut variance, mut first) = (0.0, Vector::<f64, D>::zero());
        for i in 0..n {
            let wi = weight(w, i);
            for a in 0..D {
                let c = (r[i * D + a].to_f64() - centre.hi[a]) - centre.lo[a];
                let slot = if i < full * P {
                    (i / P * D + a) * P + i % P
                } else {
                    i * D + a
                };
                weighted[slot] = wi * c;
                variance += wi * c * c;
                first.0[a] += wi * c;
            }
        }
        Ok(Reference {
            weighted,
            centre,
            total,
            variance,
            first,
        })
    }
}

/// Blocks summed apart in [`frame_sums`] before they are added to the totals.
pub(crate) const FRAME_RUN: usize = 64;

/// The sums of one frame `x` against a [`Reference`]: `(Σ wᵢ xᵢ, Σ wᵢ ‖xᵢ‖², Σ xᵢ (wᵢ r′ᵢ)ᵀ)`,
/// in one pass over the frame, uncentred (the caller bounds what that costs).
#[inline(always)]
pub(crate) fn frame_sums<T: Real, const D: usize>(
    x: &[T],
    w: Option<&[T]>,
    reference: &[f64],
) -> (Vector<f64, D>, f64, Mat<f64, D>) {
    sums(FrameSums::<T, D> { x, reference }, w)
}

struct FrameSums<'a, T, const D: usize> {
    x: &'a [T],
    reference: &'a [f64],
}

impl<T: Real, const D: usize> Pass<T> for FrameSums<'_, T, D> {
    type Output = (Vector<f64, D>, f64, Mat<f64, D>);
    #[inline(always)]
    fn over<W: Weights, Q: BlockMath>(self, w: W) -> Self::Output {
        frame_sums_in::<T, D, W, Q>(self.x, self.reference, w)
    }
}

#[inline(always)]
fn frame_sums_in<T: Real, const D: usize, W: Weights, Q: BlockMath>(
    x: &[T],
    reference: &[f64],
    w: W,
) -> (Vector<f64, D>, f64, Mat<f64, D>) {
    let zero = Q::splat(0.0);
    let (mut sx, mut sq, mut h) = ([zero; D], zero, [[zero; D]; D]);
    let n = x.len() / D;
    let full = n / P;
    // Runs of FRAME_RUN blocks are summed apart and then added up, so that each sum rounds
    // to (FRAME_RUN + n / (P·FRAME_RUN) + 8) ε of its terms rather than to n ε: the bound the
    // frames check their results against (`align::frames`).
    for start in (0..full).step_by(FRAME_RUN) {
        let (mut rx, mut rq, mut rh) = ([zero; D], zero, [[zero; D]; D]);
        for b in start..full.min(start + FRAME_RUN) {
            let bx = Q::block::<T, D>(&x[b * P * D..]);
            let bw = Q::from_lanes(w.block(b * P));
            let r = &reference[b * P * D..][..P * D];
            // Fused multiply-adds: one instruction each on the AVX2 level, fewer roundings
            // than the bound allows for, and the same on every level (`BlockMath::mul_add`).
            let mut q = bx[0].mul(bx[0]);
            for a in 0..D {
                rx[a] = rx[a].add(bx[a].mul(bw));
                if a > 0 {
                    q = bx[a].mul_add(bx[a], q);
                }
                for c in 0..D {
                    rh[a][c] = bx[a].mul_add(Q::run(&r[c * P..]), rh[a][c]);
                }
            }
            rq = q.mul_add(bw, rq);
        }
        for a in 0..D {
            sx[a] = sx[a].add(rx[a]);
            for c in 0..D {
                h[a][c] = h[a][c].add(rh[a][c]);
            }
        }
        sq = sq.add(rq);
    }
    // The last points, fewer than a block, one at a time (the same on every level).
    let (mut rx, mut rq, mut rh) = ([0.0; D], 0.0, [[0.0; D]; D]);
    for i in full * P..n {
        let wi = w.at(i);
        let mut q = 0.0;
        for a in 0..D {
            let v = x[i * D + a].to_f64();
            rx[a] += v * wi;
            q += v * v;
            for c in 0..D {
                rh[a][c] += v * reference[i * D + c];
            }
        }
        rq += q * wi;
    }
    (
        Vector(core::array::from_fn(|a| sum(sx[a]) + rx[a])),
        sum(sq) + rq,
        Mat(core::array::from_fn(|a| {
            core::array::from_fn(|c| sum(h[a][c]) + rh[a][c])
        })),
    )
}
