//! Runtime choice of the instruction set for the lane-parallel kernels.
//!
//! One build for baseline x86-64 carries each batched kernel twice: compiled for the
//! baseline (SSE2) and, inside a `#[target_feature(enable = "avx2,fma")]` function, for AVX2.
//! The AVX2 copy is used when the CPU has it, unless `SHAPEMATCH_SIMD=baseline` is set or
//! [`force_simd_level`] says otherwise (the tests run both). Both copies compute the same
//! IEEE operations in the same order — Rust never contracts `a·b + c` into an FMA by itself —
//! so their results are identical.

use core::sync::atomic::{AtomicU8, Ordering};

/// An instruction-set level of the batched kernels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SimdLevel {
    /// Baseline x86-64 (SSE2), or the portable code on other architectures.
    Baseline,
    /// AVX2 with FMA available to the compiler.
    Avx2,
}

const AUTO: u8 = 0;
static FORCED: AtomicU8 = AtomicU8::new(AUTO);

fn detected() -> SimdLevel {
    #[cfg(target_arch = "x86_64")]
    {
        if std::env::var("SHAPEMATCH_SIMD").is_ok_and(|v| v.eq_ignore_ascii_case("baseline")) {
            return SimdLevel::Baseline;
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            return SimdLevel::Avx2;
        }
    }
    SimdLevel::Baseline
}

/// The level the batched kernels use now.
pub fn simd_level() -> SimdLevel {
    match FORCED.load(Ordering::Relaxed) {
        1 => SimdLevel::Baseline,
        2 => SimdLevel::Avx2,
        _ => {
            static DETECTED: std::sync::OnceLock<SimdLevel> = std::sync::OnceLock::new();
            *DETECTED.get_or_init(detected)
        }
    }
}

/// Use `level` from now on (`None`: back to detection). Asking for AVX2 on a CPU without it
/// keeps the baseline.
pub fn force_simd_level(level: Option<SimdLevel>) {
    let code = match level {
        None => AUTO,
        Some(SimdLevel::Baseline) => 1,
        Some(SimdLevel::Avx2) if detected() == SimdLevel::Avx2 => 2,
        Some(SimdLevel::Avx2) => 1,
    };
    FORCED.store(code, Ordering::Relaxed);
}
