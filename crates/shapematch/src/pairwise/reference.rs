//! The scalar references of the tiles: one pair's `H` and RMSD the way every lane of
//! [`super::rmsd_matrix`] computes them, for the lane-by-lane tests.

use super::{centred, frame, one_pass, pair_rmsd_of, total_weight, Frame};
use crate::align::qcp::lambda_max;
use crate::decomp::Decompose;
use crate::mat::Mat;

/// `H = Σₖ xₖ yₖᵀ` of one pair, summed as the tiles sum each lane: the scalar reference.
pub fn cross_reference<const D: usize>(x: &[f64], y: &[f64]) -> Mat<f64, D> {
    let mut h = Mat::<f64, D>::zero();
    for (xk, yk) in x.chunks_exact(D).zip(y.chunks_exact(D)) {
        for a in 0..D {
            for b in 0..D {
                h.0[a][b] = xk[a].mul_add(yk[b], h.0[a][b]);
            }
        }
    }
    h
}

/// One pair the scalar way, step by step as the tiles take it (the reference that every
/// lane of [`super::rmsd_matrix`] reproduces, on every level): the RMSD of frame `y` onto frame `x`.
pub fn pair_reference<const D: usize>(x: &[f32], y: &[f32], weights: Option<&[f32]>) -> f32
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let n = x.len() / D;
    let (fa, fb) = (frame::<D>(x, weights), frame::<D>(y, weights));
    // Both frames centred, the row frame's points weighted, as the tiles lay them out.
    let laid_out = |c: &[f32], f: &Frame<D>, weighted: bool| -> Vec<f64> {
        let mut out = vec![0.0; n * D];
        for (k, (o, p)) in out.chunks_exact_mut(D).zip(c.chunks_exact(D)).enumerate() {
            let wk = weights
                .filter(|_| weighted)
                .map_or(1.0, |w| f64::from(w[k]));
            centred(o, p, f, wk);
        }
        out
    };
    let h = cross_reference::<D>(&laid_out(x, &fa, true), &laid_out(y, &fb, false));
    let (lambda, err) = lambda_max::<f64, D>(&h, (fa.e + fb.e) * 0.5);
    let m2 = one_pass::<f64>(fa.e, fb.e, lambda, err, total_weight(weights, n), n);
    pair_rmsd_of::<D>(
        (x, y),
        fa.key == fb.key,
        Some(m2).filter(|&v| v >= 0.0),
        weights,
    )
}
