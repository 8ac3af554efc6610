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

use crate::align::frames::{frame_fit, frame_moments, frame_rmsd};
use crate::align::{affine_item, AffineAlignment, AlignOptions, Alignment, Reference};
use crate::decomp::{Decompose, Svd};
use crate::error::Error;
use crate::lane::{Lane, Real, WideLane};
use crate::mat::{Mat, Vector};
use crate::simd::{simd_level, SimdLevel};
use crate::transpose;
use core::sync::atomic::{AtomicUsize, Ordering};
use rayon::prelude::*;

/// Items per parallel job: large enough to amortise scheduling, small enough to balance.
const CHUNK_ITEMS: usize = 2048;

/// Split `input` and `outputs` into matching chunks of whole items and run `f` on each,
/// in parallel when there is more than one chunk. `f` gets the index of the chunk's first item.
fn run_chunked<T: Real, const K: usize>(
    input: &[T],
    item_len: usize,
    outputs: [(&str, &mut [T], usize); K],
    f: impl Fn(usize, &[T], [&mut [T]; K]) + Sync,
) -> Result<(), Error> {
    if !input.len().is_multiple_of(item_len) {
        return Err(Error::PartialItem {
            len: input.len(),
            item_len,
        });
    }
    let count = input.len() / item_len;
    for (name, buf, stride) in &outputs {
        if buf.len() != count * stride {
            return Err(Error::BufferLength {
                buffer: (*name).to_string(),
                expected: count * stride,
                got: buf.len(),
            });
        }
    }
    let strides = outputs.each_ref().map(|o| o.2);
    let mut rest = outputs.map(|o| o.1);
    let mut jobs = Vec::with_capacity(count.div_ceil(CHUNK_ITEMS));
    for first in (0..count).step_by(CHUNK_ITEMS) {
        let n = CHUNK_ITEMS.min(count - first);
        let mut k = 0;
        let chunk = rest.each_mut().map(|buf| {
            let (head, tail) = core::mem::take(buf).split_at_mut(n * strides[k]);
            *buf = tail;
            k += 1;
            head
        });
        jobs.push((
            first,
            &input[first * item_len..(first + n) * item_len],
            chunk,
        ));
    }
    if jobs.len() <= 1 {
        jobs.into_iter()
            .for_each(|(first, a, out)| f(first, a, out));
    } else {
        crate::threads::install(|| {
            jobs.into_par_iter()
                .for_each(|(first, a, out)| f(first, a, out))
        });
    }
    Ok(())
}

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
fn load_wide<W: WideLane, const N: usize>(a: &[W::Scalar], count: usize) -> Mat<W, N> {
    let lanes = W::LANES;
    // Plain loops rather than `array::from_fn`, which is compiled out of line (without the
    // kernel's `target_feature`) at this size.
    let mut m = Mat::<W, N>::identity();
    if count == lanes {
        // A full group: with the slice cut to its exact length every index is provably in
        // bounds, so the loads compile without checks or branches.
        let a = &a[..lanes * N * N];
        if let Some(g) = transpose::group::<W>() {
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
fn store_wide<W: WideLane, const N: usize>(
    out: &mut [W::Scalar],
    m: &Mat<W, N>,
    count: usize,
    transpose: bool,
) {
    let count = count.min(W::LANES);
    if count == W::LANES {
        if let Some(g) = transpose::group::<W>() {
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
fn store_wide_vec<W: WideLane, const N: usize>(
    out: &mut [W::Scalar],
    v: &Vector<W, N>,
    count: usize,
) {
    let count = count.min(W::LANES);
    if count == W::LANES {
        if let Some(g) = transpose::group::<W>() {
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

/// `for (i, count, m) in groups!(W, N, a) { … }`: the groups of `LANES` items of `a`, each
/// with its first item's index, its item count and the items as one lane-parallel matrix.
/// A loop in the kernel's own body rather than a function taking the per-group work as a
/// closure: that closure was compiled on its own, without the kernel's `target_feature`, and
/// too large to be inlined back (the small loading closure here is inlined).
macro_rules! groups {
    ($w:ty, $n:expr, $a:expr) => {{
        let lanes = <$w as WideLane>::LANES;
        $a.chunks(lanes * $n * $n)
            .enumerate()
            .map(move |(g, items)| {
                let count = items.len() / ($n * $n);
                (g * lanes, count, load_wide::<$w, $n>(items, count))
            })
    }};
}

// The chunk kernels: plain functions marked `inline(always)`, so that each `target_feature`
// copy made by `multiversion!` compiles the whole decomposition for its instruction set.

#[inline(always)]
fn svd_chunk<W: WideLane, const N: usize>(
    a: &[W::Scalar],
    rotations: bool,
    u: &mut [W::Scalar],
    s: &mut [W::Scalar],
    vt: &mut [W::Scalar],
) where
    Mat<W, N>: Decompose<W, N>,
{
    let nn = N * N;
    for (i, count, m) in groups!(W, N, a) {
        let r = if rotations {
            m.svd_rotations()
        } else {
            m.svd()
        };
        store_wide(&mut u[i * nn..], &r.u, count, false);
        store_wide_vec(&mut s[i * N..], &r.s, count);
        store_wide(&mut vt[i * nn..], &r.v, count, true);
    }
}

#[inline(always)]
fn eigh_chunk<W: WideLane, const N: usize>(
    a: &[W::Scalar],
    w: &mut [W::Scalar],
    v: &mut [W::Scalar],
) where
    Mat<W, N>: Decompose<W, N>,
{
    for (i, count, m) in groups!(W, N, a) {
        let r = m.eigh();
        store_wide_vec(&mut w[i * N..], &r.values, count);
        store_wide(&mut v[i * N * N..], &r.vectors, count, false);
    }
}

#[inline(always)]
fn polar_chunk<W: WideLane, const N: usize>(
    a: &[W::Scalar],
    r: &mut [W::Scalar],
    st: &mut [W::Scalar],
) where
    Mat<W, N>: Decompose<W, N>,
{
    for (i, count, m) in groups!(W, N, a) {
        let p = m.polar();
        store_wide(&mut r[i * N * N..], &p.rotation, count, false);
        store_wide(&mut st[i * N * N..], &p.stretch, count, false);
    }
}

#[inline(always)]
fn det_chunk<W: WideLane, const N: usize>(a: &[W::Scalar], d: &mut [W::Scalar])
where
    Mat<W, N>: Decompose<W, N>,
{
    for (i, count, m) in groups!(W, N, a) {
        let det = m.det();
        for l in 0..count {
            d[i + l] = det.lane(l);
        }
    }
}

/// `$name(args)` runs `$inner` compiled for the level [`simd_level`] chose: AVX-512, AVX2 +
/// FMA, or the baseline.
macro_rules! multiversion {
    ($name:ident, $inner:ident, ($($arg:ident: $ty:ty),*)) => {
        #[inline(always)]
        fn $name<T: Real, const N: usize>($($arg: $ty),*)
        where
            Mat<T::Wide, N>: Decompose<T::Wide, N>,
            Mat<T::Wide512, N>: Decompose<T::Wide512, N>,
        {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                fn avx2<T: Real, const N: usize>($($arg: $ty),*)
                where
                    Mat<T::Wide, N>: Decompose<T::Wide, N>,
                {
                    $inner::<T::Wide, N>($($arg),*)
                }

                #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
                fn avx512<T: Real, const N: usize>($($arg: $ty),*)
                where
                    Mat<T::Wide512, N>: Decompose<T::Wide512, N>,
                {
                    $inner::<T::Wide512, N>($($arg),*)
                }

                // SAFETY: `simd_level` reports a level only when the running CPU has its
                // features.
                #[allow(unsafe_code)]
                match simd_level() {
                    SimdLevel::Avx512 => return unsafe { avx512::<T, N>($($arg),*) },
                    SimdLevel::Avx2 => return unsafe { avx2::<T, N>($($arg),*) },
                    SimdLevel::Baseline => {}
                }
            }
            $inner::<T::Wide, N>($($arg),*)
        }
    };
}

multiversion!(svd_kernel, svd_chunk, (a: &[T], rotations: bool, u: &mut [T], s: &mut [T], vt: &mut [T]));
multiversion!(eigh_kernel, eigh_chunk, (a: &[T], w: &mut [T], v: &mut [T]));
multiversion!(polar_kernel, polar_chunk, (a: &[T], r: &mut [T], st: &mut [T]));
multiversion!(det_kernel, det_chunk, (a: &[T], d: &mut [T]));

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
        |_, a, [u, s, vt]| svd_kernel::<T, N>(a, rotations, u, s, vt),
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
        |_, a, [w, v]| eigh_kernel::<T, N>(a, w, v),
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
        |_, a, [r, s]| polar_kernel::<T, N>(a, r, s),
    )
}

/// Determinant of every item.
pub fn det<T: Real, const N: usize>(a: &[T], out: &mut [T]) -> Result<(), Error>
where
    Mat<T::Wide, N>: Decompose<T::Wide, N>,
    Mat<T::Wide512, N>: Decompose<T::Wide512, N>,
{
    run_chunked(a, N * N, [("det", out, 1)], |_, a, [d]| {
        det_kernel::<T, N>(a, d)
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

/// A batch of point sets: `items` sets of `n` points of dimension `D`, flat and row-major.
/// `items == 1` broadcasts the one set against every item of the other inputs.
#[derive(Clone, Copy, Debug)]
pub struct PointBatch<'a, T> {
    /// `items·n·D` coordinates (or `items·n` weights).
    pub data: &'a [T],
    /// Number of items: 1 (broadcast) or the batch size.
    pub items: usize,
}

/// Item `i` of a (possibly broadcast) batch with `per` values per item.
fn item<'a, T>(b: PointBatch<'a, T>, i: usize, per: usize) -> &'a [T] {
    let j = if b.items == 1 { 0 } else { i };
    &b.data[j * per..(j + 1) * per]
}

/// Check the shapes of a batch of pairs (broadcasting single items): the item count and the
/// points per item.
fn check_pairs<T: Copy>(
    d: usize,
    source: PointBatch<'_, T>,
    target: PointBatch<'_, T>,
    weights: Option<PointBatch<'_, T>>,
) -> Result<(usize, usize), Error> {
    let count = source
        .items
        .max(target.items)
        .max(weights.map_or(1, |w| w.items));
    let n = source.data.len() / (source.items.max(1) * d);
    for (name, b, per) in [
        ("source", Some(source), n * d),
        ("target", Some(target), n * d),
        ("weights", weights, n),
    ] {
        let Some(b) = b else { continue };
        if b.items != 1 && b.items != count {
            return Err(Error::BufferLength {
                buffer: name.into(),
                expected: count * per,
                got: b.data.len(),
            });
        }
        if b.data.len() != b.items * per {
            return Err(Error::BufferLength {
                buffer: name.into(),
                expected: b.items * per,
                got: b.data.len(),
            });
        }
    }
    if n == 0 {
        return Err(Error::NoPoints);
    }
    Ok((count, n))
}

/// One pair of a batch: source and target coordinates, optional weights.
type Pair<'a, T> = (&'a [T], &'a [T], Option<&'a [T]>);

/// Item `i` of a batch already checked by [`check_pairs`], its weights validated, and its
/// coordinates too where `coordinates` (the alignments check them in their first pass).
fn pair<'a, T: Real>(
    d: usize,
    n: usize,
    (source, target, weights): Batches<'a, T>,
    i: usize,
    coordinates: bool,
) -> Result<Pair<'a, T>, Error> {
    let (s, t) = (item(source, i, n * d), item(target, i, n * d));
    let w = weights.map(|w| item(w, i, n));
    if coordinates {
        crate::align::validate(s, t, w, d, i)?;
    } else {
        crate::align::validate_weights(w, i)?;
    }
    Ok((s, t, w))
}

/// Source, target and optional weights of a batch.
type Batches<'a, T> = (
    PointBatch<'a, T>,
    PointBatch<'a, T>,
    Option<PointBatch<'a, T>>,
);

/// Items per parallel job for point sets of `n` points: about 16k points.
fn items_per_job(n: usize) -> usize {
    (16_384 / n).max(1)
}

/// Pair up the items of `source`, `target` and `weights` (broadcasting single items), check
/// them (the coordinates only where `coordinates`: else `f` must), and run `f` on item `i`'s
/// pair, in parallel for large batches. On bad input the error of the first bad item (in
/// batch order) is returned and nothing else.
fn pairs<'a, T: Real, R: Send>(
    d: usize,
    batches: Batches<'a, T>,
    coordinates: bool,
    f: impl Fn(&[T], &[T], Option<&[T]>, usize) -> Result<R, Error> + Sync,
) -> Result<Vec<R>, Error> {
    let (source, target, weights) = batches;
    let (count, n) = check_pairs(d, source, target, weights)?;
    let run = |i: usize| -> Result<R, Error> {
        let (s, t, w) = pair(d, n, batches, i, coordinates)?;
        f(s, t, w, i)
    };
    let min_len = items_per_job(n);
    let mut out: Vec<Result<R, Error>> = with_capacity(count)?;
    if count <= min_len {
        out.extend((0..count).map(run));
    } else {
        crate::threads::install(|| {
            (0..count)
                .into_par_iter()
                .with_min_len(min_len)
                .map(run)
                .collect_into_vec(&mut out)
        })
    };
    if out.iter().any(Result::is_err) {
        return Err(first_error(d, n, batches, count));
    }
    Ok(out.into_iter().flatten().collect())
}

/// An empty `Vec` with room for `n` values, or [`Error::OutOfMemory`] (a huge batch must not
/// abort the process).
pub fn with_capacity<R>(n: usize) -> Result<Vec<R>, Error> {
    let mut v = Vec::new();
    v.try_reserve_exact(n).map_err(|_| Error::OutOfMemory {
        bytes: n.saturating_mul(size_of::<R>()),
    })?;
    Ok(v)
}

/// The error of the first bad item: rayon reports some failing item, this one is
/// deterministic.
fn first_error<T: Real>(d: usize, n: usize, batches: Batches<'_, T>, count: usize) -> Error {
    (0..count)
        .find_map(|i| pair(d, n, batches, i, true).err())
        .expect("a failing item exists")
}

/// Pairs aligned together: the lanes of one lane-parallel SVD of their `H` matrices.
const ALIGN_GROUP: usize = <<f64 as Real>::Wide as WideLane>::LANES;

/// Lane `l` of a group's matrix set to `m`.
#[inline(always)]
fn set_lane<const D: usize>(h: &mut Mat<<f64 as Real>::Wide, D>, l: usize, m: &Mat<f64, D>) {
    for i in 0..D {
        for j in 0..D {
            h.0[i][j].set_lane(l, m.0[i][j]);
        }
    }
}

/// Lane `l` of a group's SVD: the SVD of the matrix set in that lane.
#[inline(always)]
fn svd_lane<const D: usize>(svd: &Svd<<f64 as Real>::Wide, D>, l: usize) -> Svd<f64, D> {
    let mut one = Svd {
        u: Mat::<f64, D>::zero(),
        s: Vector::<f64, D>::zero(),
        v: Mat::<f64, D>::zero(),
    };
    for i in 0..D {
        for j in 0..D {
            one.u.0[i][j] = svd.u.0[i][j].lane(l);
            one.v.0[i][j] = svd.v.0[i][j].lane(l);
        }
        one.s.0[i] = svd.s.0[i].lane(l);
    }
    one
}

/// Align `pairs` (at most [`ALIGN_GROUP`]; pair `l` is item `first + l`, its weights valid)
/// into `out`: moments one pair at a time (checking the coordinates), the SVDs of all their
/// `H` at once, then the rest one pair at a time. Every lane of the SVD equals the scalar
/// one, so the results are those of [`align_item`].
#[inline(always)]
fn align_group<T: Real, const D: usize>(
    pairs: &[Pair<'_, T>],
    first: usize,
    out: &mut [Alignment<T, D>],
    opts: AlignOptions,
) -> Result<(), Error>
where
    Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    let mut moments = [None; ALIGN_GROUP];
    let mut h = Mat::<<f64 as Real>::Wide, D>::identity();
    for (l, &(s, t, w)) in pairs.iter().enumerate() {
        let m = crate::align::moments::<T, D>(s, t, w, first + l)?;
        set_lane(&mut h, l, &m.h);
        moments[l] = Some(m);
    }
    let svd = h.svd_rotations();
    for (l, (&(s, t, w), slot)) in pairs.iter().zip(out.iter_mut()).enumerate() {
        let one = svd_lane(&svd, l);
        let m = moments[l].as_ref().expect("moments of every pair");
        *slot = crate::align::finish::<T, D>(s, t, w, m, &one, opts);
    }
    Ok(())
}

/// [`align_group`] compiled for AVX2 where the CPU has it.
fn align_group_kernel<T: Real, const D: usize>(
    pairs: &[Pair<'_, T>],
    first: usize,
    out: &mut [Alignment<T, D>],
    opts: AlignOptions,
) -> Result<(), Error>
where
    Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    crate::simd::avx2_or_baseline!(align_group::<T, D>(
        pairs: &[Pair<'_, T>],
        first: usize,
        out: &mut [Alignment<T, D>],
        opts: AlignOptions
    ) -> Result<(), Error> where
        Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
        Mat<f64, D>: Decompose<f64, D>,)
}

/// Frames against one reference: which side the frames are, and the reference centred once.
struct Frames<'a, T, const D: usize> {
    frames: PointBatch<'a, T>,
    reference: &'a [T],
    centred: Reference<D>,
    weights: Option<&'a [T]>,
    frame_is_source: bool,
}

impl<'a, T: Real, const D: usize> Frames<'a, T, D> {
    /// The one-pass way of [`crate::align::frames`] where it applies: float32 items against
    /// one broadcast set, with weights shared by all or none.
    fn of(batches: Batches<'a, T>, count: usize) -> Result<Option<Self>, Error> {
        let (source, target, weights) = batches;
        let shared = weights.is_none_or(|w| w.items == 1);
        if size_of::<T>() != 4 || count < 2 || !shared || (source.items == 1) == (target.items == 1)
        {
            return Ok(None);
        }
        let weights = weights.map(|w| w.data);
        crate::align::validate_weights(weights, 0)?;
        let frame_is_source = target.items == 1;
        let (frames, reference) = if frame_is_source {
            (source, target.data)
        } else {
            (target, source.data)
        };
        Ok(Some(Frames {
            frames,
            reference,
            centred: Reference::new(reference, weights)?,
            weights,
            frame_is_source,
        }))
    }
}

impl<T: Real, const D: usize> Frames<'_, T, D> {
    /// Frame `x` (item `i`) aligned the two-pass way, where the one-pass sums cannot
    /// promise the bounds; counted in [`frame_fallbacks`].
    fn two_pass(&self, x: &[T], opts: AlignOptions, i: usize) -> Result<Alignment<T, D>, Error>
    where
        Mat<f64, D>: Decompose<f64, D>,
    {
        FRAME_FALLBACKS.fetch_add(1, Ordering::Relaxed);
        let (s, t) = if self.frame_is_source {
            (x, self.reference)
        } else {
            (self.reference, x)
        };
        crate::align::align_item::<T, D>(s, t, self.weights, opts, i)
    }
}

/// Frames that took the two-pass way, counted since the process started ([`frame_fallbacks`]).
static FRAME_FALLBACKS: AtomicUsize = AtomicUsize::new(0);

/// How many frames aligned against one reference (float32 items against a broadcast set) took
/// the two-pass way instead of the one-pass sums, since the process started: a diagnostic for
/// benchmarks and tests (see [`crate::align::frames`]).
pub fn frame_fallbacks() -> usize {
    FRAME_FALLBACKS.load(Ordering::Relaxed)
}

/// [`align_group`] for frames: one pass over each frame for its moments, the SVDs of all
/// their `H` at once, then each fit from its moments, or the two-pass way where the one-pass
/// sums cannot promise the bounds (see [`crate::align::frames`]).
#[inline(always)]
fn frames_group<T: Real, const D: usize>(
    f: &Frames<'_, T, D>,
    first: usize,
    out: &mut [Alignment<T, D>],
    opts: AlignOptions,
) -> Result<(), Error>
where
    Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    let per = f.reference.len();
    let mut moments = [None; ALIGN_GROUP];
    let mut h = Mat::<<f64 as Real>::Wide, D>::identity();
    for l in 0..out.len() {
        let x = item(f.frames, first + l, per);
        let m = frame_moments::<T, D>(x, f.weights, &f.centred, f.frame_is_source);
        set_lane(&mut h, l, &m.h);
        moments[l] = Some(m);
    }
    let svd = h.svd_rotations();
    for (l, slot) in out.iter_mut().enumerate() {
        let one = svd_lane(&svd, l);
        let m = moments[l].as_ref().expect("moments of every frame");
        let x = item(f.frames, first + l, per);
        let fit = if x == f.reference {
            None
        } else {
            frame_fit::<T, D>(m, &f.centred, &one, opts, f.frame_is_source, per / D)
        };
        *slot = match fit {
            Some(fit) => fit,
            None => f.two_pass(x, opts, first + l)?,
        };
    }
    Ok(())
}

/// [`frames_group`] compiled for AVX2 where the CPU has it.
fn frames_group_kernel<T: Real, const D: usize>(
    f: &Frames<'_, T, D>,
    first: usize,
    out: &mut [Alignment<T, D>],
    opts: AlignOptions,
) -> Result<(), Error>
where
    Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    crate::simd::avx2_or_baseline!(frames_group::<T, D>(
        f: &Frames<'_, T, D>,
        first: usize,
        out: &mut [Alignment<T, D>],
        opts: AlignOptions
    ) -> Result<(), Error> where
        Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
        Mat<f64, D>: Decompose<f64, D>,)
}

/// [`frames_group`] for the RMSD alone: the moments of each frame, then λ of all their `H`
/// at once by QCP ([`crate::pairwise::lambda_max`]) instead of their SVDs, each RMSD from
/// `E_x + E_r − 2λ`, or the two-pass way where that cannot promise the bound.
#[inline(always)]
fn frames_rmsd_group<T: Real, const D: usize>(
    f: &Frames<'_, T, D>,
    first: usize,
    out: &mut [T],
) -> Result<(), Error>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let per = f.reference.len();
    let mut moments = [None; ALIGN_GROUP];
    let mut h = Mat::<<f64 as Real>::Wide, D>::zero();
    let mut upper = <f64 as Real>::Wide::splat(0.0);
    for l in 0..out.len() {
        let x = item(f.frames, first + l, per);
        let m = frame_moments::<T, D>(x, f.weights, &f.centred, f.frame_is_source);
        set_lane(&mut h, l, &m.h);
        upper.set_lane(l, (m.variance + f.centred.variance) * 0.5);
        moments[l] = Some(m);
    }
    let (lambda, err) = crate::pairwise::lambda_max(&h, upper);
    for (l, slot) in out.iter_mut().enumerate() {
        let m = moments[l].as_ref().expect("moments of every frame");
        let x = item(f.frames, first + l, per);
        *slot = frame_rmsd_or_align(f, x, m, (lambda.lane(l), err.lane(l)), first + l)?;
    }
    Ok(())
}

/// The one-pass RMSD of frame `x` (item `i`) from its moments and `(λ, err)`, or the
/// two-pass alignment's (identical frames, so that the RMSD is exactly 0, and frames whose
/// bound fails).
fn frame_rmsd_or_align<T: Real, const D: usize>(
    f: &Frames<'_, T, D>,
    x: &[T],
    m: &crate::align::frames::FrameMoments<D>,
    (lambda, err): (f64, f64),
    i: usize,
) -> Result<T, Error>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let kept = (x != f.reference)
        .then(|| frame_rmsd::<T, D>(m, &f.centred, lambda, err, x.len() / D))
        .flatten();
    if let Some(v) = kept {
        return Ok(T::splat(v));
    }
    Ok(f.two_pass(x, AlignOptions::default(), i)?.rmsd)
}

/// [`frames_rmsd_group`] compiled for AVX2 where the CPU has it.
fn frames_rmsd_group_kernel<T: Real, const D: usize>(
    f: &Frames<'_, T, D>,
    first: usize,
    out: &mut [T],
) -> Result<(), Error>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    crate::simd::avx2_or_baseline!(frames_rmsd_group::<T, D>(
        f: &Frames<'_, T, D>,
        first: usize,
        out: &mut [T]
    ) -> Result<(), Error> where
        Mat<f64, D>: Decompose<f64, D>,)
}

/// The RMSD of float32 `frame` onto `reference` (or the other way round, the same value)
/// the way [`rmsd`] takes each frame against one reference, one frame at a time in scalar
/// arithmetic: the reference that every lane of that batch reproduces bit for bit.
pub fn frame_rmsd_reference<T: Real, const D: usize>(
    frame: &[T],
    reference: &[T],
    weights: Option<&[T]>,
    frame_is_source: bool,
) -> Result<T, Error>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let f = Frames {
        frames: PointBatch {
            data: frame,
            items: 1,
        },
        reference,
        centred: Reference::new(reference, weights)?,
        weights,
        frame_is_source,
    };
    let m = frame_moments::<T, D>(frame, weights, &f.centred, frame_is_source);
    let solved =
        crate::pairwise::lambda_max::<f64, D>(&m.h, (m.variance + f.centred.variance) * 0.5);
    frame_rmsd_or_align(&f, frame, &m, solved, 0)
}

/// `run(first, chunk)` over `out` (one slot per item of `n` points) in parallel jobs of
/// whole groups of [`ALIGN_GROUP`], or in one where the batch is small.
fn by_jobs<O: Send>(
    out: &mut [O],
    n: usize,
    run: impl Fn(usize, &mut [O]) -> Result<(), Error> + Sync,
) -> Result<(), Error> {
    let per_job = items_per_job(n).next_multiple_of(ALIGN_GROUP);
    if out.len() <= per_job {
        return run(0, out);
    }
    crate::threads::install(|| {
        out.par_chunks_mut(per_job)
            .enumerate()
            .try_for_each(|(j, chunk)| run(j * per_job, chunk))
    })
}

/// [`crate::align::align`] for every item of a batch.
pub fn align<T: Real, const D: usize>(
    source: PointBatch<'_, T>,
    target: PointBatch<'_, T>,
    weights: Option<PointBatch<'_, T>>,
    opts: AlignOptions,
) -> Result<Vec<Alignment<T, D>>, Error>
where
    Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    let batches = (source, target, weights);
    let (count, n) = check_pairs(D, source, target, weights)?;
    let mut out: Vec<Alignment<T, D>> = with_capacity(count)?;
    out.resize(count, Alignment::unset());
    let frames = Frames::<T, D>::of(batches, count)?;
    let run = |first: usize, chunk: &mut [Alignment<T, D>]| -> Result<(), Error> {
        for (g, slots) in chunk.chunks_mut(ALIGN_GROUP).enumerate() {
            let i0 = first + g * ALIGN_GROUP;
            if let Some(f) = &frames {
                frames_group_kernel::<T, D>(f, i0, slots, opts)?;
                continue;
            }
            let mut group = [(&[][..], &[][..], None); ALIGN_GROUP];
            for (k, p) in group.iter_mut().take(slots.len()).enumerate() {
                *p = pair(D, n, batches, i0 + k, false)?;
            }
            align_group_kernel::<T, D>(&group[..slots.len()], i0, slots, opts)?;
        }
        Ok(())
    };
    by_jobs(&mut out, n, run).map_err(|_| first_error(D, n, batches, count))?;
    Ok(out)
}

/// The RMSD of every item: after optimal rigid superposition when `superpose`, otherwise
/// of the coordinates as given.
pub fn rmsd<T: Real, const D: usize>(
    source: PointBatch<'_, T>,
    target: PointBatch<'_, T>,
    weights: Option<PointBatch<'_, T>>,
    superpose: bool,
) -> Result<Vec<T>, Error>
where
    Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    if superpose {
        let batches = (source, target, weights);
        let (count, n) = check_pairs(D, source, target, weights)?;
        if let Some(f) = Frames::<T, D>::of(batches, count)? {
            return frames_rmsd::<T, D>(&f, batches, count, n);
        }
        // The pairs go through the alignment's groups of eight (one lane-parallel SVD for
        // all), which is faster than one pair at a time.
        let fits = align::<T, D>(source, target, weights, AlignOptions::default())?;
        let mut out = with_capacity(fits.len())?;
        out.extend(fits.iter().map(|f| f.rmsd));
        return Ok(out);
    }
    pairs(D, (source, target, weights), true, |s, t, w, _| {
        Ok(crate::align::plain_rmsd::<T, D>(s, t, w))
    })
}

/// The RMSD of each of `count` frames of `n` points against one reference, in parallel
/// jobs of whole groups.
fn frames_rmsd<T: Real, const D: usize>(
    f: &Frames<'_, T, D>,
    batches: Batches<'_, T>,
    count: usize,
    n: usize,
) -> Result<Vec<T>, Error>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let mut out = with_capacity(count)?;
    out.resize(count, T::splat(0.0));
    let run = |first: usize, chunk: &mut [T]| -> Result<(), Error> {
        for (g, slots) in chunk.chunks_mut(ALIGN_GROUP).enumerate() {
            frames_rmsd_group_kernel::<T, D>(f, first + g * ALIGN_GROUP, slots)?;
        }
        Ok(())
    };
    by_jobs(&mut out, n, run).map_err(|_| first_error(D, n, batches, count))?;
    Ok(out)
}

/// [`crate::align::align_affine`] for every item of a batch.
pub fn align_affine<T: Real, const D: usize>(
    source: PointBatch<'_, T>,
    target: PointBatch<'_, T>,
    weights: Option<PointBatch<'_, T>>,
) -> Result<Vec<AffineAlignment<T, D>>, Error>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    pairs(D, (source, target, weights), true, |s, t, w, _| {
        Ok(affine_item::<T, D>(s, t, w))
    })
}

/// `x ↦ M x + t` for every point of every item: `dst` holds `items·n·D` coordinates (moved in
/// place, or written from `src` of the same length), `linear` the `D×D` matrices `M`
/// (row-major) and `translation` the `t`, one per item or one for all. Computed in f64 and
/// rounded once: one read and one write of the coordinates, in parallel for large batches.
///
/// # Errors
/// [`Error::BufferLength`] when the buffers do not match `n` and each other.
pub fn transform<T: Real, const D: usize>(
    src: Option<&[T]>,
    dst: &mut [T],
    n: usize,
    linear: &[T],
    translation: &[T],
) -> Result<(), Error> {
    let per = n * D;
    let items = dst.len().checked_div(per).unwrap_or(0);
    let length = |buffer: &str, got: usize, one: usize| {
        if got == one || got == items * one {
            Ok(())
        } else {
            Err(Error::BufferLength {
                buffer: buffer.into(),
                expected: items * one,
                got,
            })
        }
    };
    length("coordinates", dst.len(), per)?;
    if let Some(src) = src {
        length("source", src.len(), dst.len())?;
    }
    length("linear", linear.len(), D * D)?;
    length("translation", translation.len(), D)?;
    if per == 0 || items == 0 {
        return Ok(());
    }
    let work = |(i, out): (usize, &mut [T])| {
        let k = if linear.len() == D * D { 0 } else { i };
        let j = if translation.len() == D { 0 } else { i };
        let m: [[f64; D]; D] = core::array::from_fn(|a| {
            core::array::from_fn(|c| linear[(k * D + a) * D + c].to_f64())
        });
        let t: [f64; D] = core::array::from_fn(|a| translation[j * D + a].to_f64());
        let moved = |p: &[T]| -> [T; D] {
            let x: [f64; D] = core::array::from_fn(|c| p[c].to_f64());
            core::array::from_fn(|a| {
                let mut y = t[a];
                for c in 0..D {
                    y += m[a][c] * x[c];
                }
                T::splat(y)
            })
        };
        match src {
            Some(src) => {
                for (p, q) in src[i * per..][..per]
                    .chunks_exact(D)
                    .zip(out.chunks_exact_mut(D))
                {
                    q.copy_from_slice(&moved(p));
                }
            }
            None => {
                for q in out.chunks_exact_mut(D) {
                    let y = moved(q);
                    q.copy_from_slice(&y);
                }
            }
        }
    };
    let min_len = items_per_job(n);
    if items <= min_len {
        dst.chunks_mut(per).enumerate().for_each(work);
    } else {
        crate::threads::install(|| {
            dst.par_chunks_mut(per)
                .enumerate()
                .with_min_len(min_len)
                .for_each(work)
        });
    }
    Ok(())
}
