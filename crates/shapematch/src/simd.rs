//! Runtime choice of the instruction set for the lane-parallel kernels.
//!
//! One build for baseline x86-64 carries each batched kernel three times: compiled for the
//! baseline (SSE2) and, inside `#[target_feature]` functions, for AVX2 + FMA and for AVX-512
//! (F, VL, DQ). The best copy the CPU supports is used, unless `SHAPEMATCH_SIMD` names a lower
//! level (`baseline`, `avx2`) or [`force_simd_level`] says otherwise (the tests run all
//! three). Every copy computes the same IEEE operations in the same order — Rust never
//! contracts `a·b + c` into an FMA by itself, and where a kernel asks for one
//! (`f64::mul_add`) the baseline copy gets the C library's correctly rounded `fma` — so their
//! results are identical.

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

/// `avx2_or_baseline!(body::<T, D>(arg: Type, …) -> Ret where Bounds…)`, as the whole body of
/// a function with the same generics and arguments: calls `body` compiled for AVX2 + FMA when
/// [`simd_level`] allows it, the baseline build otherwise. For kernels with no AVX-512 gain
/// (an AVX-512 copy of the alignment groups measured slower: `benchmarks/README.md`); the
/// decompositions use `decomp::batch`'s `multiversion!`.
macro_rules! avx2_or_baseline {
    ($body:ident::<$t:ident, $d:ident>($($arg:ident: $ty:ty),*) -> $ret:ty where $($bound:tt)*) => {{
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx2,fma")]
            fn avx2<$t: Real, const $d: usize>($($arg: $ty),*) -> $ret
            where
                $($bound)*
            {
                $body::<$t, $d>($($arg),*)
            }

            if $crate::simd::simd_level() >= $crate::simd::SimdLevel::Avx2 {
                // SAFETY: `simd_level` reports AVX2 only when the running CPU has AVX2 and FMA.
                #[allow(unsafe_code)]
                return unsafe { avx2::<$t, $d>($($arg),*) };
            }
        }
        $body::<$t, $d>($($arg),*)
    }};
}
pub(crate) use avx2_or_baseline;
