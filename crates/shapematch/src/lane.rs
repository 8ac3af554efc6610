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
    /// Lane-wise minimum; NaN in `self` is not propagated reliably, callers handle NaN first.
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
    /// The value as an `f64` (exact).
    fn to_f64(self) -> f64;
}

macro_rules! impl_scalar_lane {
    ($t:ty) => {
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
            #[inline(always)]
            fn min(self, other: Self) -> Self {
                <$t>::min(self, other)
            }
            #[inline(always)]
            fn max(self, other: Self) -> Self {
                <$t>::max(self, other)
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
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
        }
    };
}

impl_scalar_lane!(f32);
impl_scalar_lane!(f64);
