//! Points moved by `x ↦ M x + t` on the sums' blocks: four points per f64 lane group, the
//! same loads (and their stores back), so that a batch's transform runs at the speed of a
//! copy rather than point by point.

use super::{Block, BlockMath, P};
use crate::lane::Real;
use crate::simd::{dispatch, Isa, Kernel, SimdLevel};

/// `out[i] = M src[i] + t` for every point, in f64 and rounded once: each coordinate
/// `((t_a + m_a0 x_0) + m_a1 x_1) + …`, multiplies and adds apart, on every level (so that
/// every level gives the same bits as this order point by point). Where the points are
/// float32 and `M` holds float32 values (as `Alignment::apply` passes it for float32), each
/// product is exact in f64 (48 significant bits, never out of range), so the AVX2 copy adds
/// it by one fused multiply-add and still gives those bits. `src` of `None` moves `out` in
/// place.
#[inline(always)]
pub(crate) fn move_points<T: Real, const D: usize>(
    src: Option<&[T]>,
    out: &mut [T],
    m: &[[f64; D]; D],
    t: &[f64; D],
) {
    dispatch(Moves { src, out, m, t });
}

struct Moves<'a, T, const D: usize> {
    src: Option<&'a [T]>,
    out: &'a mut [T],
    m: &'a [[f64; D]; D],
    t: &'a [f64; D],
}

impl<T: Real, const D: usize> Kernel for Moves<'_, T, D> {
    type Output = ();
    const WIDEST: SimdLevel = SimdLevel::Avx2;

    #[inline(always)]
    fn run<S: Isa>(self) {
        #[cfg(target_arch = "x86_64")]
        if S::LEVEL >= SimdLevel::Avx2 {
            type Avx = super::avx::Avx;
            let narrow = |x: &f64| f64::from(*x as f32) == *x;
            if size_of::<T>() == 4 && self.m.iter().flatten().all(narrow) {
                return moves::<T, D, Avx, true>(self.src, self.out, self.m, self.t);
            }
            return moves::<T, D, Avx, false>(self.src, self.out, self.m, self.t);
        }
        moves::<T, D, Block, false>(self.src, self.out, self.m, self.t);
    }
}

/// The move on blocks `Q`; `EXACT` where every product `m_ab x_b` is exact in f64, so that
/// one fused multiply-add rounds as the multiply and the add apart.
#[inline(always)]
fn moves<T: Real, const D: usize, Q: BlockMath, const EXACT: bool>(
    src: Option<&[T]>,
    out: &mut [T],
    m: &[[f64; D]; D],
    t: &[f64; D],
) {
    let n = out.len() / D;
    let full = n / P;
    let mq: [[Q; D]; D] = core::array::from_fn(|a| core::array::from_fn(|c| Q::splat(m[a][c])));
    let tq: [Q; D] = core::array::from_fn(|a| Q::splat(t[a]));
    for b in 0..full {
        let at = b * P * D;
        let x = Q::block::<T, D>(&src.unwrap_or(&*out)[at..]);
        let y: [Q; D] = core::array::from_fn(|a| {
            let mut acc = tq[a];
            for c in 0..D {
                acc = if EXACT {
                    mq[a][c].mul_add(x[c], acc)
                } else {
                    acc.add(mq[a][c].mul(x[c]))
                };
            }
            acc
        });
        Q::store::<T, D>(y, &mut out[at..]);
    }
    for i in full * P..n {
        let p = &src.unwrap_or(&*out)[i * D..][..D];
        let x: [f64; D] = core::array::from_fn(|c| p[c].to_f64());
        for a in 0..D {
            let mut y = t[a];
            for c in 0..D {
                y += m[a][c] * x[c];
            }
            out[i * D + a] = T::splat(y);
        }
    }
}
