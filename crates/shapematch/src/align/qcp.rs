//! `λ = max_R tr(R H)`, the largest eigenvalue of Horn's quaternion matrix `K(H)`, without
//! an SVD: Newton's method on K's characteristic polynomial from an upper bound, which it
//! approaches monotonically (Theobald's QCP), with a bound on its own rounding; in 2D the
//! closed form `√((h₀₀ + h₁₁)² + (h₁₀ − h₀₁)²)`. The RMSD after superposition is then
//! `√((E_a + E_b − 2λ) / W)`: the frames path and the RMSD matrix take it from here.
//!
//! [`rotation_max`] then gives the rotation itself from λ, without an SVD: in 3D the unit
//! quaternion that is K's eigenvector for λ, a column of the adjugate of `λI − K`; in 2D
//! the angle of `(h₀₀ + h₁₁, h₁₀ − h₀₁)`; each with an a-posteriori bound on its error.
//! The bound, in 3D (see `derivations/qcp_rotation.md`): K's other eigenvalues are at
//! least `g = P′(λ) / (16 ‖H‖²_F)` below λ (P′(λ₁) = Π (λ₁ − λⱼ), each factor but the
//! first at most `2ρ(K) ≤ 4 ‖H‖_F`); a perturbation `δ` of λ (its error) and of K (its
//! rounding) turns the adjugate's column by at most about `δ / g`, and the cofactors'
//! own rounding by `ε B³ / P′(λ)` with `B` a bound on the entries of `λI − K`.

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
    let [[k00, k01, k02, k03], [_, k11, k12, k13], [_, _, k22, k23], [_, _, _, k33]] =
        horn(&in_3d(h));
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

/// `h` as the 3×3 matrix it is in the 3D branches (`D == 3`).
#[inline(always)]
fn in_3d<L: Lane, const D: usize>(h: &Mat<L, D>) -> Mat<L, 3> {
    Mat(core::array::from_fn(|i| {
        core::array::from_fn(|j| h.0[i][j])
    }))
}

/// Horn's symmetric quaternion matrix `K(H)` (traceless; λ is its largest eigenvalue).
#[inline(always)]
fn horn<L: Lane>(h: &Mat<L, 3>) -> [[L; 4]; 4] {
    let g = |i: usize, j: usize| h.0[i][j];
    let (k00, k11) = (g(0, 0) + g(1, 1) + g(2, 2), g(0, 0) - g(1, 1) - g(2, 2));
    let (k22, k33) = (g(1, 1) - g(0, 0) - g(2, 2), g(2, 2) - g(0, 0) - g(1, 1));
    let (k01, k02, k03) = (g(1, 2) - g(2, 1), g(2, 0) - g(0, 2), g(0, 1) - g(1, 0));
    let (k12, k13, k23) = (g(0, 1) + g(1, 0), g(2, 0) + g(0, 2), g(1, 2) + g(2, 1));
    [
        [k00, k01, k02, k03],
        [k01, k11, k12, k13],
        [k02, k12, k22, k23],
        [k03, k13, k23, k33],
    ]
}

/// The rotation `R` that attains `λ = max_R tr(R H)` (from [`lambda_max`], with `err` its
/// bound) and a bound on `‖R − R_exact‖_max` from this computation's rounding and λ's
/// error: infinite where it cannot be bounded (a double or near-double λ, non-finite input),
/// and the caller then takes the SVD. `R` is proper: where a reflection fits better, the
/// caller must take the SVD too. See the module docs for the bound.
#[inline(always)]
pub fn rotation_max<L: Lane, const D: usize>(h: &Mat<L, D>, lambda: L, err: L) -> (Mat<L, D>, L) {
    let eps = L::splat(f64::EPSILON);
    let zero = L::splat(0.0);
    let m = h.0.iter().flatten().fold(zero, |acc, &x| acc + x.abs());
    if D == 2 {
        // R = [[p, q], [−q, p]] / λ: the angle of (p, −q), each rounded by at most 2εm.
        let (p, q) = (h.0[0][0] + h.0[1][1], h.0[1][0] - h.0[0][1]);
        let (c, s) = (p / lambda, q / lambda);
        let mut r = Mat::<L, D>::identity();
        r.0[0][0] = c;
        r.0[0][1] = s;
        r.0[1][0] = -s;
        r.0[1][1] = c;
        let bound = L::splat(8.0) * eps * (m / lambda + L::splat(1.0));
        let ok = zero.lt(lambda) & bound.is_finite();
        return (r, L::select(ok, bound, L::splat(f64::INFINITY)));
    }
    let h3 = in_3d(h);
    let k = horn(&h3);
    // N = λI − K, whose adjugate is P′(λ) q qᵀ at the exact λ (q the unit eigenvector).
    let n: [[L; 4]; 4] = core::array::from_fn(|i| {
        core::array::from_fn(|j| if i == j { lambda - k[i][j] } else { -k[i][j] })
    });
    // The column of the largest diagonal entry P′ qⱼ², so that |qⱼ| ≥ 1/2 up to rounding.
    let cofactor = |i: usize, j: usize| cofactor(&n, i, j);
    let mut col = [
        cofactor(0, 0),
        cofactor(1, 0),
        cofactor(2, 0),
        cofactor(3, 0),
    ];
    let mut best = col[0];
    for j in 1..4 {
        let diag = cofactor(j, j);
        let take = best.lt(diag);
        for (i, c) in col.iter_mut().enumerate() {
            let v = if i == j { diag } else { cofactor(i, j) };
            *c = L::select(take, v, *c);
        }
        best = L::select(take, diag, best);
    }
    let norm = col.iter().fold(zero, |acc, &x| acc + x * x).sqrt();
    let [a, b, c, d] = col.map(|x| x / norm);
    let two = L::splat(2.0);
    let rot = [
        [
            a * a + b * b - c * c - d * d,
            two * (b * c - a * d),
            two * (b * d + a * c),
        ],
        [
            two * (b * c + a * d),
            a * a - b * b + c * c - d * d,
            two * (c * d - a * b),
        ],
        [
            two * (b * d - a * c),
            two * (c * d + a * b),
            a * a - b * b - c * c + d * d,
        ],
    ];
    let r = Mat(core::array::from_fn(|i| {
        core::array::from_fn(|j| rot[i][j])
    }));
    // The bound (module docs): P′(λ̂) and its distance from P′(λ₁) (λ within err, P″ at
    // most 12x² + 4‖H‖²_F between them, P′'s own rounding), the gap g below λ₁, the
    // perturbation δ of λ and of N's entries, the cofactors' rounding at entries ≤ B.
    let sq = |x: L| x * x;
    let frob2 = h3.0.iter().flatten().fold(zero, |acc, &x| acc + x * x);
    let c2 = L::splat(-2.0) * frob2;
    let c1 = L::splat(-8.0) * h3.determinant();
    let slope = (L::splat(4.0) * lambda * lambda + two * c2) * lambda + c1;
    let reach = lambda.abs() + err;
    let curvature = L::splat(12.0) * sq(reach) + L::splat(4.0) * frob2;
    let slope_rounding =
        L::splat(16.0) * eps * ((L::splat(4.0) * sq(reach) + two * c2.abs()) * reach + c1.abs());
    let p_low = slope - err * curvature - slope_rounding;
    let gap = p_low / (L::splat(16.0) * frob2);
    let big = m + reach;
    let delta = err + L::splat(10.0) * eps * big;
    let rounding = L::splat(24.0) * eps * big * big * big;
    let theta = L::splat(8.0) * delta / gap + L::splat(128.0) * eps * sq(big) * big / p_low;
    let bound = L::splat(4.0) * theta + L::splat(32.0) * eps;
    let small = L::splat(1.0 / 64.0);
    let ok = zero.lt(p_low)
        & delta.le(small * gap)
        & rounding.le(small * p_low)
        & bound.is_finite()
        & norm.is_finite()
        & zero.lt(norm);
    (r, L::select(ok, bound, L::splat(f64::INFINITY)))
}

/// The cofactor of entry `(i, j)` of `n`: the 3×3 determinant left without row `i` and
/// column `j`, signed.
#[inline(always)]
fn cofactor<L: Lane>(n: &[[L; 4]; 4], i: usize, j: usize) -> L {
    let rows: [usize; 3] = core::array::from_fn(|a| a + usize::from(a >= i));
    let cols: [usize; 3] = core::array::from_fn(|a| a + usize::from(a >= j));
    let e = |a: usize, b: usize| n[rows[a]][cols[b]];
    let det = e(0, 0) * (e(1, 1) * e(2, 2) - e(1, 2) * e(2, 1))
        - e(0, 1) * (e(1, 0) * e(2, 2) - e(1, 2) * e(2, 0))
        + e(0, 2) * (e(1, 0) * e(2, 1) - e(1, 1) * e(2, 0));
    if (i + j).is_multiple_of(2) {
        det
    } else {
        -det
    }
}
