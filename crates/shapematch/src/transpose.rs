//! Transposition of full groups between items (row-major, one after the other) and
//! structure-of-arrays lanes, with AVX-512 gathers and scatters for the 512-bit kernels.
//!
//! The compiler's own vectorisation of the lane loops in `batch` indexes with 64-bit offsets
//! and so moves 8 values per gather or scatter instruction, with mask set-up around each;
//! here each instruction moves a whole register (16 f32 or 8 f64) with 32-bit offsets. Used
//! only at the AVX-512 level, on groups of [`crate::lane::Real::Wide512`] lanes.

use crate::lane::WideLane;
use core::any::TypeId;

/// Proof that the running kernel is a 512-bit one on a CPU with AVX-512, for lanes of `W`:
/// made only by [`group`].
#[derive(Clone, Copy)]
pub(crate) struct Avx512<W> {
    kind: Kind,
    lanes: core::marker::PhantomData<W>,
}

#[derive(Clone, Copy)]
enum Kind {
    F32,
    F64,
}

/// The AVX-512 transposition where `W` is a 512-bit kernel's lane type (two registers of f32
/// or f64) and the AVX-512 level is in use; `None` otherwise. All but the level is decided at
/// compile time.
#[inline(always)]
pub(crate) fn group<W: WideLane>() -> Option<Avx512<W>> {
    #[cfg(target_arch = "x86_64")]
    {
        use crate::simd::{simd_level, SimdLevel};
        let t = TypeId::of::<W::Scalar>();
        let kind = if t == TypeId::of::<f32>() && W::LANES == 32 {
            Kind::F32
        } else if t == TypeId::of::<f64>() && W::LANES == 16 {
            Kind::F64
        } else {
            return None;
        };
        if simd_level() == SimdLevel::Avx512 {
            return Some(Avx512 {
                kind,
                lanes: core::marker::PhantomData,
            });
        }
    }
    None
}

impl<W: WideLane> Avx512<W> {
    /// Lane `l` of `dst` ← `items[l·k + e]`, for a full group of items of `k` values.
    #[inline(always)]
    pub(crate) fn gather(self, items: &[W::Scalar], k: usize, e: usize, dst: &mut W) {
        assert!(e < k && items.len() >= W::LANES * k);
        let dst = dst.lanes_mut();
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `self` exists only where the scalar is f32 (f64) with 32 (16) lanes and the
        // CPU has AVX-512 F; the offsets `l·k + e`, `l < LANES`, stay below `LANES·k`, within
        // `items`, and `dst` holds `LANES` values.
        #[allow(unsafe_code)]
        unsafe {
            let src = items.as_ptr();
            match self.kind {
                Kind::F32 => {
                    avx512::gather_f32(src.cast::<f32>().add(e), k, dst.as_mut_ptr().cast())
                }
                Kind::F64 => {
                    avx512::gather_f64(src.cast::<f64>().add(e), k, dst.as_mut_ptr().cast())
                }
            }
        }
    }

    /// `items[l·k + e]` ← lane `l` of `src`, for a full group of items of `k` values.
    #[inline(always)]
    pub(crate) fn scatter(self, src: &W, items: &mut [W::Scalar], k: usize, e: usize) {
        assert!(e < k && items.len() >= W::LANES * k);
        let src = src.lanes();
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as in `gather`, with the roles of the two buffers exchanged.
        #[allow(unsafe_code)]
        unsafe {
            let dst = items.as_mut_ptr();
            match self.kind {
                Kind::F32 => avx512::scatter_f32(src.as_ptr().cast(), dst.cast::<f32>().add(e), k),
                Kind::F64 => avx512::scatter_f64(src.as_ptr().cast(), dst.cast::<f64>().add(e), k),
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx512 {
    use core::arch::x86_64::*;

    /// Offsets `0, k, 2k, …` of 16 lanes.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn offsets16(k: usize) -> __m512i {
        let k = k as i32;
        _mm512_mullo_epi32(
            _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
            _mm512_set1_epi32(k),
        )
    }

    /// Offsets `0, k, 2k, …` of 8 lanes.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn offsets8(k: usize) -> __m256i {
        let k = k as i32;
        _mm256_mullo_epi32(
            _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
            _mm256_set1_epi32(k),
        )
    }

    /// `dst[l] = src[l·k]` for the 32 lanes.
    #[target_feature(enable = "avx512f")]
    #[inline]
    pub(super) unsafe fn gather_f32(src: *const f32, k: usize, dst: *mut f32) {
        let idx = offsets16(k);
        for h in [0, 16] {
            let v = _mm512_i32gather_ps::<4>(idx, src.add(h * k));
            _mm512_storeu_ps(dst.add(h), v);
        }
    }

    /// `dst[l] = src[l·k]` for the 16 lanes.
    #[target_feature(enable = "avx512f")]
    #[inline]
    pub(super) unsafe fn gather_f64(src: *const f64, k: usize, dst: *mut f64) {
        let idx = offsets8(k);
        for h in [0, 8] {
            let v = _mm512_i32gather_pd::<8>(idx, src.add(h * k));
            _mm512_storeu_pd(dst.add(h), v);
        }
    }

    /// `dst[l·k] = src[l]` for the 32 lanes.
    #[target_feature(enable = "avx512f")]
    #[inline]
    pub(super) unsafe fn scatter_f32(src: *const f32, dst: *mut f32, k: usize) {
        let idx = offsets16(k);
        for h in [0, 16] {
            _mm512_i32scatter_ps::<4>(dst.add(h * k), idx, _mm512_loadu_ps(src.add(h)));
        }
    }

    /// `dst[l·k] = src[l]` for the 16 lanes.
    #[target_feature(enable = "avx512f")]
    #[inline]
    pub(super) unsafe fn scatter_f64(src: *const f64, dst: *mut f64, k: usize) {
        let idx = offsets8(k);
        for h in [0, 8] {
            _mm512_i32scatter_pd::<8>(dst.add(h * k), idx, _mm512_loadu_pd(src.add(h)));
        }
    }
}
