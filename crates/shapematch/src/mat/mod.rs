//! Small square matrices and vectors: the seed's 2x2 algebra, for 2 and 3 dimensions.
//!
//! [`Mat<T, N>`] is an `N`×`N` matrix stored row by row (the layout of a C-ordered NumPy
//! `(N, N)` array) and [`Vector<T, N>`] a column vector. `T` is any [`Lane`], so the same
//! types serve the scalar reference (`f32`, `f64`) and the lane-parallel kernels. The aliases
//! [`Mat2`], [`Mat3`] (f32) and [`DMat2`], [`DMat3`] (f64) name the concrete types.
//!
//! Fallible operations come in explicit forms: [`Mat::try_inverse`] returns `None` for an
//! exactly singular matrix and [`Mat::inverse_or_zero`] the zero matrix; there is no form
//! that silently returns infinities.

mod ops;

use crate::lane::{Lane, Real};

/// A column vector of `N` lanes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Vector<T, const N: usize>(pub [T; N]);

/// An `N`×`N` matrix; `m.0[i][j]` is row `i`, column `j`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mat<T, const N: usize>(pub [[T; N]; N]);

/// 2-vector of f32.
pub type Vec2 = Vector<f32, 2>;
/// 3-vector of f32.
pub type Vec3 = Vector<f32, 3>;
/// 2-vector of f64.
pub type DVec2 = Vector<f64, 2>;
/// 3-vector of f64.
pub type DVec3 = Vector<f64, 3>;
/// 2x2 matrix of f32.
pub type Mat2 = Mat<f32, 2>;
/// 3x3 matrix of f32.
pub type Mat3 = Mat<f32, 3>;
/// 2x2 matrix of f64.
pub type DMat2 = Mat<f64, 2>;
/// 3x3 matrix of f64.
pub type DMat3 = Mat<f64, 3>;

impl<T: Lane, const N: usize> Vector<T, N> {
    /// The zero vector.
    #[inline(always)]
    pub fn zero() -> Self {
        Vector([T::splat(0.0); N])
    }

    /// The `i`-th unit vector.
    #[inline(always)]
    pub fn unit(i: usize) -> Self {
        let mut v = Self::zero();
        v.0[i] = T::splat(1.0);
        v
    }

    /// Inner product `selfᵀ other`.
    #[inline(always)]
    pub fn dot(self, other: Self) -> T {
        let mut s = self.0[0] * other.0[0];
        for i in 1..N {
            s += self.0[i] * other.0[i];
        }
        s
    }

    /// Squared Euclidean length.
    #[inline(always)]
    pub fn norm_squared(self) -> T {
        self.dot(self)
    }

    /// Euclidean length, without overflow or underflow in the squares.
    #[inline(always)]
    pub fn norm(self) -> T {
        let m = self.max_abs();
        let safe = T::select(T::splat(0.0).lt(m), m, T::splat(1.0));
        (self / safe).norm_squared().sqrt() * safe
    }

    /// Largest absolute component.
    #[inline(always)]
    pub fn max_abs(self) -> T {
        let mut m = self.0[0].abs();
        for i in 1..N {
            m = m.max(self.0[i].abs());
        }
        m
    }

    /// Outer product `self otherᵀ` (the seed's `OuterProduct`).
    #[inline(always)]
    pub fn outer(self, other: Self) -> Mat<T, N> {
        let mut m = Mat::zero();
        for i in 0..N {
            for j in 0..N {
                m.0[i][j] = self.0[i] * other.0[j];
            }
        }
        m
    }

    /// `if mask { a } else { b }` per lane, component by component.
    #[inline(always)]
    pub fn select(mask: T::Mask, a: Self, b: Self) -> Self {
        let mut out = b;
        for i in 0..N {
            out.0[i] = T::select(mask, a.0[i], b.0[i]);
        }
        out
    }
}

impl<T: Lane> Vector<T, 3> {
    /// Cross product `self × other`.
    #[inline(always)]
    pub fn cross(self, o: Self) -> Self {
        let [a, b, c] = self.0;
        let [x, y, z] = o.0;
        Vector([b * z - c * y, c * x - a * z, a * y - b * x])
    }
}

impl<T: Lane, const N: usize> Mat<T, N> {
    /// The zero matrix.
    #[inline(always)]
    pub fn zero() -> Self {
        Mat([[T::splat(0.0); N]; N])
    }

    /// The identity matrix.
    #[inline(always)]
    pub fn identity() -> Self {
        Self::from_diagonal(Vector([T::splat(1.0); N]))
    }

    /// The matrix with `d` on its diagonal and zeros elsewhere.
    #[inline(always)]
    pub fn from_diagonal(d: Vector<T, N>) -> Self {
        let mut m = Self::zero();
        for i in 0..N {
            m.0[i][i] = d.0[i];
        }
        m
    }

    /// The matrix with the given rows.
    #[inline(always)]
    pub fn from_rows(rows: [[T; N]; N]) -> Self {
        Mat(rows)
    }

    /// The matrix with the given columns.
    #[inline(always)]
    pub fn from_cols(cols: [Vector<T, N>; N]) -> Self {
        let mut m = Self::zero();
        for j in 0..N {
            for i in 0..N {
                m.0[i][j] = cols[j].0[i];
            }
        }
        m
    }

    /// Column `j`.
    #[inline(always)]
    pub fn col(&self, j: usize) -> Vector<T, N> {
        let mut v = Vector::zero();
        for i in 0..N {
            v.0[i] = self.0[i][j];
        }
        v
    }

    /// Row `i`.
    #[inline(always)]
    pub fn row(&self, i: usize) -> Vector<T, N> {
        Vector(self.0[i])
    }

    /// The diagonal.
    #[inline(always)]
    pub fn diagonal(&self) -> Vector<T, N> {
        let mut v = Vector::zero();
        for i in 0..N {
            v.0[i] = self.0[i][i];
        }
        v
    }

    /// `Aᵀ`.
    #[inline(always)]
    pub fn transpose(&self) -> Self {
        let mut m = *self;
        for i in 0..N {
            for j in 0..N {
                m.0[i][j] = self.0[j][i];
            }
        }
        m
    }

    /// Sum of the diagonal.
    #[inline(always)]
    pub fn trace(&self) -> T {
        let mut s = self.0[0][0];
        for i in 1..N {
            s += self.0[i][i];
        }
        s
    }

    /// Largest absolute entry (0 for the zero matrix).
    #[inline(always)]
    pub fn max_abs(&self) -> T {
        let mut m = self.row(0).max_abs();
        for i in 1..N {
            m = m.max(self.row(i).max_abs());
        }
        m
    }

    /// Frobenius norm `sqrt(Σ aᵢⱼ²)`, computed without overflow or underflow in the squares.
    #[inline(always)]
    pub fn frobenius_norm(&self) -> T {
        let m = self.max_abs();
        let safe = T::select(T::splat(0.0).lt(m), m, T::splat(1.0));
        let mut s = T::splat(0.0);
        for i in 0..N {
            s += (self.row(i) / safe).norm_squared();
        }
        s.sqrt() * safe
    }

    /// True (per lane) when every entry is finite.
    #[inline(always)]
    pub fn is_finite(&self) -> T::Mask {
        // x·0 is 0 for finite x and NaN otherwise; NaN survives the sum.
        let mut s = T::splat(0.0);
        for i in 0..N {
            for j in 0..N {
                s += self.0[i][j] * T::splat(0.0);
            }
        }
        s.le(T::splat(0.0))
    }

    /// `if mask { a } else { b }` per lane, entry by entry.
    #[inline(always)]
    pub fn select(mask: T::Mask, a: Self, b: Self) -> Self {
        let mut out = b;
        for i in 0..N {
            out.0[i] = Vector::select(mask, Vector(a.0[i]), Vector(b.0[i])).0;
        }
        out
    }

    /// `(A + Aᵀ)/2`.
    #[inline(always)]
    pub fn symmetric_part(&self) -> Self {
        (*self + self.transpose()) * T::splat(0.5)
    }
}

impl<T: Lane> Mat<T, 2> {
    /// Determinant `a₀₀a₁₁ − a₀₁a₁₀`.
    #[inline(always)]
    pub fn determinant(&self) -> T {
        let [[a, b], [c, d]] = self.0;
        a * d - b * c
    }

    /// Adjugate (transposed cofactor matrix): `A·adj(A) = det(A)·I`.
    #[inline(always)]
    pub fn adjugate(&self) -> Self {
        let [[a, b], [c, d]] = self.0;
        Mat([[d, -b], [-c, a]])
    }
}

impl<T: Lane> Mat<T, 3> {
    /// Determinant by cofactor expansion along the first row.
    #[inline(always)]
    pub fn determinant(&self) -> T {
        let adj = self.adjugate();
        self.0[0][0] * adj.0[0][0] + self.0[0][1] * adj.0[1][0] + self.0[0][2] * adj.0[2][0]
    }

    /// Adjugate (transposed cofactor matrix): `A·adj(A) = det(A)·I`.
    #[inline(always)]
    pub fn adjugate(&self) -> Self {
        let c0 = self.col(0);
        let c1 = self.col(1);
        let c2 = self.col(2);
        // The rows of adj(A) are the cross products of pairs of columns.
        Mat([c1.cross(c2).0, c2.cross(c0).0, c0.cross(c1).0])
    }
}

macro_rules! impl_inverse {
    ($n:literal) => {
        impl<T: Real> Mat<T, $n> {
            /// `A⁻¹`, or `None` when `A` is exactly singular.
            ///
            /// Singular means: the determinant of `A / max|aᵢⱼ|` is exactly zero. Scaling
            /// first keeps the determinant from underflowing for tiny but well-conditioned
            /// matrices (`1e-30·I` in f32 is invertible) and from overflowing for huge ones.
            /// A matrix with a NaN or infinite entry gives `Some` of an all-NaN matrix, as
            /// every operation on such input does.
            pub fn try_inverse(&self) -> Option<Self> {
                let m = self.max_abs();
                if !self.is_finite() {
                    return Some(Mat([[T::nan(); $n]; $n]));
                }
                if m == T::splat(0.0) {
                    return None;
                }
                let b = *self / m;
                let d = b.determinant();
                if d == T::splat(0.0) {
                    return None;
                }
                // inv(A) = inv(B)/m for B = A/m; dividing entry by entry cannot overflow 1/det.
                let mut out = b.adjugate();
                for row in out.0.iter_mut() {
                    for x in row.iter_mut() {
                        // `+ 0` turns the adjugate's −0 entries into +0, as NumPy prints them.
                        *x = *x / d / m + T::splat(0.0);
                    }
                }
                Some(out)
            }

            /// `A⁻¹`, or the zero matrix when `A` is exactly singular (see
            /// [`Mat::try_inverse`]).
            pub fn inverse_or_zero(&self) -> Self {
                self.try_inverse().unwrap_or_else(Self::zero)
            }
        }
    };
}
impl_inverse!(2);
impl_inverse!(3);
