//! Transposition of full groups between items (row-major, one after the other) and
//! structure-of-arrays lanes, with AVX-512 gathers for the 512-bit kernels.
//!
//! The compiler's own vectorisation of the lane loops in `decomp::batch` indexes with 64-bit offsets
//! and so moves 8 values per gather or scatter instruction, with mask set-up around each;
//! here each gather moves a whole register (16 f32 or 8 f64) with 32-bit offsets, and stores
//! are whole registers. Used
//! only at the AVX-512 level, on groups of [`crate::lane::Real::Wide512`] lanes.

use crate::lane::WideLane;
use crate::simd::{Isa, SimdLevel};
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
/// or f64) and the kernel is compiled for AVX-512 (`S`); `None` otherwise, decided at compile
/// time. (A kernel runs at `S` only where `simd::dispatch` found the CPU to have it.)
#[inline(always)]
pub(crate) fn group<S: Isa, W: WideLane>() -> Option<Avx512<W>> {
    #[cfg(target_arch = "x86_64")]
    {
        let t = TypeId::of::<W::Scalar>();
        let kind = if t == TypeId::of::<f32>() && W::LANES == 32 {
            Kind::F32
        } else if t == TypeId::of::<f64>() && W::LANES == 16 {
            Kind::F64
        } else {
            return None;
        };
        if S::LEVEL == SimdLevel::Avx512 {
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

    /// `items[l·K + k]` ← lane `l` of `entries[k]`, for a full group of items of `K =
    /// entries.len()` values (2, 3, 4 or 9). The entries are copied side by side on the stack
    /// and gathered back in the items' order, so that the stores are whole registers: one
    /// scatter instruction costs as much as its 16 or 8 single stores.
    #[inline(always)]
    pub(crate) fn store(self, entries: &[&W], items: &mut [W::Scalar]) {
        let k = entries.len();
        let items = &mut items[..W::LANES * k];
        let mut block = [W::splat(0.0); 9];
        for (b, e) in block.iter_mut().zip(entries) {
            *b = **e;
        }
        let table = match k {
            2 => &OFFSETS[0],
            3 => &OFFSETS[1],
            4 => &OFFSETS[2],
            9 => &OFFSETS[3],
            _ => panic!("no transposition table for items of {k} values"),
        };
        let table = &table[usize::from(matches!(self.kind, Kind::F64))];
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `self` exists only where the scalar is f32 (f64) with 32 (16) lanes and the
        // CPU has AVX-512 F; `W` is `LANES` scalars without padding (see `Wide`), so `block`
        // holds `9·LANES` contiguous scalars, and the table's offsets for `k` are below
        // `k·LANES`; the stores cover exactly `items`.
        #[allow(unsafe_code)]
        unsafe {
            let src = block.as_ptr();
            let dst = items.as_mut_ptr();
            match self.kind {
                Kind::F32 => avx512::store_f32(src.cast(), table, dst.cast(), k),
                Kind::F64 => avx512::store_f64(src.cast(), table, dst.cast(), k),
            }
        }
    }
}

/// For items of 2, 3, 4 and 9 values, f32 (32 lanes) and f64 (16 lanes): offset `p` is where
/// value `p` of the group's items, `p = l·K + k`, lies in the lanes block, `k·LANES + l`.
static OFFSETS: [[[i32; 288]; 2]; 4] = [
    [offsets(2, 32), offsets(2, 16)],
    [offsets(3, 32), offsets(3, 16)],
    [offsets(4, 32), offsets(4, 16)],
    [offsets(9, 32), offsets(9, 16)],
];

const fn offsets(k: usize, lanes: usize) -> [i32; 288] {
    let mut t = [0; 288];
    let mut p = 0;
    while p < k * lanes {
        t[p] = ((p % k) * lanes + p / k) as i32;
        p += 1;
    }
    t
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

    /// `dst[p] = src[table[p]]` for the `32·k` values of a group of f32 items.
    #[target_feature(enable = "avx512f")]
    #[inline]
    pub(super) unsafe fn store_f32(src: *const f32, table: &[i32; 288], dst: *mut f32, k: usize) {
        for p in (0..32 * k).step_by(16) {
            let idx = _mm512_loadu_si512(table.as_ptr().add(p).cast());
            _mm512_storeu_ps(dst.add(p), _mm512_i32gather_ps::<4>(idx, src));
        }
    }

    /// `dst[p] = src[table[p]]` for the `16·k` values of a group of f64 items.
    #[target_feature(enable = "avx512f")]
    #[inline]
    pub(super) unsafe fn store_f64(src: *const f64, table: &[i32; 288], dst: *mut f64, k: usize) {
        for p in (0..16 * k).step_by(8) {
            let idx = _mm256_loadu_si256(table.as_ptr().add(p).cast());
            _mm512_storeu_pd(dst.add(p), _mm512_i32gather_pd::<8>(idx, src));
        }
    }
}
