//! `λ = max_R tr(R H)`, the largest eigenvalue of Horn's quaternion matrix `K(H)`, without
//! an SVD: Newton's method on K's characteristic polynomial from an upper bound, which it
//! approaches monotonically (Theobald's QCP), with a bound on its own rounding; in 2D the
//! closed form `√((h₀₀ + h₁₁)² + (h₁₀ − h₀₁)²)`. The RMSD after superposition is then
//! `√((E_a + E_b − 2λ) / W)`: the frames path and the RMSD matrix take it from here.

use crate::lane::{Lane, Mask};
use crate::mat::Mat;

/// Newton steps at most (from the upper bound; a simple root takes a handful).
const NEWTON: usize = 64;
/// Newton stops after a step of at most this share of `λ`.
const NEWTON_STOP: f64 = 1.0 / (1u64 << 30) as f64;

/// `λ = max_R tr(R H)` over proper rotations and a bound on its error from the rounding of
/// this computation alone (infinite where it cannot be bounded: a double root); `upper`
/// bounds `λ` from above (`(E_a + E_b) / 2`).
#[inline(always)]
pub fn lambda_max<L: Lane, const D: usize>(h: &Mat<L, D>, upper: L) -> (L, L) {
    if D == 2 {
        let g = |i: usize, j: usize| h.0[i][j];
        let (p, q) = (g(0, 0) + g(1, 1), g(1, 0) - g(0, 1));
        let lambda = (p * p + q * q).sqrt();
        return (lambda, lambda * L::splat(4.0 * f64::EPSILON));
    }
    let g = |i: usize, j: usize| h.0[i][j];
    let (sxx, sxy, sxz) = (g(0, 0), g(0, 1), g(0, 2));
    let (syx, syy, syz) = (g(1, 0), g(1, 1), g(1, 2));
    let (szx, szy, szz) = (g(2, 0), g(2, 1), g(2, 2));
    // Horn's symmetric K, whose largest eigenvalue is max tr(R H).
    let (k00, k11) = (sxx + syy + szz, sxx - syy - szz);
    let (k22, k33) = (syy - sxx - szz, szz - sxx - syy);
    let (k01, k02, k03) = (syz - szy, szx - sxz, sxy - syx);
    let (k12, k13, k23) = (sxy + syx, szx + sxz, syz + szy);
    // det K from the 2×2 minors of its first two rows times the complementary ones of its
    // last two (Laplace's expansion).
    let m = |a: L, b: L, c: L, d: L| a * b - c * d;
    let c0 = m(k00, k11, k01, k01) * m(k22, k33, k23, k23)
        - m(k00, k12, k01, k02) * m(k12, k33, k13, k23)
        + m(k00, k13, k01, k03) * m(k12, k23, k13, k22)
        + m(k01, k12, k11, k02) * m(k02, k33, k03, k23)
        - m(k01, k13, k11, k03) * m(k02, k23, k03, k22)
        + m(k02, k13, k12, k03) * m(k02, k13, k03, k12);
    // The characteristic polynomial λ⁴ + c₂λ² + c₁λ + c₀ (K is traceless).
    let sq = |x: L| x * x;
    let frob2 =
        sq(sxx) + sq(sxy) + sq(sxz) + sq(syx) + sq(syy) + sq(syz) + sq(szx) + sq(szy) + sq(szz);
    let c2 = L::splat(-2.0) * frob2;
    let det = sxx * (syy * szz - syz * szy) - sxy * (syx * szz - syz * szx)
        + sxz * (syx * szy - syy * szx);
    let c1 = L::splat(-8.0) * det;
    let f = |x: L| ((x * x + c2) * x + c1) * x + c0;
    let df = |x: L| (L::splat(4.0) * x * x + L::splat(2.0) * c2) * x + c1;
    let zero = L::splat(0.0);
    let mut lambda = upper;
    let mut done = upper.le(zero);
    for _ in 0..NEWTON {
        let step = f(lambda) / df(lambda);
        // From above, the steps shrink quadratically near a simple root: after a step of
        // 2⁻³⁰ λ the next would be below f64's rounding. (Near a double root they only
        // halve; the bound below then sees the distance left, and the pair falls back.)
        let small = step.abs().le(L::splat(NEWTON_STOP) * lambda.abs());
        lambda = L::select(done, lambda, lambda - step);
        done = done | small | !step.is_finite();
        if done.all() {
            break;
        }
    }
    // |δλ| ≤ (4 |f(λ)| + the rounding of f at λ) / f′(λ) (see the module docs): the rounding
    // of each term and of the coefficients, with every |Kᵢⱼ| ≤ Σ |Hᵢⱼ| = m.
    let m = h.0.iter().flatten().fold(zero, |acc, &x| acc + x.abs());
    let (l1, m2) = (lambda.abs(), m * m);
    let terms = sq(sq(l1)) + c2.abs() * sq(l1) + c1.abs() * l1 + c0.abs();
    let coefficients =
        L::splat(24.0) * sq(m2) + L::splat(8.0) * m2 * m * l1 + L::splat(2.0) * m2 * sq(l1);
    let rounding = L::splat(64.0 * f64::EPSILON) * (terms + coefficients);
    let slope = df(lambda);
    let err = (L::splat(4.0) * f(lambda).abs() + rounding) / slope;
    let bounded = done & zero.lt(slope) & err.is_finite();
    let err = L::select(bounded, err, L::splat(f64::INFINITY));
    let empty = upper.le(zero);
    (L::select(empty, zero, lambda), L::select(empty, zero, err))
}
