//! Batched decompositions over flat, row-major buffers, spread over threads with rayon.
//!
//! A batch of `count` `N`×`N` matrices is a slice of `count·N·N` elements, item after item,
//! each row-major (a C-ordered NumPy `(count, N, N)` array). Outputs are caller-allocated, so
//! a batch costs exactly its inputs and outputs: no allocation per item, no scratch beyond
//! the per-thread job list. Small batches run on the calling thread.
//!
//! Within a job, items are taken `LANES` at a time ([`Real::Wide`]: 16 f32 or 8 f64, two AVX2
//! registers; [`Real::Wide512`]: twice that, two AVX-512 registers) into one
//! structure-of-arrays [`crate::lane::Wide`] matrix and decomposed by the same generic code as
//! the scalar reference, so every lane reproduces the scalar result.

use crate::decomp::Decompose;
use crate::error::Error;
use crate::lane::{Real, WideLane};
use crate::mat::{Mat, Vector};
use crate::simd::{dispatch, Isa, Kernel, SimdLevel};
use crate::threads::run_chunked;
use crate::transpose;
use core::sync::atomic::{AtomicUsize, Ordering};

#[inline(always)]
fn load<T: Real, const N: usize>(a: &[T]) -> Mat<T, N> {
    let mut m = Mat::zero();
    for i in 0..N {
        m.0[i].copy_from_slice(&a[i * N..(i + 1) * N]);
    }
    m
}

#[inline(always)]
fn store<T: Real, const N: usize>(out: &mut [T], m: &Mat<T, N>) {
    for i in 0..N {
        out[i * N..(i + 1) * N].copy_from_slice(&m.0[i]);
    }
}

/// `count ≤ LANES` row-major items as one lane-parallel matrix; missing lanes get the
/// identity, which every decomposition handles in the fewest iterations.
#[inline(always)]
fn load_wide<S: Isa, W: WideLane, const N: usize>(a: &[W::Scalar], count: usize) -> Mat<W, N> {
    let lanes = W::LANES;
    // Plain loops rather than `array::from_fn`, which is compiled out of line (without the
    // kernel's `target_feature`) at this size.
    let mut m = Mat::<W, N>::identity();
    if count == lanes {
        // A full group: with the slice cut to its exact length every index is provably in
        // bounds, so the loads compile without checks or branches.
        let a = &a[..lanes * N * N];
        if let Some(g) = transpose::group::<S, W>() {
            for i in 0..N {
                for j in 0..N {
                    g.gather(a, N * N, i * N + j, &mut m.0[i][j]);
                }
            }
            return m;
        }
        for l in 0..lanes {
            for i in 0..N {
                for j in 0..N {
                    m.0[i][j].set_lane(l, a[l * N * N + i * N + j]);
                }
            }
        }
        return m;
    }
    for (l, item) in a[..count * N * N].chunks_exact(N * N).enumerate() {
        for i in 0..N {
            for j in 0..N {
                m.0[i][j].set_lane(l, item[i * N + j]);
            }
        }
    }
    m
}

/// The first `count` lanes of `m`, item after item, row-major; `transpose` writes `mᵀ`.
///
/// A loop over the lanes that the compiler keeps rolled: fully unrolled, the stores of one
/// item's consecutive entries seed the vectoriser, which then pairs up entries of one item
/// instead of lanes and turns the decomposition before it into scalar code.
#[inline(always)]
fn store_wide<S: Isa, W: WideLane, const N: usize>(
    out: &mut [W::Scalar],
    m: &Mat<W, N>,
    count: usize,
    transpose: bool,
) {
    let count = count.min(W::LANES);
    if count == W::LANES {
        if let Some(g) = transpose::group::<S, W>() {
            let mut entries = [&m.0[0][0]; 9];
            for i in 0..N {
                for j in 0..N {
                    let e = if transpose { j * N + i } else { i * N + j };
                    entries[e] = &m.0[i][j];
                }
            }
            g.store(&entries[..N * N], out);
            return;
        }
    }
    let m = if transpose { m.transpose() } else { *m };
    for (l, item) in out[..count * N * N].chunks_exact_mut(N * N).enumerate() {
        for i in 0..N {
            for j in 0..N {
                item[i * N + j] = m.0[i][j].lane(l);
            }
        }
    }
}

/// The first `count` lanes of `v`, item after item (see [`store_wide`]).
#[inline(always)]
fn store_wide_vec<S: Isa, W: WideLane, const N: usize>(
    out: &mut [W::Scalar],
    v: &Vector<W, N>,
    count: usize,
) {
    let count = count.min(W::LANES);
    if count == W::LANES {
        if let Some(g) = transpose::group::<S, W>() {
            let mut entries = [&v.0[0]; N];
            for (i, e) in entries.iter_mut().enumerate() {
                *e = &v.0[i];
            }
            g.store(&entries, out);
            return;
        }
    }
    for (l, item) in out[..count * N].chunks_exact_mut(N).enumerate() {
        for i in 0..N {
            item[i] = v.0[i].lane(l);
        }
    }
}

/// `for (i, count, m) in groups!(S, W, N, a) { … }`: the groups of `LANES` items of `a`, each
/// with its first item's index, its item count and the items as one lane-parallel matrix.
/// A loop in the kernel's own body rather than a function taking the per-group work as a
/// closure: that closure was compiled on its own, without the kernel's `target_feature`, and
/// too large to be inlined back (the small loading closure here is inlined).
macro_rules! groups {
    ($s:ty, $w:ty, $n:expr, $a:expr) => {{
        let lanes = <$w as WideLane>::LANES;
        $a.chunks(lanes * $n * $n)
            .enumerate()
            .map(move |(g, items)| {
                let count = items.len() / ($n * $n);
                (g * lanes, count, load_wide::<$s, $w, $n>(items, count))
            })
    }};
}

// The chunk kernels: plain functions marked `inline(always)`, so that each level's copy that
// `simd::dispatch` makes compiles the whole decomposition for its instruction set.

#[inline(always)]
fn svd_chunk<S: Isa, W: WideLane, const N: usize>(
    a: &[W::Scalar],
    rotations: bool,
    u: &mut [W::Scalar],
    s: &mut [W::Scalar],
    vt: &mut [W::Scalar],
) where
    Mat<W, N>: Decompose<W, N>,
{
    let nn = N * N;
    for (i, count, m) in groups!(S, W, N, a) {
        let r = if rotations {
            m.svd_rotations()
        } else {
            m.svd()
        };
        store_wide::<S, W, N>(&mut u[i * nn..], &r.u, count, false);
        store_wide_vec::<S, W, N>(&mut s[i * N..], &r.s, count);
        store_wide::<S, W, N>(&mut vt[i * nn..], &r.v, count, true);
    }
}

#[inline(always)]
fn eigh_chunk<S: Isa, W: WideLane, const N: usize>(
    a: &[W::Scalar],
    w: &mut [W::Scalar],
    v: &mut [W::Scalar],
) where
    Mat<W, N>: Decompose<W, N>,
{
    for (i, count, m) in groups!(S, W, N, a) {
        let r = m.eigh();
        store_wide_vec::<S, W, N>(&mut w[i * N..], &r.values, count);
        store_wide::<S, W, N>(&mut v[i * N * N..], &r.vectors, count, false);
    }
}

#[inline(always)]
fn polar_chunk<S: Isa, W: WideLane, const N: usize>(
    a: &[W::Scalar],
    r: &mut [W::Scalar],
    st: &mut [W::Scalar],
) where
    Mat<W, N>: Decompose<W, N>,
{
    for (i, count, m) in groups!(S, W, N, a) {
        let p = m.polar();
        store_wide::<S, W, N>(&mut r[i * N * N..], &p.rotation, count, false);
        store_wide::<S, W, N>(&mut st[i * N * N..], &p.stretch, count, false);
    }
}

#[inline(always)]
fn det_chunk<S: Isa, W: WideLane, const N: usize>(a: &[W::Scalar], d: &mut [W::Scalar])
where
    Mat<W, N>: Decompose<W, N>,
{
    for (i, count, m) in groups!(S, W, N, a) {
        let det = m.det();
        for l in 0..count {
            d[i + l] = det.lane(l);
        }
    }
}

/// One chunk of a batch: the decomposition and its buffers.
enum Job<'a, T> {
    Svd {
        a: &'a [T],
        rotations: bool,
        u: &'a mut [T],
        s: &'a mut [T],
        vt: &'a mut [T],
    },
    Eigh {
        a: &'a [T],
        w: &'a mut [T],
        v: &'a mut [T],
    },
    Polar {
        a: &'a [T],
        r: &'a mut [T],
        st: &'a mut [T],
    },
    Det {
        a: &'a [T],
        d: &'a mut [T],
    },
}

/// A [`Job`] on `N`×`N` items as a kernel: in [`Real::Wide`] lanes, [`Real::Wide512`] at the
/// AVX-512 level.
struct Chunk<'a, T, const N: usize>(Job<'a, T>);

impl<T: Real, const N: usize> Kernel for Chunk<'_, T, N>
where
    Mat<T::Wide, N>: Decompose<T::Wide, N>,
    Mat<T::Wide512, N>: Decompose<T::Wide512, N>,
{
    type Output = ();

    #[inline(always)]
    fn run<S: Isa>(self) {
        if S::LEVEL == SimdLevel::Avx512 {
            self.0.on::<S, T::Wide512, N>();
        } else {
            self.0.on::<S, T::Wide, N>();
        }
    }
}

impl<T: Real> Job<'_, T> {
    #[inline(always)]
    fn on<S: Isa, W: WideLane<Scalar = T>, const N: usize>(self)
    where
        Mat<W, N>: Decompose<W, N>,
    {
        match self {
            Job::Svd {
                a,
                rotations,
                u,
                s,
                vt,
            } => svd_chunk::<S, W, N>(a, rotations, u, s, vt),
            Job::Eigh { a, w, v } => eigh_chunk::<S, W, N>(a, w, v),
            Job::Polar { a, r, st } => polar_chunk::<S, W, N>(a, r, st),
            Job::Det { a, d } => det_chunk::<S, W, N>(a, d),
        }
    }
}

/// SVD of every item: writes `U`, `s` and `Vᵀ` (as NumPy's `svd` returns them).
/// `rotations` selects [`Decompose::svd_rotations`] over [`Decompose::svd`].
pub fn svd<T: Real, const N: usize>(
    a: &[T],
    rotations: bool,
    u: &mut [T],
    s: &mut [T],
    vt: &mut [T],
) -> Result<(), Error>
where
    Mat<T::Wide, N>: Decompose<T::Wide, N>,
    Mat<T::Wide512, N>: Decompose<T::Wide512, N>,
{
    let nn = N * N;
    run_chunked(
        a,
        nn,
        [("u", u, nn), ("s", s, N), ("vt", vt, nn)],
        |_, a, [u, s, vt]| {
            dispatch(Chunk::<T, N>(Job::Svd {
                a,
                rotations,
                u,
                s,
                vt,
            }))
        },
    )
}

/// Symmetric eigendecomposition of every item (lower triangle): eigenvalues ascending and
/// eigenvectors as columns.
pub fn eigh<T: Real, const N: usize>(
    a: &[T],
    values: &mut [T],
    vectors: &mut [T],
) -> Result<(), Error>
where
    Mat<T::Wide, N>: Decompose<T::Wide, N>,
    Mat<T::Wide512, N>: Decompose<T::Wide512, N>,
{
    let nn = N * N;
    run_chunked(
        a,
        nn,
        [("values", values, N), ("vectors", vectors, nn)],
        |_, a, [w, v]| dispatch(Chunk::<T, N>(Job::Eigh { a, w, v })),
    )
}

/// Right polar decomposition `A = R S` of every item.
pub fn polar<T: Real, const N: usize>(
    a: &[T],
    rotation: &mut [T],
    stretch: &mut [T],
) -> Result<(), Error>
where
    Mat<T::Wide, N>: Decompose<T::Wide, N>,
    Mat<T::Wide512, N>: Decompose<T::Wide512, N>,
{
    let nn = N * N;
    run_chunked(
        a,
        nn,
        [("rotation", rotation, nn), ("stretch", stretch, nn)],
        |_, a, [r, st]| dispatch(Chunk::<T, N>(Job::Polar { a, r, st })),
    )
}

/// Determinant of every item.
pub fn det<T: Real, const N: usize>(a: &[T], out: &mut [T]) -> Result<(), Error>
where
    Mat<T::Wide, N>: Decompose<T::Wide, N>,
    Mat<T::Wide512, N>: Decompose<T::Wide512, N>,
{
    run_chunked(a, N * N, [("det", out, 1)], |_, a, [d]| {
        dispatch(Chunk::<T, N>(Job::Det { a, d }))
    })
}

macro_rules! batch_inverse {
    ($name:ident, $n:literal) => {
        /// Inverse of every item; fails with [`Error::Singular`] naming the first exactly
        /// singular item (see `Mat::try_inverse`), after filling every other item.
        pub fn $name<T: Real>(a: &[T], out: &mut [T]) -> Result<(), Error> {
            const NN: usize = $n * $n;
            let first_singular = AtomicUsize::new(usize::MAX);
            run_chunked(a, NN, [("inverse", out, NN)], |first, a, [o]| {
                for (i, item) in a.chunks_exact(NN).enumerate() {
                    let inv = load::<T, $n>(item).try_inverse();
                    if inv.is_none() {
                        first_singular.fetch_min(first + i, Ordering::Relaxed);
                    }
                    store(&mut o[i * NN..(i + 1) * NN], &inv.unwrap_or_else(Mat::zero));
                }
            })?;
            match first_singular.into_inner() {
                usize::MAX => Ok(()),
                index => Err(Error::Singular { index }),
            }
        }
    };
}
batch_inverse!(inv2, 2);
batch_inverse!(inv3, 3);
