//! Operator overloads: `+`, `-`, `*` (matrix, vector, scalar), indexing.

use super::{Mat, Vector};
use crate::lane::Lane;
use core::ops::{Add, Div, Index, IndexMut, Mul, Neg, Sub};

impl<T: Lane, const N: usize> Add for Vector<T, N> {
    type Output = Self;
    #[inline(always)]
    fn add(mut self, o: Self) -> Self {
        for i in 0..N {
            self.0[i] += o.0[i];
        }
        self
    }
}

impl<T: Lane, const N: usize> Sub for Vector<T, N> {
    type Output = Self;
    #[inline(always)]
    fn sub(mut self, o: Self) -> Self {
        for i in 0..N {
            self.0[i] -= o.0[i];
        }
        self
    }
}

impl<T: Lane, const N: usize> Neg for Vector<T, N> {
    type Output = Self;
    #[inline(always)]
    fn neg(mut self) -> Self {
        for i in 0..N {
            self.0[i] = -self.0[i];
        }
        self
    }
}

impl<T: Lane, const N: usize> Mul<T> for Vector<T, N> {
    type Output = Self;
    #[inline(always)]
    fn mul(mut self, k: T) -> Self {
        for i in 0..N {
            self.0[i] *= k;
        }
        self
    }
}

impl<T: Lane, const N: usize> Div<T> for Vector<T, N> {
    type Output = Self;
    #[inline(always)]
    fn div(mut self, k: T) -> Self {
        for i in 0..N {
            self.0[i] = self.0[i] / k;
        }
        self
    }
}

impl<T, const N: usize> Index<usize> for Vector<T, N> {
    type Output = T;
    #[inline(always)]
    fn index(&self, i: usize) -> &T {
        &self.0[i]
    }
}

impl<T, const N: usize> IndexMut<usize> for Vector<T, N> {
    #[inline(always)]
    fn index_mut(&mut self, i: usize) -> &mut T {
        &mut self.0[i]
    }
}

impl<T: Lane, const N: usize> Add for Mat<T, N> {
    type Output = Self;
    #[inline(always)]
    fn add(mut self, o: Self) -> Self {
        for i in 0..N {
            self.0[i] = (Vector(self.0[i]) + Vector(o.0[i])).0;
        }
        self
    }
}

impl<T: Lane, const N: usize> Sub for Mat<T, N> {
    type Output = Self;
    #[inline(always)]
    fn sub(mut self, o: Self) -> Self {
        for i in 0..N {
            self.0[i] = (Vector(self.0[i]) - Vector(o.0[i])).0;
        }
        self
    }
}

impl<T: Lane, const N: usize> Neg for Mat<T, N> {
    type Output = Self;
    #[inline(always)]
    fn neg(mut self) -> Self {
        for i in 0..N {
            self.0[i] = (-Vector(self.0[i])).0;
        }
        self
    }
}

impl<T: Lane, const N: usize> Mul<T> for Mat<T, N> {
    type Output = Self;
    #[inline(always)]
    fn mul(mut self, k: T) -> Self {
        for i in 0..N {
            self.0[i] = (Vector(self.0[i]) * k).0;
        }
        self
    }
}

impl<T: Lane, const N: usize> Div<T> for Mat<T, N> {
    type Output = Self;
    #[inline(always)]
    fn div(mut self, k: T) -> Self {
        for i in 0..N {
            self.0[i] = (Vector(self.0[i]) / k).0;
        }
        self
    }
}

impl<T: Lane, const N: usize> Mul<Vector<T, N>> for Mat<T, N> {
    type Output = Vector<T, N>;
    #[inline(always)]
    fn mul(self, v: Vector<T, N>) -> Vector<T, N> {
        let mut out = Vector::zero();
        for i in 0..N {
            out.0[i] = Vector(self.0[i]).dot(v);
        }
        out
    }
}

impl<T: Lane, const N: usize> Mul for Mat<T, N> {
    type Output = Self;
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        let mut out = Self::zero();
        for i in 0..N {
            for j in 0..N {
                let mut s = self.0[i][0] * o.0[0][j];
                for k in 1..N {
                    s += self.0[i][k] * o.0[k][j];
                }
                out.0[i][j] = s;
            }
        }
        out
    }
}

impl<T, const N: usize> Index<(usize, usize)> for Mat<T, N> {
    type Output = T;
    #[inline(always)]
    fn index(&self, (i, j): (usize, usize)) -> &T {
        &self.0[i][j]
    }
}

impl<T, const N: usize> IndexMut<(usize, usize)> for Mat<T, N> {
    #[inline(always)]
    fn index_mut(&mut self, (i, j): (usize, usize)) -> &mut T {
        &mut self.0[i][j]
    }
}
