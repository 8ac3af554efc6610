//! Each item's weighted centroids and cross-covariance in f64, what the alignment's derivative
//! starts from (derivations/gradients.md, sections 2–4): the centroids by two passes (the
//! second removes the first's rounding, offset × ε, which section 4's gradients would carry),
//! then H = Σ wᵢ x′ᵢ y′ᵢᵀ and Sₓ = Σ wᵢ ‖x′ᵢ‖² over the centred points.

use rayon::prelude::*;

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

#[inline(always)]
fn item_moments<T: Real, const D: usize>(xs: &[T], ys: &[T], ws: Option<&[T]>, out: &mut [f64]) {
    let weight = |j: usize| ws.map_or(1.0, |w| w[j].to_f64());
    let total: f64 = (0..xs.len() / D).map(weight).sum();
    let centroid = |ps: &[T], shift: &[f64; D]| -> [f64; D] {
        let mut sum = [0.0; D];
        for (j, p) in ps.chunks_exact(D).enumerate() {
            let w = weight(j);
            for a in 0..D {
                sum[a] += w * (p[a].to_f64() - shift[a]);
            }
        }
        core::array::from_fn(|a| shift[a] + sum[a] / total)
    };
    let (xc, yc) = (centroid(xs, &[0.0; D]), centroid(ys, &[0.0; D]));
    let (xc, yc) = (centroid(xs, &xc), centroid(ys, &yc));
    let mut h = [[0.0; D]; D];
    let mut sx = 0.0;
    for (j, (p, q)) in xs.chunks_exact(D).zip(ys.chunks_exact(D)).enumerate() {
        let w = weight(j);
        let x: [f64; D] = core::array::from_fn(|a| p[a].to_f64() - xc[a]);
        let y: [f64; D] = core::array::from_fn(|a| q[a].to_f64() - yc[a]);
        for a in 0..D {
            sx += w * x[a] * x[a];
            for b in 0..D {
                h[a][b] += w * x[a] * y[b];
            }
        }
    }
    out[..D].copy_from_slice(&xc);
    out[D..2 * D].copy_from_slice(&yc);
    for a in 0..D {
        out[2 * D + a * D..][..D].copy_from_slice(&h[a]);
    }
    out[2 * D + D * D] = sx;
}
