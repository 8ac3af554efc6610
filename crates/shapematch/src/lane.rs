//! The lane abstraction every decomposition is written against.
//!
//! A [`Lane`] is one floating-point value (`f32`, `f64`) or, in the batched kernels, several
//! values processed in lock-step. The decompositions use only the operations below and make
//! every data-dependent choice through [`Lane::select`], so the scalar reference and a SIMD
//! instantiation run the same algorithm and cannot drift apart.

use core::fmt::Debug;
use core::ops::{Add, AddAssign, BitAnd, BitOr, Div, Mul, MulAssign, Neg, Not, Sub, SubAssign};

/// A per-lane boolean: `bool` for scalars.
pub trait Mask: Copy + BitAnd<Output = Self> + BitOr<Output = Self> + Not<Output = Self> {
    /// True when every lane is set.
    fn all(self) -> bool;
    /// True when any lane is set.
    fn any(self) -> bool;
}

impl Mask for bool {
    #[inline(always)]
    fn all(self) -> bool {
        self
    }
    #[inline(always)]
    fn any(self) -> bool {
        self
    }
}

/// Arithmetic on one or several floating-point values at once.
pub trait Lane:
    Copy
    + Send
    + Sync
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
{
    /// The per-lane comparison result.
    type Mask: Mask;

    /// Every lane equal to `x` (rounded to the lane's precision).
    fn splat(x: f64) -> Self;
    /// Machine epsilon of the lane's precision (2⁻²³ for f32, 2⁻⁵² for f64).
    fn epsilon() -> Self;
    /// Smallest positive normal number.
    fn min_positive() -> Self;
    /// A quiet NaN.
    fn nan() -> Self;

    /// Square root (NaN for negative lanes).
    fn sqrt(self) -> Self;
    /// Absolute value.
    fn abs(self) -> Self;
    /// Lane-wise minimum; NaN handling is unspecified, callers remove NaN first.
    fn min(self, other: Self) -> Self;
    /// Lane-wise maximum; see [`Lane::min`] about NaN.
    fn max(self, other: Self) -> Self;
    /// `self < other` per lane.
    fn lt(self, other: Self) -> Self::Mask;
    /// `self <= other` per lane.
    fn le(self, other: Self) -> Self::Mask;
    /// True for lanes that are neither infinite nor NaN.
    fn is_finite(self) -> Self::Mask;
    /// `if mask { a } else { b }` per lane.
    fn select(mask: Self::Mask, a: Self, b: Self) -> Self;
    /// `(2ᵉ, 2¹⁻ᵉ)` for lanes holding a positive normal number `x = f·2ᵉ`, `f ∈ [1, 2)`: two
    /// exact powers of two (both normal), from the exponent bits alone.
    fn pow2_scales(self) -> (Self, Self);

    /// +1 where `self >= 0` (including +0 and -0), -1 elsewhere.
    #[inline(always)]
    fn sign_or_one(self) -> Self {
        Self::select(
            self.lt(Self::splat(0.0)),
            Self::splat(-1.0),
            Self::splat(1.0),
        )
    }
}

/// A scalar floating-point type: the lane types whose mask is a plain `bool`.
pub trait Real: Lane<Mask = bool> + PartialOrd + Debug + Default + 'static {
    /// The lane-parallel type of the baseline and AVX2 kernels: two 256-bit registers' worth
    /// (16 f32, 8 f64), whose independent dependency chains hide the latency of the square
    /// roots and divisions.
    type Wide: WideLane<Scalar = Self>;
    /// The lane-parallel type of the AVX-512 kernels: two 512-bit registers' worth.
    type Wide512: WideLane<Scalar = Self>;
    /// The unsigned integer of the same width, for all-ones/all-zeros lane masks.
    type Bits: MaskBits;
    /// The bit pattern.
    fn to_bits(self) -> Self::Bits;
    /// The value with this bit pattern.
    fn from_bits(b: Self::Bits) -> Self;
    /// The value as an `f64` (exact).
    fn to_f64(self) -> f64;
}

/// A lane type holding several scalars, with access to each lane.
pub trait WideLane: Lane {
    /// The scalar in each lane.
    type Scalar: Real;
    /// Number of lanes.
    const LANES: usize;
    /// Lane `l` set to `f(l)`.
    fn from_fn(f: impl FnMut(usize) -> Self::Scalar) -> Self;
    /// The value in lane `l`.
    fn lane(&self, l: usize) -> Self::Scalar;
    /// Set lane `l` to `x`.
    fn set_lane(&mut self, l: usize, x: Self::Scalar);
    /// The lanes, in order, to write.
    fn lanes_mut(&mut self) -> &mut [Self::Scalar];
}

/// An unsigned integer used as a lane mask: all ones (true) or all zeros (false), so that a
/// select is three bit operations, as in SIMD registers.
pub trait MaskBits:
    Copy
    + Send
    + Sync
    + Debug
    + PartialEq
    + BitAnd<Output = Self>
    + BitOr<Output = Self>
    + Not<Output = Self>
{
    /// All bits set.
    const ALL: Self;
    /// No bit set.
    const NONE: Self;
}

impl MaskBits for u32 {
    const ALL: u32 = u32::MAX;
    const NONE: u32 = 0;
}

impl MaskBits for u64 {
    const ALL: u64 = u64::MAX;
    const NONE: u64 = 0;
}

// The lane-wise operations below are in-place loops over a fixed-size array, the form the
// compiler both unrolls and vectorises. (`array::from_fn` and `array::map` are compiled out of
// line at 16 lanes, without the `target_feature` of the kernel that calls them.)

/// `r[i] = f(i)` for every lane of `r`, returning `r`.
macro_rules! lanewise {
    ($r:expr, |$i:ident| $e:expr) => {{
        let mut r = $r;
        for $i in 0..r.len() {
            r[$i] = $e;
        }
        r
    }};
}

/// `L` scalars processed in lock-step. Every operation is a plain loop over the lanes, which
/// the compiler turns into SIMD instructions; the point is that the batched kernels run the
/// very code of the scalar reference, instantiated with this type.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(64))]
pub struct Wide<T, const L: usize>(pub [T; L]);

/// The per-lane mask of [`Wide`]: each lane all ones (true) or all zeros (false).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WideMask<B, const L: usize>(pub [B; L]);

impl<B: MaskBits, const L: usize> Mask for WideMask<B, L> {
    #[inline(always)]
    fn all(self) -> bool {
        self.0.iter().all(|&b| b == B::ALL)
    }
    #[inline(always)]
    fn any(self) -> bool {
        self.0.contains(&B::ALL)
    }
}

impl<B: MaskBits, const L: usize> BitAnd for WideMask<B, L> {
    type Output = Self;
    #[inline(always)]
    fn bitand(self, o: Self) -> Self {
        WideMask(lanewise!(self.0, |i| self.0[i] & o.0[i]))
    }
}

impl<B: MaskBits, const L: usize> BitOr for WideMask<B, L> {
    type Output = Self;
    #[inline(always)]
    fn bitor(self, o: Self) -> Self {
        WideMask(lanewise!(self.0, |i| self.0[i] | o.0[i]))
    }
}

impl<B: MaskBits, const L: usize> Not for WideMask<B, L> {
    type Output = Self;
    #[inline(always)]
    fn not(self) -> Self {
        WideMask(lanewise!(self.0, |i| !self.0[i]))
    }
}

#[inline(always)]
fn mask_of<B: MaskBits>(b: bool) -> B {
    if b {
        B::ALL
    } else {
        B::NONE
    }
}

macro_rules! wide_binop {
    ($tr:ident, $f:ident, $tra:ident, $fa:ident, $op:tt) => {
        impl<T: Real, const L: usize> $tr for Wide<T, L> {
            type Output = Self;
            #[inline(always)]
            fn $f(self, o: Self) -> Self {
                Wide(lanewise!(self.0, |i| self.0[i] $op o.0[i]))
            }
        }
        impl<T: Real, const L: usize> $tra for Wide<T, L> {
            #[inline(always)]
            fn $fa(&mut self, o: Self) {
                *self = *self $op o;
            }
        }
    };
}
wide_binop!(Add, add, AddAssign, add_assign, +);
wide_binop!(Sub, sub, SubAssign, sub_assign, -);
wide_binop!(Mul, mul, MulAssign, mul_assign, *);

impl<T: Real, const L: usize> Div for Wide<T, L> {
    type Output = Self;
    #[inline(always)]
    fn div(self, o: Self) -> Self {
        Wide(lanewise!(self.0, |i| self.0[i] / o.0[i]))
    }
}

impl<T: Real, const L: usize> Neg for Wide<T, L> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        Wide(lanewise!(self.0, |i| -self.0[i]))
    }
}

impl<T: Real, const L: usize> Lane for Wide<T, L> {
    type Mask = WideMask<T::Bits, L>;
    #[inline(always)]
    fn splat(x: f64) -> Self {
        Wide([T::splat(x); L])
    }
    #[inline(always)]
    fn epsilon() -> Self {
        Wide([T::epsilon(); L])
    }
    #[inline(always)]
    fn min_positive() -> Self {
        Wide([T::min_positive(); L])
    }
    #[inline(always)]
    fn nan() -> Self {
        Wide([T::nan(); L])
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        Wide(lanewise!(self.0, |i| self.0[i].sqrt()))
    }
    #[inline(always)]
    fn abs(self) -> Self {
        Wide(lanewise!(self.0, |i| self.0[i].abs()))
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        Wide(lanewise!(self.0, |i| self.0[i].min(o.0[i])))
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        Wide(lanewise!(self.0, |i| self.0[i].max(o.0[i])))
    }
    #[inline(always)]
    fn pow2_scales(self) -> (Self, Self) {
        let p = Wide(lanewise!(self.0, |i| self.0[i].pow2_scales().0));
        let q = Wide(lanewise!(self.0, |i| self.0[i].pow2_scales().1));
        (p, q)
    }
    #[inline(always)]
    fn lt(self, o: Self) -> Self::Mask {
        WideMask(lanewise!([T::Bits::NONE; L], |i| mask_of(
            self.0[i].lt(o.0[i])
        )))
    }
    #[inline(always)]
    fn le(self, o: Self) -> Self::Mask {
        WideMask(lanewise!([T::Bits::NONE; L], |i| mask_of(
            self.0[i].le(o.0[i])
        )))
    }
    #[inline(always)]
    fn is_finite(self) -> Self::Mask {
        WideMask(lanewise!([T::Bits::NONE; L], |i| mask_of(
            self.0[i].is_finite()
        )))
    }
    #[inline(always)]
    fn select(m: Self::Mask, a: Self, b: Self) -> Self {
        // Bitwise blend, branch-free like a SIMD register select.
        Wide(lanewise!(a.0, |i| {
            T::from_bits((a.0[i].to_bits() & m.0[i]) | (b.0[i].to_bits() & !m.0[i]))
        }))
    }
}

impl<T: Real, const L: usize> WideLane for Wide<T, L> {
    type Scalar = T;
    const LANES: usize = L;
    #[inline(always)]
    fn from_fn(f: impl FnMut(usize) -> T) -> Self {
        let mut f = f;
        Wide(lanewise!([T::default(); L], |i| f(i)))
    }
    #[inline(always)]
    fn lane(&self, l: usize) -> T {
        self.0[l]
    }
    #[inline(always)]
    fn set_lane(&mut self, l: usize, x: T) {
        self.0[l] = x;
    }
    #[inline(always)]
    fn lanes_mut(&mut self) -> &mut [T] {
        &mut self.0
    }
}

macro_rules! impl_scalar_lane {
    ($t:ty, $bits:ty, $exp_mask:literal, $lanes:literal, $lanes512:literal) => {
        impl Lane for $t {
            type Mask = bool;
            #[inline(always)]
            fn splat(x: f64) -> Self {
                x as $t
            }
            #[inline(always)]
            fn epsilon() -> Self {
                <$t>::EPSILON
            }
            #[inline(always)]
            fn min_positive() -> Self {
                <$t>::MIN_POSITIVE
            }
            #[inline(always)]
            fn nan() -> Self {
                <$t>::NAN
            }
            #[inline(always)]
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            #[inline(always)]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            // Comparisons rather than `f32::min`: they map to single SIMD instructions, and the
            // decompositions never let a NaN reach a min or max.
            #[inline(always)]
            fn min(self, other: Self) -> Self {
                if self < other {
                    self
                } else {
                    other
                }
            }
            #[inline(always)]
            fn max(self, other: Self) -> Self {
                if self > other {
                    self
                } else {
                    other
                }
            }
            #[inline(always)]
            fn pow2_scales(self) -> (Self, Self) {
                // Biased exponents: `b` for 2ᵉ, and `2·bias + 1 − b` for 2¹⁻ᵉ, in [1, max]
                // for every normal x.
                let bits = self.to_bits() & $exp_mask;
                (<$t>::from_bits(bits), <$t>::from_bits($exp_mask - bits))
            }
            #[inline(always)]
            fn lt(self, other: Self) -> bool {
                self < other
            }
            #[inline(always)]
            fn le(self, other: Self) -> bool {
                self <= other
            }
            #[inline(always)]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            #[inline(always)]
            fn select(mask: bool, a: Self, b: Self) -> Self {
                if mask {
                    a
                } else {
                    b
                }
            }
        }

        impl Real for $t {
            type Wide = Wide<$t, $lanes>;
            type Wide512 = Wide<$t, $lanes512>;
            type Bits = $bits;
            #[inline(always)]
            fn to_bits(self) -> $bits {
                <$t>::to_bits(self)
            }
            #[inline(always)]
            fn from_bits(b: $bits) -> Self {
                <$t>::from_bits(b)
            }
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
        }
    };
}

impl_scalar_lane!(f32, u32, 0x7f80_0000, 16, 32);
impl_scalar_lane!(f64, u64, 0x7ff0_0000_0000_0000, 8, 16);
