//! Affine least squares: `min Σ wᵢ ‖tᵢ − (M sᵢ + b)‖²` over all linear `M` and `b`.
//!
//! With centred points, `M = C_ts C_ss⁺` where `C_ts = Σ wᵢ t'ᵢ s'ᵢᵀ` and `C_ss = Σ wᵢ s'ᵢ s'ᵢᵀ`
//! (the normal equations), `b = t̄ − M s̄`. `C_ss` is symmetric positive semi-definite; its
//! pseudo-inverse comes from our `eigh`, dropping eigenvalues at or below `d·ε·λ_max`, so a
//! rank-deficient (collinear, coplanar) source gives the minimum-norm `M` instead of failing.

use super::sums::{centroids, residual};
use super::{check_lengths, point, validate, weight, Points};
use crate::decomp::Decompose;
use crate::error::Error;
use crate::lane::Real;
use crate::mat::{Mat, Vector};

/// The affine map `x ↦ linear · x + translation` found by [`align_affine`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AffineAlignment<T, const D: usize> {
    /// The linear part `M`.
    pub linear: Mat<T, D>,
    /// The translation `b`.
    pub translation: Vector<T, D>,
    /// `√(Σ wᵢ ‖rᵢ‖² / Σ wᵢ)` of the residuals.
    pub rmsd: T,
    /// Rank of the source covariance `C_ss` (d when `M` is unique).
    pub rank: u32,
}

/// The affine least-squares fit of `source` onto `target`.
///
/// # Errors
/// As [`super::align`].
pub fn align_affine<T: Real, const D: usize>(
    source: Points<'_, T>,
    target: &[T],
) -> Result<AffineAlignment<T, D>, Error>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let (s, w) = (source.coords, source.weights);
    check_lengths::<T, D>(s, target, w)?;
    validate(s, target, w, D, 0)?;
    Ok(affine_item::<T, D>(s, target, w))
}

pub(crate) fn affine_item<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
) -> AffineAlignment<T, D>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let n = s.len() / D;
    let (cs, ct, total) = centroids::<T, D>(s, t, w);
    let (mut css, mut cts) = (Mat::<f64, D>::zero(), Mat::<f64, D>::zero());
    for i in 0..n {
        let ds = point::<T, D>(s, i) - cs.hi - cs.lo;
        let dt = point::<T, D>(t, i) - ct.hi - ct.lo;
        let wi = weight(w, i);
        css = css + ds.outer(ds) * wi;
        cts = cts + dt.outer(ds) * wi;
    }
    let e = css.eigh();
    let top = e.values[D - 1];
    let tol = D as f64 * T::epsilon().to_f64() * top;
    let mut inv_diag = Vector::<f64, D>::zero();
    let mut rank = 0;
    for k in 0..D {
        if e.values[k] > tol && top > 0.0 {
            inv_diag[k] = 1.0 / e.values[k];
            rank += 1;
        }
    }
    let pinv = e.vectors * Mat::from_diagonal(inv_diag) * e.vectors.transpose();
    let m = cts * pinv;
    let b = ct.centroid() - m * cs.centroid();
    let sum = residual::<T, D>(s, t, w, &m, (&cs, &ct), total);
    let cast = |x: f64| T::splat(x);
    AffineAlignment {
        linear: Mat(m.0.map(|r| r.map(cast))),
        translation: Vector(b.0.map(cast)),
        rmsd: cast((sum / total).sqrt()),
        rank,
    }
}
