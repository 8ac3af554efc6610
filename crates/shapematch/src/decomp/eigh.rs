//! Symmetric eigendecomposition by cyclic two-sided Jacobi, for 2x2 and 3x3.
//!
//! Each rotation zeroes one off-diagonal pair (Jacobi 1846; Golub & Van Loan §8.5); the sweep
//! stops when every off-diagonal entry is below ε‖A‖_F, which bounds the residual by ε‖A‖_F.
//! For 2x2 one rotation is the closed form.

use super::{cos_sin, jacobi_tangent, nan_unless, nan_unless_vec, prescale, Eigh};
use crate::lane::{Lane, Mask};
use crate::mat::Mat;

const MAX_SWEEPS: usize = 12;

/// Eigendecomposition of the symmetric matrix with the lower triangle of `a`; eigenvalues
/// ascending, eigenvectors orthonormal columns.
#[inline(always)]
pub fn eigh<T: Lane, const N: usize>(a: &Mat<T, N>) -> Eigh<T, N> {
    let mut lower = *a;
    for i in 0..N {
        for j in i + 1..N {
            lower.0[i][j] = a.0[j][i];
        }
    }
    let (mut b, scale, finite) = prescale(&lower);
    let mut v = Mat::<T, N>::identity();
    let tol = T::epsilon() * b.frobenius_norm();
    let zero = T::splat(0.0);

    for _ in 0..MAX_SWEEPS {
        let mut done = zero.le(zero);
        for p in 0..N {
            for q in p + 1..N {
                let apq = b.0[p][q];
                let converged = apq.abs().le(tol);
                done = done & converged;
                let t = T::select(converged, zero, jacobi_tangent(b.0[p][p], apq, b.0[q][q]));
                let (c, s) = cos_sin(t);
                for k in 0..N {
                    if k != p && k != q {
                        let (akp, akq) = (b.0[k][p], b.0[k][q]);
                        let (np, nq) = (c * akp + s * akq, c * akq - s * akp);
                        (b.0[k][p], b.0[p][k]) = (np, np);
                        (b.0[k][q], b.0[q][k]) = (nq, nq);
                    }
                    let (vp, vq) = (v.0[k][p], v.0[k][q]);
                    (v.0[k][p], v.0[k][q]) = (c * vp + s * vq, c * vq - s * vp);
                }
                b.0[p][p] += t * apq;
                b.0[q][q] -= t * apq;
                let off = T::select(converged, apq, zero);
                (b.0[p][q], b.0[q][p]) = (off, off);
            }
        }
        if done.all() {
            break;
        }
    }

    // Sort ascending (a network of compare-swaps, valid for N ≤ 3).
    let mut values = b.diagonal();
    for i in 0..N {
        for j in i + 1..N {
            let swap = values.0[j].lt(values.0[i]);
            (values.0[i], values.0[j]) = (
                T::select(swap, values.0[j], values.0[i]),
                T::select(swap, values.0[i], values.0[j]),
            );
            for k in 0..N {
                let (x, y) = (v.0[k][i], v.0[k][j]);
                (v.0[k][i], v.0[k][j]) = (T::select(swap, y, x), T::select(swap, x, y));
            }
        }
    }
    for x in &mut values.0 {
        *x = scale.apply(*x);
    }
    Eigh {
        values: nan_unless_vec(finite, values),
        vectors: nan_unless(finite, v),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mat::Vector;

    #[test]
    fn diagonal_input_is_sorted_and_exact() {
        let a = Mat([[3.0f64, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 2.0]]);
        let e = eigh(&a);
        assert_eq!(e.values, Vector([-1.0, 2.0, 3.0]));
        assert_eq!(e.vectors.col(0).0.map(f64::abs), [0.0, 1.0, 0.0]);
    }
}
