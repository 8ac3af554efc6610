//! 2x2 SVD in closed form, by two plane rotations (a two-sided Jacobi step).
//!
//! First a rotation `G` makes `GᵀA` symmetric (`tan φ = (a₁₀ − a₀₁)/(a₀₀ + a₁₁)`), then one
//! Jacobi rotation `J` diagonalises it: `A = (G J) diag(d) Jᵀ`. Both factors are rotations,
//! so the result is the rotation convention directly; ordering by `|d|` uses a quarter turn
//! of both factors, which keeps their determinants. Unlike the seed's version this has no
//! division by a singular value, so a zero column, a zero matrix or a reflection are ordinary
//! inputs; see `derivations/svd2.md`.

use super::{cos_sin, hypot, jacobi_tangent, prescale, unscaled, Svd};
use crate::lane::Lane;
use crate::mat::{Mat, Vector};

/// SVD of a 2x2 matrix with `det U = det V = +1`, `s₀ ≥ |s₁|`, `sign s₁ = sign det A`.
#[inline(always)]
pub fn svd2_rotations<T: Lane>(a: &Mat<T, 2>) -> Svd<T, 2> {
    let (b, scale, finite) = prescale(a);
    unscaled(svd2_prescaled(&b), scale, finite)
}

/// [`svd2_rotations`] of a matrix from [`prescale`] (finite, largest entry in [2, 4) or 0),
/// in its scale.
#[inline(always)]
pub(crate) fn svd2_prescaled<T: Lane>(b: &Mat<T, 2>) -> Svd<T, 2> {
    let zero = T::splat(0.0);
    let one = T::splat(1.0);
    let [[a00, a01], [a10, a11]] = b.0;

    // G = [[cg, −sg], [sg, cg]] with GᵀB symmetric.
    let (x, y) = (a00 + a11, a10 - a01);
    let h = hypot(x, y);
    let nonzero = zero.lt(h);
    let safe_h = T::select(nonzero, h, one);
    let cg = T::select(nonzero, x / safe_h, one);
    let sg = T::select(nonzero, y / safe_h, zero);
    let p = cg * a00 + sg * a10;
    let q = T::splat(0.5) * ((cg * a01 + sg * a11) + (cg * a10 - sg * a00));
    let r = cg * a11 - sg * a01;

    // J diagonalises [[p, q], [q, r]].
    let t = jacobi_tangent(p, q, r);
    let (cj, sj) = cos_sin(t);
    let mut d0 = p + t * q;
    let mut d1 = r - t * q;

    // U = G J, a rotation by the sum of the two angles.
    let mut cu = cg * cj - sg * sj;
    let mut su = sg * cj + cg * sj;
    let mut cv = cj;
    let mut sv = sj;

    // Order by magnitude: a quarter turn of U and V swaps the singular values.
    let swap = d0.abs().lt(d1.abs());
    (d0, d1) = (T::select(swap, d1, d0), T::select(swap, d0, d1));
    (cu, su) = (T::select(swap, -su, cu), T::select(swap, cu, su));
    (cv, sv) = (T::select(swap, -sv, cv), T::select(swap, cv, sv));

    // The largest must be non-negative: U ← −U (a half turn) flips both signs.
    let flip = d0.sign_or_one();
    d0 *= flip;
    d1 *= flip;
    cu *= flip;
    su *= flip;

    let u = Mat([[cu, -su], [su, cu]]);
    let v = Mat([[cv, -sv], [sv, cv]]);
    Svd {
        u,
        s: Vector([d0, d1]),
        v,
    }
}
