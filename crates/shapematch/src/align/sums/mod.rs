//! The sums over points behind alignment — centroids, cross-covariance, source variance and
//! residuals — in f64 whatever the input precision.
//!
//! Points are taken four at a time, one per lane: a block holds each coordinate of its four
//! points side by side (`x₀ x₁ x₂ x₃`, `y₀ …`), so every sum is lane-wise arithmetic on whole
//! blocks, and each lane keeps its own partial sums, which breaks the chain of dependent
//! additions. Where AVX2 is in use, full 3-D blocks go from the row-major input into lanes by
//! three whole-register loads and six shuffles (left to itself, the compiler mixed source and
//! target values in registers, spilled, and took about three times as long); elsewhere value
//! by value. Products are added by fused multiply-adds (one rounding each: FMA instructions
//! in the AVX2 copies, the C library's `fma` elsewhere, so every level rounds alike; half the
//! instructions of a multiply and an add). Loading is exact, so both give the same blocks,
//! and the lanes' partial sums are added up in a fixed order at the end: results do not
//! depend on the level or on the caller (one pair or a batch, any thread).

use super::weight;
use crate::lane::Real;
use crate::simd::{dispatch, Isa, Kernel, SimdLevel};

/// Points per block: one per lane.
pub(crate) const P: usize = 4;

/// A block's lanes as plain values.
pub(crate) type Block = [f64; P];

/// The weights of an item, block by block. Unit weights are a type of their own so that the
/// products with them fold away.
trait Weights: Copy {
    /// The weights of the full block of points `first .. first + P`.
    fn block(self, first: usize) -> Block;
    /// The weight of point `i`.
    fn at(self, i: usize) -> f64;
    /// The weights of run `j` of the block of points `first .. first + P`, one per value
    /// as [`coordinate_of`] lays them out.
    #[inline(always)]
    fn spread<const D: usize>(self, first: usize, j: usize) -> Block {
        core::array::from_fn(|k| self.at(first + (j * P + k) / D))
    }
}

#[derive(Clone, Copy)]
struct Unit;

impl Weights for Unit {
    #[inline(always)]
    fn block(self, _first: usize) -> Block {
        [1.0; P]
    }
    #[inline(always)]
    fn spread<const D: usize>(self, _first: usize, _j: usize) -> Block {
        [1.0; P]
    }
    #[inline(always)]
    fn at(self, _i: usize) -> f64 {
        1.0
    }
}

impl<T: Real> Weights for &[T] {
    #[inline(always)]
    fn block(self, first: usize) -> Block {
        let w = &self[first..][..P];
        core::array::from_fn(|k| w[k].to_f64())
    }
    #[inline(always)]
    fn at(self, i: usize) -> f64 {
        weight(Some(self), i)
    }
}

/// Four f64 lanes and the lane-wise IEEE operations the sums use. Two kinds: plain arrays,
/// and (x86-64) AVX registers, in the AVX2 copies of the passes only: the compiler, left to vectorise the
/// arrays, packs the coordinates of one point into a register rather than one coordinate of
/// four points, and shuffles or spills at every step (three times as slow). Both kinds do the
/// same operations in the same order, so they give the same sums. (The RMSD's gradient,
/// `grad::rmsd`, runs its point loop on the same blocks.)
pub(crate) trait BlockMath: Copy {
    fn splat(x: f64) -> Self;
    fn from_lanes(l: Block) -> Self;
    fn lanes(self) -> Block;
    fn add(self, o: Self) -> Self;
    fn sub(self, o: Self) -> Self;
    fn mul(self, o: Self) -> Self;
    /// `self · o + c`, rounded once (a fused multiply-add: one instruction where AVX2's FMA
    /// is in use, a correctly rounded library call elsewhere, so every level gives the same
    /// sums).
    fn mul_add(self, o: Self, c: Self) -> Self;
    /// The full block of the `P·D` row-major coordinates `c`.
    #[inline(always)]
    fn block<T: Real, const D: usize>(c: &[T]) -> [Self; D] {
        by_value(c)
    }
    /// The first `P` values of `c`, as they lie.
    #[inline(always)]
    fn run<T: Real>(c: &[T]) -> Self {
        let c = &c[..P];
        Self::from_lanes(core::array::from_fn(|k| c[k].to_f64()))
    }
    /// [`BlockMath::block`] the other way: the block's values rounded to `T` into the `P·D`
    /// row-major coordinates `out`.
    #[inline(always)]
    fn store<T: Real, const D: usize>(block: [Self; D], out: &mut [T]) {
        store_by_value(block, out);
    }
}

/// [`BlockMath::store`] value by value.
#[inline(always)]
fn store_by_value<Q: BlockMath, T: Real, const D: usize>(block: [Q; D], out: &mut [T]) {
    let out = &mut out[..P * D];
    for (a, q) in block.iter().enumerate() {
        for (k, v) in q.lanes().into_iter().enumerate() {
            out[k * D + a] = T::splat(v);
        }
    }
}

/// The full block of the `P·D` row-major coordinates `c`, value by value.
#[inline(always)]
fn by_value<Q: BlockMath, T: Real, const D: usize>(c: &[T]) -> [Q; D] {
    let c = &c[..P * D];
    core::array::from_fn(|a| Q::from_lanes(core::array::from_fn(|k| c[k * D + a].to_f64())))
}

impl BlockMath for Block {
    #[inline(always)]
    fn splat(x: f64) -> Self {
        [x; P]
    }
    #[inline(always)]
    fn from_lanes(l: Block) -> Self {
        l
    }
    #[inline(always)]
    fn lanes(self) -> Block {
        self
    }
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        core::array::from_fn(|k| self[k] + o[k])
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        core::array::from_fn(|k| self[k] - o[k])
    }
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        core::array::from_fn(|k| self[k] * o[k])
    }
    #[inline(always)]
    fn mul_add(self, o: Self, c: Self) -> Self {
        core::array::from_fn(|k| self[k].mul_add(o[k], c[k]))
    }
}

/// One pass over an item's blocks, written once over the block type `Q` and the weights `W`.
trait Pass<T: Real> {
    type Output;
    /// The pass; `#[inline(always)]` in every implementation (see [`Kernel::run`]).
    fn over<W: Weights, Q: BlockMath>(self, w: W) -> Self::Output;
}

/// A pass and its item's weights as a kernel: the blocks in AVX registers where the level has
/// AVX2 (its copy and AVX-512VL's, whose 32 registers hold the passes' constants and blocks
/// where AVX2's 16 do not: the residual pass keeps M, two centres and a block's six values),
/// plain arrays otherwise; unit weights as [`Unit`].
struct Sums<'w, T, P> {
    pass: P,
    w: Option<&'w [T]>,
}

impl<T: Real, P: Pass<T>> Kernel for Sums<'_, T, P> {
    type Output = P::Output;

    #[inline(always)]
    fn run<S: Isa>(self) -> P::Output {
        #[cfg(target_arch = "x86_64")]
        if S::LEVEL >= SimdLevel::Avx2 {
            return match self.w {
                None => self.pass.over::<Unit, avx::Avx>(Unit),
                Some(w) => self.pass.over::<&[T], avx::Avx>(w),
            };
        }
        match self.w {
            None => self.pass.over::<Unit, Block>(Unit),
            Some(w) => self.pass.over::<&[T], Block>(w),
        }
    }
}

/// `pass` with weights `w`, on the instruction set in use (whatever level the caller was
/// compiled for, so a single pair gets the fast sums too).
#[inline(always)]
fn sums<T: Real, P: Pass<T>>(pass: P, w: Option<&[T]>) -> P::Output {
    dispatch(Sums { pass, w })
}

/// Runs `$body` with `$s`, `$t` (the blocks of source and target, `[Q; D]`) and `$w` (the
/// lanes' weights) bound to each block in turn. Block past the end of a partial last block
/// repeat that block's first point with weight 0, so every sum must carry a factor `w` (a
/// real point rather than 0, so that its centred values are as small as the data's and their
/// products cannot overflow into `inf · 0`). A macro rather than
/// a function taking a closure, so the body is always compiled inline.
macro_rules! for_blocks {
    ($prefetch:expr, $t_:ty, $d:expr, $q:ty, $src:expr, $tgt:expr, $wts:expr, |$s:ident, $t:ident, $w:ident| $body:block) => {{
        let (src, tgt, wts) = ($src, $tgt, $wts);
        let n = src.len() / $d;
        let full = n / P;
        for b in 0..full {
            if $prefetch {
                prefetch_following(src, b * P * $d);
                prefetch_following(tgt, b * P * $d);
            }
            let $s = <$q>::block::<$t_, $d>(&src[b * P * $d..]);
            let $t = <$q>::block::<$t_, $d>(&tgt[b * P * $d..]);
            let $w = <$q>::from_lanes(wts.block(b * P));
            $body
        }
        if full * P < n {
            let first = full * P;
            let m = n - first;
            let part = |c: &[$t_]| -> [$q; $d] {
                core::array::from_fn(|a| {
                    <$q>::from_lanes(core::array::from_fn(|k| {
                        c[(first + if k < m { k } else { 0 }) * $d + a].to_f64()
                    }))
                })
            };
            let ($s, $t) = (part(src), part(tgt));
            let $w = <$q>::from_lanes(core::array::from_fn(|k| {
                if k < m {
                    wts.at(first + k)
                } else {
                    0.0
                }
            }));
            $body
        }
    }};
}

/// Hints the CPU to fetch `offset` values past the end of `c` into the L1 cache: where the
/// next item of a batch lies, at the place being summed in this one. Passes over a batch are
/// otherwise bound by the wait for each item's first touch; the hint is given in the
/// covariance pass, whose data are already in L1, so the next item arrives while it computes.
/// Only a hint: the address is never read, and outside the batch it costs nothing but a slot.
#[inline(always)]
fn prefetch_following<T>(c: &[T], offset: usize) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch reads nothing and cannot fault, whatever the address (SSE, which
    // every x86-64 CPU has).
    #[allow(unsafe_code)]
    unsafe {
        use core::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        _mm_prefetch::<_MM_HINT_T0>(c.as_ptr().wrapping_add(c.len() + offset).cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (c, offset);
}

/// `(l₀ + l₁) + (l₂ + l₃)`: the one order in which a quad's lanes are added up.
#[inline(always)]
fn sum<Q: BlockMath>(q: Q) -> f64 {
    let l = q.lanes();
    (l[0] + l[1]) + (l[2] + l[3])
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx {
    use super::{by_value, Block, BlockMath, P};
    use crate::lane::Real;
    use core::any::TypeId;
    use core::arch::x86_64::*;

    /// Four lanes in an AVX register. Made only in kernels run at a level with AVX2
    /// ([`super::Sums`], the moves, the RMSD's gradient), which `simd::dispatch` compiles
    /// with it and calls only on a CPU that has it: that is what makes the intrinsics below
    /// sound.
    #[derive(Clone, Copy)]
    pub(crate) struct Avx(__m256d);

    // SAFETY (every `unsafe` block below): an `Avx` exists only where the CPU has AVX2 (see
    // the type), and the pointers are to arrays of the lengths read or written.
    impl BlockMath for Avx {
        #[inline(always)]
        fn splat(x: f64) -> Self {
            Self::from_lanes([x; P])
        }
        // Plain moves between the register and the array (not intrinsics, which would not
        // be inlined into the callers of these trait methods).
        #[inline(always)]
        fn from_lanes(l: Block) -> Self {
            Avx(unsafe { core::mem::transmute::<Block, __m256d>(l) })
        }
        #[inline(always)]
        fn lanes(self) -> Block {
            unsafe { core::mem::transmute::<__m256d, Block>(self.0) }
        }
        #[inline(always)]
        fn add(self, o: Self) -> Self {
            Avx(unsafe { _mm256_add_pd(self.0, o.0) })
        }
        #[inline(always)]
        fn sub(self, o: Self) -> Self {
            Avx(unsafe { _mm256_sub_pd(self.0, o.0) })
        }
        #[inline(always)]
        fn mul(self, o: Self) -> Self {
            Avx(unsafe { _mm256_mul_pd(self.0, o.0) })
        }
        #[inline(always)]
        fn mul_add(self, o: Self, c: Self) -> Self {
            Avx(unsafe { _mm256_fmadd_pd(self.0, o.0, c.0) })
        }
        #[inline(always)]
        fn run<T: Real>(c: &[T]) -> Self {
            let (t, p) = (TypeId::of::<T>(), c[..P].as_ptr());
            if t == TypeId::of::<f64>() {
                Avx(unsafe { _mm256_loadu_pd(p.cast::<f64>()) })
            } else if t == TypeId::of::<f32>() {
                Avx(unsafe { _mm256_cvtps_pd(_mm_loadu_ps(p.cast::<f32>())) })
            } else {
                Self::from_lanes(core::array::from_fn(|k| c[k].to_f64()))
            }
        }
        /// 3-D blocks of f32 or f64 by whole-register loads and shuffles; others lane by lane.
        #[inline(always)]
        fn block<T: Real, const D: usize>(c: &[T]) -> [Self; D] {
            let (t, p) = (TypeId::of::<T>(), c[..P * D].as_ptr());
            let r = if D == 3 && t == TypeId::of::<f64>() {
                let p = p.cast::<f64>();
                unsafe {
                    [
                        _mm256_loadu_pd(p),
                        _mm256_loadu_pd(p.add(4)),
                        _mm256_loadu_pd(p.add(8)),
                    ]
                }
            } else if D == 3 && t == TypeId::of::<f32>() {
                let p = p.cast::<f32>();
                let f = |i| unsafe { _mm256_cvtps_pd(_mm_loadu_ps(p.add(i))) };
                [f(0), f(4), f(8)]
            } else {
                return by_value(c);
            };
            let l = unsafe { lanes(r) };
            core::array::from_fn(|a| Avx(l[a]))
        }
        /// 3-D blocks to f32 or f64 by shuffles and whole-register stores (rounding to f32
        /// as `as` does, to nearest); others lane by lane.
        #[inline(always)]
        fn store<T: Real, const D: usize>(block: [Self; D], out: &mut [T]) {
            let (t, p) = (TypeId::of::<T>(), out[..P * D].as_mut_ptr());
            if D != 3 || (t != TypeId::of::<f64>() && t != TypeId::of::<f32>()) {
                return super::store_by_value(block, out);
            }
            let r = unsafe { rows([block[0].0, block[1].0, block[2].0]) };
            if t == TypeId::of::<f64>() {
                let p = p.cast::<f64>();
                for (i, v) in r.into_iter().enumerate() {
                    unsafe { _mm256_storeu_pd(p.add(4 * i), v) };
                }
            } else {
                let p = p.cast::<f32>();
                for (i, v) in r.into_iter().enumerate() {
                    unsafe { _mm_storeu_ps(p.add(4 * i), _mm256_cvtpd_ps(v)) };
                }
            }
        }
    }

    /// From the lanes `x₀ x₁ x₂ x₃`, `y₀ …`, `z₀ …` back to `r0 = x₀ y₀ z₀ x₁`,
    /// `r1 = y₁ z₁ x₂ y₂`, `r2 = z₂ x₃ y₃ z₃` ([`lanes`] undone).
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn rows([x, y, z]: [__m256d; 3]) -> [__m256d; 3] {
        let a = _mm256_unpacklo_pd(x, y); // x₀ y₀ | x₂ y₂
        let b = _mm256_blend_pd(z, x, 0b1010); // z₀ x₁ | z₂ x₃
        let c = _mm256_unpackhi_pd(y, z); // y₁ z₁ | y₃ z₃
        [
            _mm256_permute2f128_pd(a, b, 0x20),
            _mm256_permute2f128_pd(c, a, 0x30),
            _mm256_permute2f128_pd(b, c, 0x31),
        ]
    }

    /// From `r0 = x₀ y₀ z₀ x₁`, `r1 = y₁ z₁ x₂ y₂`, `r2 = z₂ x₃ y₃ z₃` to the lanes
    /// `x₀ x₁ x₂ x₃`, `y₀ y₁ y₂ y₃`, `z₀ z₁ z₂ z₃`.
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn lanes([r0, r1, r2]: [__m256d; 3]) -> [__m256d; 3] {
        let a = _mm256_permute2f128_pd(r0, r1, 0x30); // x₀ y₀ | x₂ y₂
        let b = _mm256_permute2f128_pd(r0, r2, 0x21); // z₀ x₁ | z₂ x₃
        let c = _mm256_blend_pd(r1, r2, 0b1100); // y₁ z₁ | y₃ z₃
        [
            _mm256_blend_pd(a, b, 0b1010),
            _mm256_shuffle_pd(a, c, 0b0101),
            _mm256_blend_pd(b, c, 0b1010),
        ]
    }
}

mod frame;
mod moves;
mod point;

#[cfg(target_arch = "x86_64")]
pub(crate) use avx::Avx;
pub(crate) use frame::{frame_sums, Reference, FRAME_RUN};
pub(crate) use moves::move_points;
pub(in crate::align) use point::plain_residual;
pub(crate) use point::{centroids, covariance, residual, source_variance, Centre};
