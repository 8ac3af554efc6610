//! Small-matrix decompositions: SVD, symmetric eigendecomposition, polar decomposition.
//!
//! Every function here is generic over a [`Lane`] and is the specification the batched
//! kernels are tested against. Contracts (A is `N`×`N`, `N` ∈ {2, 3}):
//!
//! * [`Decompose::svd`]: `A = U diag(s) Vᵀ`, `s₀ ≥ s₁ (≥ s₂) ≥ 0`, `U`, `V` orthogonal
//!   (NumPy's convention).
//! * [`Decompose::svd_rotations`]: the same factorisation with `det U = det V = +1`, `|s|`
//!   descending and only the last singular value possibly negative (it carries `sign det A`):
//!   the form simulation code needs (Irving et al. 2004, McAdams et al. 2011).
//! * [`Decompose::eigh`]: `A = V diag(λ) Vᵀ` for the symmetric matrix whose lower triangle is
//!   that of `A` (NumPy's `UPLO='L'`), `λ` ascending, `V` orthogonal.
//! * [`Decompose::polar`]: right polar form `A = R S`, `R` a proper rotation, `S` symmetric,
//!   positive semi-definite whenever `det A ≥ 0`.
//!
//! Values policy: an input with a NaN or infinite entry gives all-NaN outputs; nothing
//! panics and every loop is bounded. Inputs are first scaled, exactly, by the power of two
//! that brings their largest entry into [2, 4), so entries anywhere in the floating-point
//! range neither overflow nor underflow inside.
//! Error bounds (ε the lane's machine epsilon, relative to ‖A‖_F) are listed in
//! docs/reference/guarantees.md and proved by the tests: reconstruction ≤ 100ε,
//! orthogonality ≤ 100ε.

pub mod batch;
mod eigh;
mod svd2;
mod svd3;

use crate::lane::{Lane, Mask};
use crate::mat::{Mat, Vector};

pub use eigh::eigh;
use svd2::svd2_prescaled;
pub use svd2::svd2_rotations;
use svd3::svd3_prescaled;
pub use svd3::svd3_rotations;

/// Singular value decomposition `A = U diag(s) Vᵀ` (note: `v`, not `vᵀ`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Svd<T, const N: usize> {
    /// Left singular vectors, as columns.
    pub u: Mat<T, N>,
    /// Singular values.
    pub s: Vector<T, N>,
    /// Right singular vectors, as columns.
    pub v: Mat<T, N>,
}

/// Symmetric eigendecomposition `A = V diag(λ) Vᵀ`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Eigh<T, const N: usize> {
    /// Eigenvalues, ascending.
    pub values: Vector<T, N>,
    /// Orthonormal eigenvectors, as columns, in the order of `values`.
    pub vectors: Mat<T, N>,
}

/// Right polar decomposition `A = R S`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Polar<T, const N: usize> {
    /// The proper rotation `R` (`det R = +1`).
    pub rotation: Mat<T, N>,
    /// The symmetric stretch `S`.
    pub stretch: Mat<T, N>,
}

/// The decompositions of a small square matrix; implemented for `Mat<T, 2>` and `Mat<T, 3>`.
pub trait Decompose<T: Lane, const N: usize>: Sized {
    /// SVD in NumPy's convention (see the module docs).
    fn svd(&self) -> Svd<T, N>;
    /// SVD with proper rotations and the sign on the smallest singular value.
    fn svd_rotations(&self) -> Svd<T, N>;
    /// Symmetric eigendecomposition of the lower triangle, eigenvalues ascending.
    fn eigh(&self) -> Eigh<T, N>;
    /// Determinant.
    fn det(&self) -> T;

    /// Right polar decomposition `A = R S` with `R` a proper rotation.
    fn polar(&self) -> Polar<T, N>;
}

macro_rules! impl_decompose {
    ($n:literal, $svd_rot:path, $prescaled:path) => {
        impl<T: Lane> Decompose<T, $n> for Mat<T, $n> {
            #[inline(always)]
            fn svd(&self) -> Svd<T, $n> {
                standard_from_rotations($svd_rot(self))
            }
            #[inline(always)]
            fn svd_rotations(&self) -> Svd<T, $n> {
                $svd_rot(self)
            }
            #[inline(always)]
            fn eigh(&self) -> Eigh<T, $n> {
                eigh(self)
            }
            #[inline(always)]
            fn det(&self) -> T {
                // Each row prescaled on its own (exact), the factors taken back out one by
                // one: no product overflows where the determinant does not (`[[1e300, 2e300],
                // [2e300, 4e300]]` gives 0, not inf − inf), and graded rows lose nothing
                // (`diag(1e200, 1e-200)` gives 1). NaN for a non-finite matrix, as the
                // other decompositions give.
                let mut b = *self;
                let mut finite = T::splat(0.0).le(T::splat(0.0));
                let mut unscales = [None; $n];
                for i in 0..$n {
                    let mut row = Mat::<T, $n>::zero();
                    row.0[0] = self.0[i];
                    let (scaled, unscale, ok) = prescale(&row);
                    b.0[i] = scaled.0[0];
                    unscales[i] = Some(unscale);
                    finite = finite & ok;
                }
                let mut d = b.determinant();
                for unscale in unscales.into_iter().flatten() {
                    d = unscale.apply(d);
                }
                T::select(finite, d, T::nan())
            }
            #[inline(always)]
            fn polar(&self) -> Polar<T, $n> {
                // S from the prescaled matrix, so that forming and symmetrising V Σ Vᵀ cannot
                // overflow where S itself does not.
                let (b, unscale, finite) = prescale(self);
                let Svd { u, s, v } = $prescaled(&b);
                let mut stretch = (v * Mat::from_diagonal(s) * v.transpose()).symmetric_part();
                for row in stretch.0.iter_mut() {
                    for x in row.iter_mut() {
                        *x = unscale.apply(*x);
                    }
                }
                Polar {
                    rotation: nan_unless(finite, u * v.transpose()),
                    stretch: nan_unless(finite, stretch),
                }
            }
        }
    };
}
impl_decompose!(2, svd2_rotations, svd2_prescaled);
impl_decompose!(3, svd3_rotations, svd3_prescaled);

/// NumPy's convention from the rotation one: a negative last singular value moves its sign
/// into the last column of `U`.
#[inline(always)]
fn standard_from_rotations<T: Lane, const N: usize>(mut svd: Svd<T, N>) -> Svd<T, N> {
    let k = N - 1;
    let sign = svd.s.0[k].sign_or_one();
    svd.s.0[k] *= sign;
    for i in 0..N {
        svd.u.0[i][k] *= sign;
    }
    svd
}

/// `A·2¹⁻ᵉ` with `2ᵉ ≤ max|aᵢⱼ| < 2ᵉ⁺¹`, so that the largest entry is in [2, 4), the
/// [`Unscale`] that undoes it, and whether `A` is finite. Powers of two make both steps exact
/// and cost multiplications only. A zero or non-finite matrix gets scale 1; a non-finite one
/// is replaced by the identity so iterations stay well-behaved (its outputs are overwritten
/// with NaN by [`nan_unless`]).
#[inline(always)]
pub(crate) fn prescale<T: Lane, const N: usize>(a: &Mat<T, N>) -> (Mat<T, N>, Unscale<T>, T::Mask) {
    let finite = a.is_finite();
    let m = a.max_abs();
    let one = T::splat(1.0);
    let mut m = T::select(finite & T::splat(0.0).lt(m), m, one);
    let mut a = *a;
    // A subnormal largest entry has no normal power of two 2¹⁻ᵉ: lift the matrix by 2⁶⁴
    // first (exact) and take that back out when unscaling.
    let mut lift = one;
    let subnormal = m.lt(T::min_positive());
    if subnormal.any() {
        let up = T::splat(18_446_744_073_709_551_616.0);
        a = Mat::select(subnormal, a * up, a);
        m = T::select(subnormal, m * up, m);
        lift = T::select(subnormal, one / up, one);
    }
    let (pow2, q) = m.pow2_scales();
    let b = Mat::select(finite, a * q, Mat::identity());
    (b, Unscale { pow2, lift }, finite)
}

/// The SVD of `A` from that of its prescaled `B` ([`prescale`]): singular values unscaled,
/// NaN everywhere where `A` is not finite.
#[inline(always)]
pub(crate) fn unscaled<T: Lane, const N: usize>(
    svd: Svd<T, N>,
    scale: Unscale<T>,
    finite: T::Mask,
) -> Svd<T, N> {
    let mut s = svd.s;
    for x in s.0.iter_mut() {
        *x = scale.apply(*x);
    }
    Svd {
        u: nan_unless(finite, svd.u),
        s: nan_unless_vec(finite, s),
        v: nan_unless(finite, svd.v),
    }
}

/// Multiplication by the `2ᵉ⁻¹` of [`prescale`], in steps that round only where the result
/// itself is out of range.
#[derive(Clone, Copy)]
pub(crate) struct Unscale<T> {
    pow2: T,
    lift: T,
}

impl<T: Lane> Unscale<T> {
    /// `x·2ᵉ⁻¹`: halved first (exact), so that `x·2ᵉ` cannot overflow on the way.
    #[inline(always)]
    pub(crate) fn apply(self, x: T) -> T {
        x * T::splat(0.5) * self.pow2 * self.lift
    }
}

/// `x` where `keep`, NaN elsewhere.
#[inline(always)]
pub(crate) fn nan_unless<T: Lane, const N: usize>(keep: T::Mask, x: Mat<T, N>) -> Mat<T, N> {
    Mat::select(keep, x, Mat([[T::nan(); N]; N]))
}

/// `x` where `keep`, NaN elsewhere.
#[inline(always)]
pub(crate) fn nan_unless_vec<T: Lane, const N: usize>(
    keep: T::Mask,
    x: Vector<T, N>,
) -> Vector<T, N> {
    Vector::select(keep, x, Vector([T::nan(); N]))
}

/// `sqrt(x² + y²)` without overflow or underflow in the squares.
#[inline(always)]
pub(crate) fn hypot<T: Lane>(x: T, y: T) -> T {
    let m = x.abs().max(y.abs());
    let safe = T::select(T::splat(0.0).lt(m), m, T::splat(1.0));
    let (a, b) = (x / safe, y / safe);
    (a * a + b * b).sqrt() * safe
}

/// The tangent `t` of the Jacobi angle that diagonalises the symmetric `[[p, q], [q, r]]`:
/// with `c = 1/√(1+t²)`, `s = t·c` and `J = [[c, −s], [s, c]]`, `Jᵀ [[p, q], [q, r]] J =
/// diag(p + t·q, r − t·q)`. The smaller root, `|t| ≤ 1` (Golub & Van Loan §8.5.2), written
/// without a division by `q` so that `q = 0` gives `t = 0`.
///
/// Callers pass prescaled entries (at most a few units), so the squares cannot overflow; they
/// underflow only for entries below √(min normal), far under ε of the matrix, where any
/// rotation is as good as the exact one (it stays orthogonal because `c`, `s` come from `t`).
#[inline(always)]
pub(crate) fn jacobi_tangent<T: Lane>(p: T, q: T, r: T) -> T {
    let d = r - p;
    let two_q = q + q;
    let denom = d.abs() + (d * d + two_q * two_q).sqrt();
    T::select(
        T::splat(0.0).lt(denom),
        -(two_q * d.sign_or_one()) / denom,
        T::splat(0.0),
    )
}

/// `(c, s)` of the rotation of [`jacobi_tangent`] (the identity where `skip`), with three
/// square roots and divisions where `t` and then `c = 1/√(1 + t²)` take four: with
/// `h = √((r − p)² + 4q²)` and `den = |r − p| + h` (the tangent's denominator),
/// `1 + t² = 2h/den`, so `c = den·k` and `s = t·c = −2q·sign(r − p)·k` for
/// `k = 1/√(2h·den)`. Square roots and divisions are the slowest instructions of the sweep.
///
/// That identity needs `h` to full precision, which fails when the squares under its root
/// are subnormal; below `√(min normal)/ε` the rotation comes from `t` as in [`cos_sin`], so
/// `c² + s² = 1` to rounding either way. The branch is taken only when some lane needs it,
/// and each lane then selects its own formula, so every lane matches the scalar reference.
#[inline(always)]
pub(crate) fn jacobi_rotation<T: Lane>(p: T, q: T, r: T, skip: T::Mask) -> (T, T) {
    let d = r - p;
    let two_q = q + q;
    let h = (d * d + two_q * two_q).sqrt();
    let den = d.abs() + h;
    // Lanes not rotated may compute 1/0 or 0/0 below; the selects discard them.
    let rotate = !skip & T::splat(0.0).lt(den);
    let minus_two_q = -(two_q * d.sign_or_one());
    let k = T::splat(1.0) / ((h + h) * den).sqrt();
    let (mut c, mut s) = (den * k, minus_two_q * k);
    let tiny = h.lt(T::min_positive().sqrt() / T::epsilon());
    if tiny.any() {
        let t = T::select(rotate, minus_two_q / den, T::splat(0.0));
        let (ct, st) = cos_sin(t);
        c = T::select(tiny, ct, c);
        s = T::select(tiny, st, s);
    }
    (
        T::select(rotate, c, T::splat(1.0)),
        T::select(rotate, s, T::splat(0.0)),
    )
}

/// `(c, s)` of the rotation with tangent `t`.
#[inline(always)]
pub(crate) fn cos_sin<T: Lane>(t: T) -> (T, T) {
    let c = T::splat(1.0) / (T::splat(1.0) + t * t).sqrt();
    (c, t * c)
}
