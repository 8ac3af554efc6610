//! 3x3 SVD by one-sided (Hestenes) Jacobi on the columns of `A`.
//!
//! Rotations `V` orthogonalise the columns of `C = A V` (Hestenes 1958; Demmel & Veselić 1992
//! show this is accurate to ε‖A‖ in every singular value, unlike diagonalising `AᵀA` in
//! working precision, which loses √ε·‖A‖ on small singular values). The columns are then
//! ordered by length with determinant-preserving swaps, and `U` is completed to an exact
//! rotation: `u₀ = c₀/|c₀|`, `u₁` from `c₁` by Gram–Schmidt (twice), `u₂ = u₀ × u₁`, so that
//! rank-deficient inputs still give an orthogonal `U`. `sᵢ = uᵢ·cᵢ`, which makes the last one
//! carry the sign of `det A`. See `derivations/svd3.md`.

use super::{jacobi_rotation, prescale, unscaled, Svd};
use crate::lane::{Lane, Mask};
use crate::mat::{Mat, Vector};

/// Upper bound on Jacobi sweeps; convergence is quadratic and takes 3–6 in practice.
const MAX_SWEEPS: usize = 12;

type V3<T> = Vector<T, 3>;

/// SVD of a 3x3 matrix with `det U = det V = +1`, `s₀ ≥ s₁ ≥ |s₂|`, `sign s₂ = sign det A`.
#[inline(always)]
pub fn svd3_rotations<T: Lane>(a: &Mat<T, 3>) -> Svd<T, 3> {
    let (b, scale, finite) = prescale(a);
    unscaled(svd3_prescaled(&b), scale, finite)
}

/// [`svd3_rotations`] of a matrix from [`prescale`] (finite, largest entry in [2, 4) or 0),
/// in its scale.
#[inline(always)]
pub(crate) fn svd3_prescaled<T: Lane>(b: &Mat<T, 3>) -> Svd<T, 3> {
    let mut c = [b.col(0), b.col(1), b.col(2)];
    let mut v = [V3::unit(0), V3::unit(1), V3::unit(2)];
    let tol2 = T::epsilon() * T::epsilon();

    for _ in 0..MAX_SWEEPS {
        // Written out pair by pair (not a loop over pairs) so that the columns stay in
        // registers in the lane-parallel build.
        let done = rotate(&mut c, &mut v, 0, 1, tol2)
            & rotate(&mut c, &mut v, 0, 2, tol2)
            & rotate(&mut c, &mut v, 1, 2, tol2);
        if done.all() {
            break;
        }
    }

    // Sort columns by length, descending; a swap negates one column to keep det V = +1.
    // Squared lengths order them alike; they underflow only for columns below √(min normal)
    // of the largest entry, whose order cannot matter to ε.
    let mut n = [
        c[0].norm_squared(),
        c[1].norm_squared(),
        c[2].norm_squared(),
    ];
    for (i, j) in [(0, 1), (0, 2), (1, 2)] {
        let swap = n[i].lt(n[j]);
        (n[i], n[j]) = (T::select(swap, n[j], n[i]), T::select(swap, n[i], n[j]));
        (c[i], c[j]) = (V3::select(swap, c[j], c[i]), V3::select(swap, -c[i], c[j]));
        (v[i], v[j]) = (V3::select(swap, v[j], v[i]), V3::select(swap, -v[i], v[j]));
    }

    let (u0, ok0) = normalize(c[0]);
    let u0 = V3::select(ok0, u0, V3::unit(0));
    // A column too small to have a direction (subnormal) got an arbitrary unit vector; turn it
    // so that its singular value is not negative (s₀, s₁ ≥ 0 in both conventions).
    let u0 = u0 * u0.dot(c[0]).sign_or_one();
    let u1 = complete_second(u0, c[1]);
    let u1 = u1 * u1.dot(c[1]).sign_or_one();
    let u2 = u0.cross(u1);
    let s0 = u0.dot(c[0]);
    // Clamp rounding-level disorder so the values are sorted exactly.
    let s1 = u1.dot(c[1]).min(s0);
    let s2 = u2.dot(c[2]);
    let s2 = s2.sign_or_one() * s2.abs().min(s1);

    let u = Mat::from_cols([u0, u1, u2]);
    Svd {
        u,
        s: Vector([s0, s1, s2]),
        v: Mat::from_cols(v),
    }
}

/// One Jacobi rotation of columns `p`, `q` of `c` (and of `v`) that makes them orthogonal;
/// true where they already were, to working precision: `|γ| ≤ ε√(αβ)`, squared to save two
/// square roots per rotation.
#[inline(always)]
fn rotate<T: Lane>(c: &mut [V3<T>; 3], v: &mut [V3<T>; 3], p: usize, q: usize, tol2: T) -> T::Mask {
    let alpha = c[p].norm_squared();
    let beta = c[q].norm_squared();
    let gamma = c[p].dot(c[q]);
    let converged = (gamma * gamma).le(tol2 * alpha * beta);
    let (cs, sn) = jacobi_rotation(alpha, gamma, beta, converged);
    (c[p], c[q]) = (c[p] * cs + c[q] * sn, c[q] * cs - c[p] * sn);
    (v[p], v[q]) = (v[p] * cs + v[q] * sn, v[q] * cs - v[p] * sn);
    converged
}

/// `w/|w|`, and whether `w` was large enough (normal, not subnormal) to have a direction.
#[inline(always)]
fn normalize<T: Lane>(w: V3<T>) -> (V3<T>, T::Mask) {
    let m = w.max_abs();
    let ok = T::min_positive().le(m);
    // Scaled by a power of two first (exact, a multiplication): the largest component is
    // then in [2, 4), so the squares neither overflow nor underflow.
    let w = w * T::select(ok, m, T::splat(1.0)).pow2_scales().1;
    (w * (T::splat(1.0) / w.norm_squared().sqrt()), ok)
}

/// A unit vector orthogonal to the unit `u0`, in the direction of `c` where `c` has a
/// component orthogonal to `u0`, otherwise any.
#[inline(always)]
fn complete_second<T: Lane>(u0: V3<T>, c: V3<T>) -> V3<T> {
    let (w, ok) = normalize(c - u0 * u0.dot(c));
    // A second Gram–Schmidt pass restores orthogonality lost to cancellation ("twice is
    // enough") — unless it removes more than half of the unit `w`: then `c` lay along `u0` to
    // working precision (a rank-1 matrix with rounding-level columns left over), the
    // direction of `w` is rounding noise, and any vector orthogonal to `u0` is as good.
    let r = w - u0 * u0.dot(w);
    let kept = T::splat(0.25).le(r.norm_squared());
    let (w, ok2) = normalize(r);
    let good = ok & ok2 & kept;
    if good.all() {
        return w;
    }
    V3::select(good, w, any_orthogonal(u0))
}

/// A unit vector orthogonal to the unit `u`: the cross product with the axis `u` is least
/// aligned with.
#[inline(always)]
fn any_orthogonal<T: Lane>(u: V3<T>) -> V3<T> {
    let [x, y, z] = u.0;
    let zero = T::splat(0.0);
    let use_z = z.abs().lt(x.abs());
    let w = V3::select(use_z, Vector([-y, x, zero]), Vector([zero, -z, y]));
    normalize(w).0
}
