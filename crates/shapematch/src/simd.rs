//! Runtime choice of the instruction set for the lane-parallel kernels, and the one way every
//! kernel is run at it (`dispatch`).
//!
//! A kernel is written once, generic over an `Isa` type (`Kernel::run`); one build for
//! baseline x86-64 carries it compiled for the baseline (SSE2) and, inside `#[target_feature]`
//! functions, for AVX2 + FMA and for AVX-512 (F, VL, DQ). `dispatch` runs the best copy the
//! CPU supports, capped by the kernel's own `Kernel::WIDEST`, by `SHAPEMATCH_SIMD` (`baseline`,
//! `avx2`) or by [`force_simd_level`] (the tests run every level). Every copy computes the same
//! IEEE operations in the same order — Rust never contracts `a·b + c` into an FMA by itself,
//! and where a kernel asks for one (`f64::mul_add`) the baseline copy gets the C library's
//! correctly rounded `fma` — so their results are identical.

use core::sync::atomic::{AtomicU8, Ordering};

/// An instruction-set level of the batched kernels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum SimdLevel {
    /// Baseline x86-64 (SSE2), or the portable code on other architectures.
    Baseline,
    /// AVX2 with FMA available to the compiler.
    Avx2,
    /// AVX-512 F, VL and DQ (with AVX2 and FMA).
    Avx512,
}

const AUTO: u8 = 0;
static FORCED: AtomicU8 = AtomicU8::new(AUTO);

/// The best level this CPU supports.
fn supported() -> SimdLevel {
    #[cfg(target_arch = "x86_64")]
    {
        let avx2 = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
        let avx512 = is_x86_feature_detected!("avx512f")
            && is_x86_feature_detected!("avx512vl")
            && is_x86_feature_detected!("avx512dq");
        if avx2 && avx512 {
            return SimdLevel::Avx512;
        }
        if avx2 {
            return SimdLevel::Avx2;
        }
    }
    SimdLevel::Baseline
}

/// The supported level, capped by `SHAPEMATCH_SIMD` (`baseline` or `avx2`) when set.
fn detected() -> SimdLevel {
    let cap = match std::env::var("SHAPEMATCH_SIMD") {
        Ok(v) if v.eq_ignore_ascii_case("baseline") => SimdLevel::Baseline,
        Ok(v) if v.eq_ignore_ascii_case("avx2") => SimdLevel::Avx2,
        _ => SimdLevel::Avx512,
    };
    supported().min(cap)
}

/// The level the batched kernels use now.
pub fn simd_level() -> SimdLevel {
    match FORCED.load(Ordering::Relaxed) {
        1 => SimdLevel::Baseline,
        2 => SimdLevel::Avx2,
        3 => SimdLevel::Avx512,
        _ => {
            static DETECTED: std::sync::OnceLock<SimdLevel> = std::sync::OnceLock::new();
            *DETECTED.get_or_init(detected)
        }
    }
}

/// Use `level` from now on (`None`: back to detection). A level the CPU lacks is lowered to
/// the best one it has.
pub fn force_simd_level(level: Option<SimdLevel>) {
    let code = match level.map(|l| l.min(supported())) {
        None => AUTO,
        Some(SimdLevel::Baseline) => 1,
        Some(SimdLevel::Avx2) => 2,
        Some(SimdLevel::Avx512) => 3,
    };
    FORCED.store(code, Ordering::Relaxed);
}

/// An instruction set a [`Kernel`] is compiled for, as a type, so that the kernel's body can
/// pick its lane types and code paths at compile time (`S::LEVEL` is a constant). Sealed, and
/// its types private to this module: a kernel runs at a level above the baseline only inside
/// [`dispatch`]'s copy for that level, which `dispatch` calls only on a CPU that has it (what
/// makes the intrinsics that kernels use at `S::LEVEL` sound).
pub(crate) trait Isa: sealed::Sealed {
    const LEVEL: SimdLevel;
}

mod sealed {
    pub trait Sealed {}
}

enum Baseline {}
enum Avx2 {}
enum Avx512 {}

impl sealed::Sealed for Baseline {}
impl sealed::Sealed for Avx2 {}
impl sealed::Sealed for Avx512 {}

impl Isa for Baseline {
    const LEVEL: SimdLevel = SimdLevel::Baseline;
}
impl Isa for Avx2 {
    const LEVEL: SimdLevel = SimdLevel::Avx2;
}
impl Isa for Avx512 {
    const LEVEL: SimdLevel = SimdLevel::Avx512;
}

/// A kernel written once over the instruction set: its arguments as fields, its whole body in
/// [`Kernel::run`]. [`dispatch`] runs it.
pub(crate) trait Kernel: Sized {
    type Output;
    /// The widest level the kernel is run at: [`dispatch`] caps the level in use there (the
    /// alignment groups stay at AVX2, whose copy measured faster than an AVX-512 one).
    const WIDEST: SimdLevel = SimdLevel::Avx512;
    /// The computation, compiled for `S`. Every implementation is `#[inline(always)]`, as is
    /// everything it calls on the hot path, so that the whole of it is compiled inside
    /// [`dispatch`]'s copy for the level, with that level's instructions (a function left out
    /// of line is compiled for the baseline).
    fn run<S: Isa>(self) -> Self::Output;
}

/// Runs `kernel` compiled for the level in use ([`simd_level`], capped at
/// [`Kernel::WIDEST`]): the one way every batched kernel picks its instruction set.
#[inline(always)]
pub(crate) fn dispatch<K: Kernel>(kernel: K) -> K::Output {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2,fma")]
        fn avx2<K: Kernel>(kernel: K) -> K::Output {
            kernel.run::<Avx2>()
        }

        #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
        fn avx512<K: Kernel>(kernel: K) -> K::Output {
            kernel.run::<Avx512>()
        }

        // SAFETY: `simd_level` reports a level only when the running CPU has its features.
        #[allow(unsafe_code)]
        match simd_level().min(K::WIDEST) {
            SimdLevel::Avx512 => return unsafe { avx512(kernel) },
            SimdLevel::Avx2 => return unsafe { avx2(kernel) },
            SimdLevel::Baseline => {}
        }
    }
    kernel.run::<Baseline>()
}
