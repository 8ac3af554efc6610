//! The RMSD after optimal superposition of every pair of float32 frames: the all-vs-all
//! matrix, tiled.
//!
//! Each frame is centred once, as the alignment centres it (the centroid as `hi + lo`,
//! [`mod@crate::align`]'s sums), with `E = Σ wᵢ ‖x′ᵢ‖²`. A pair's cross-covariance
//! `H = Σ wᵢ x′ᵢ y′ᵢᵀ` comes from tiles of frames, as in a matrix product: per chunk of atoms,
//! a tile's centred coordinates are laid out once in f64, four frames of one side side by
//! side in lanes, so that each atom of each pair costs `D²` multiply-adds and no shuffles,
//! and a chunk of both tiles stays in cache. The RMSD is `√((E_a + E_b − 2λ) / W)` with
//! `λ = max_R tr(R H)`, the largest eigenvalue of Horn's quaternion matrix `K(H)`, by Newton's
//! method on its characteristic polynomial from the upper bound `(E_a + E_b) / 2`, which it
//! approaches monotonically (Theobald's QCP); in 2D `λ = √((h₀₀ + h₁₁)² + (h₁₀ − h₀₁)²)`.
//! No residual pass, no SVD.
//!
//! Rounding. `H` and `E` are sums of `n` products of centred values, each entry off by at
//! most `γ = (n + 4) ε₆₄` of `√(E_a E_b)` (Cauchy–Schwarz), which moves `λ` by at most
//! `3√3 γ √(E_a E_b)`; Newton stops at `λ` above the root, at most `4 f(λ) / f′(λ)` from it
//! (`f′/f = Σᵢ 1/(λ − λᵢ)` over K's four real eigenvalues), plus `f`'s rounding over the
//! slope. From those a bound `B` on `E_a + E_b − 2λ` follows, and a pair is kept only where
//! its RMSD is then within `16 ε₃₂ ρ` of the exact one (ρ the larger RMS size of the two
//! centred frames), the share of the documented `100 ε ρ` that the one-pass frames take too.
//! Other pairs (a near-perfect fit of many atoms, a double root of the polynomial: collinear
//! frames) are aligned the two-pass way ([`mod@crate::align`]); identical frames give exactly 0.
//!
//! The results depend neither on the instruction set (the multiply-adds are fused on every
//! level), nor on the tiles or the threads (every entry of `H` is summed over the atoms in
//! order), so a block of the matrix computed alone equals the same block of the whole.

use core::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;

use crate::align::qcp::lambda_max;
use crate::align::{align_item, centre_of, AlignOptions};
use crate::decomp::Decompose;
use crate::error::Error;
use crate::lane::{Lane, Wide, WideLane};
use crate::mat::Mat;
use crate::simd::{dispatch, Isa, Kernel, SimdLevel};

mod reference;
pub use reference::{cross_reference, pair_reference};

/// Pairs solved side by side: the lanes of one AVX2 register of f64.
const LANES: usize = 4;
type PairLanes = Wide<f64, LANES>;
/// One coordinate of four frames, or one entry of four pairs' `H`: aligned as the AVX2
/// register it is loaded into (an unaligned one would straddle cache lines).
#[derive(Clone, Copy, Debug)]
#[repr(C, align(32))]
struct FrameQuad([f64; LANES]);
/// Frames per side of a tile (a multiple of [`LANES`]).
const TILE: usize = 64;
/// Atoms per chunk: a chunk of a tile's centred coordinates is `TILE · CHUNK · D` f64.
const CHUNK: usize = 64;
/// The share of the documented bound of `100 ε ρ` a kept pair's rounding may take.
const MARGIN: f64 = 16.0;

/// What each frame needs once: its centroid `hi + lo`, `E = Σ wᵢ ‖x′ᵢ‖²`, and a key that
/// equal frames share.
#[derive(Clone, Copy, Debug)]
struct Frame<const D: usize> {
    hi: [f64; D],
    lo: [f64; D],
    e: f64,
    key: u64,
}

/// The frames of one set, `count` of `n` points each, and their [`Frame`]s.
struct Set<'a, const D: usize> {
    coords: &'a [f32],
    n: usize,
    frames: Vec<Frame<D>>,
}

impl<'a, const D: usize> Set<'a, D> {
    /// The frames of `coords`, the caller's argument `name` (for the error naming a NaN or
    /// an infinity).
    fn new(coords: &'a [f32], n: usize, w: Option<&[f32]>, name: &str) -> Result<Self, Error> {
        if let Some(k) = coords.iter().position(|x| !x.is_finite()) {
            return Err(Error::NonFinite {
                argument: name.into(),
                item: k / (n * D),
                point: k % (n * D) / D,
            });
        }
        let count = coords.len() / (n * D);
        let mut frames = crate::alloc::with_capacity(count)?;
        crate::threads::install(|| {
            coords
                .par_chunks_exact(n * D)
                .map(|x| frame::<D>(x, w))
                .collect_into_vec(&mut frames)
        });
        Ok(Set { coords, n, frames })
    }

    fn frame(&self, i: usize) -> &'a [f32] {
        &self.coords[i * self.n * D..][..self.n * D]
    }

    fn len(&self) -> usize {
        self.frames.len()
    }
}

/// The [`Frame`] of coordinates `x` (finite, checked by the caller).
fn frame<const D: usize>(x: &[f32], w: Option<&[f32]>) -> Frame<D> {
    let (hi, lo) = centre_of::<D>(x, w);
    // FNV-1a over the values' bits, -0 as +0: equal frames get equal keys.
    let key = x.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &v| {
        (h ^ u64::from((v + 0.0).to_bits())).wrapping_mul(0x0000_0100_0000_01b3)
    });
    let mut f = Frame {
        hi,
        lo,
        e: 0.0,
        key,
    };
    let mut c = [0.0; D];
    for (k, p) in x.chunks_exact(D).enumerate() {
        centred(&mut c, p, &f, 1.0);
        let wk = w.map_or(1.0, |w| f64::from(w[k]));
        for v in c {
            f.e += wk * v * v;
        }
    }
    f
}

/// `H` of four pairs at once, accumulated over a chunk's atoms: `x` one frame's weighted,
/// centred coordinates (`D` per atom), `y` four frames' centred coordinates side by side
/// (`D · LANES` per atom, lane-minor). Each entry is summed over the atoms in order by fused
/// multiply-adds (the FMA instruction at AVX2, the C library's correctly rounded `fma` on the
/// baseline: the same values), as [`cross_reference`] sums it.
#[inline(always)]
fn cross<const D: usize>(h: &mut [[FrameQuad; D]; D], x: &[f64], y: &[FrameQuad], first: bool) {
    // The first chunk starts from zero rather than from a cleared buffer.
    let mut acc = if first {
        [[FrameQuad([0.0; LANES]); D]; D]
    } else {
        *h
    };
    for (xk, yk) in x.chunks_exact(D).zip(y.chunks_exact(D)) {
        for a in 0..D {
            for b in 0..D {
                for l in 0..LANES {
                    acc[a][b].0[l] = xk[a].mul_add(yk[b].0[l], acc[a][b].0[l]);
                }
            }
        }
    }
    *h = acc;
}

/// The layout of [`rmsd_matrix`]'s output, row-major.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// Two sets, `(n_a, n_b)`: the RMSD of `b[j]` onto `a[i]` at `i · n_b + j`.
    Block,
    /// One set, the square `(n_a, n_a)`: diagonal 0, exactly symmetric.
    Square,
    /// One set, the pairs `(i, j > i)` in scipy's `pdist` order, `n_a (n_a − 1) / 2` values.
    Condensed,
}

/// Where row `i`'s pairs `(i, i + 1), …` begin in the condensed order of `count` frames.
pub fn condensed_start(i: usize, count: usize) -> usize {
    i * (2 * count - i - 1) / 2
}

/// Rows of the matrix between two calls of the progress callback.
const BAND: usize = 256;

/// The RMSD after optimal superposition of every pair of float32 frames (see the module
/// docs): the frames of `a` (each of `n` points of dimension `D`) against those of `b`, or
/// against each other with `b = None`, into `out` as `layout` says; `weights` one per
/// point, shared by all frames. The tiles of each band of rows run in parallel;
/// `progress(pairs)` follows each band, and returning `false` stops the work.
///
/// # Errors
/// [`Error::NoPoints`], [`Error::PartialItem`] and [`Error::BufferLength`] for buffers that
/// do not fit (`out` and a `layout` that does not fit the sets included), the weights'
/// value errors, [`Error::NonFinite`] for a NaN or an infinite coordinate (before any pair),
/// [`Error::OutOfMemory`], and [`Error::Interrupted`] where `progress` said stop.
pub fn rmsd_matrix<const D: usize>(
    a: &[f32],
    b: Option<&[f32]>,
    n: usize,
    weights: Option<&[f32]>,
    layout: Layout,
    out: &mut [f32],
    mut progress: impl FnMut(usize) -> bool,
) -> Result<(), Error>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    if n == 0 {
        return Err(Error::NoPoints);
    }
    let per = n * D;
    for c in [Some(a), b].into_iter().flatten() {
        if !c.len().is_multiple_of(per) {
            return Err(Error::PartialItem {
                len: c.len(),
                item_len: per,
            });
        }
    }
    if let Some(w) = weights {
        if w.len() != n {
            return Err(Error::BufferLength {
                buffer: "weights".into(),
                expected: n,
                got: w.len(),
            });
        }
    }
    crate::align::validate_weights(weights, 0)?;
    let na = a.len() / per;
    let same = b.is_none();
    let nb = b.map_or(na, |b| b.len() / per);
    let expected = match layout {
        Layout::Block if !same => na * nb,
        Layout::Square if same => na * na,
        Layout::Condensed if same => condensed_start(na, na),
        _ => {
            return Err(Error::InvalidParameter {
                name: "layout".into(),
                reason: "must be Block for two sets and Square or Condensed for one".into(),
            })
        }
    };
    if out.len() != expected {
        return Err(Error::BufferLength {
            buffer: "out".into(),
            expected,
            got: out.len(),
        });
    }
    // Each frame's centre, E and key, once.
    let rows = Set::<D>::new(a, n, weights, "a")?;
    let other = match b {
        Some(b) => Some(Set::<D>::new(b, n, weights, "b")?),
        None => None,
    };
    let pairs = Pairs {
        rows: &rows,
        cols: other.as_ref().unwrap_or(&rows),
        weights,
        scaled: weights.map(|w| w.iter().map(|&x| f64::from(x)).collect()),
        total: total_weight(weights, n),
        n,
    };
    let batch = 4 * crate::threads::num_threads();
    for r0 in (0..na).step_by(BAND) {
        let r1 = (r0 + BAND).min(na);
        // The band's tiles; with one set, only those on or right of the diagonal.
        let tiles: Vec<Corner> = (r0..r1)
            .step_by(TILE)
            .flat_map(|i0| {
                let first = if same { i0 } else { 0 };
                (first..nb).step_by(TILE).map(move |j0| (i0, j0))
            })
            .collect();
        // A few tiles per thread at a time (memory stays O(tile) per thread), each group's
        // results written out while the next group is computed.
        let mut written: Option<(&[Corner], Vec<Vec<f32>>)> = None;
        for group in tiles.chunks(batch).chain([&[][..]]) {
            let compute = || -> Vec<Vec<f32>> {
                group
                    .par_iter()
                    .map_init(Scratch::<D>::default, |scratch, &at| {
                        dispatch(Tile {
                            pairs: &pairs,
                            at,
                            scratch,
                        })
                    })
                    .collect()
            };
            let (previous, sink) = (written.take(), &mut *out);
            let write = move || {
                for (&at, values) in previous.iter().flat_map(|(g, r)| g.iter().zip(r)) {
                    write_tile(layout, (na, nb), at, values, sink);
                }
            };
            let (results, ()) = crate::threads::install(|| rayon::join(compute, write));
            written = Some((group, results));
        }
        let done = match layout {
            Layout::Block => (r1 - r0) * nb,
            _ => condensed_start(r1, na) - condensed_start(r0, na),
        };
        if !progress(done) {
            return Err(Error::Interrupted);
        }
    }
    Ok(())
}

/// Write a tile's values (row frames `i0 …`, column frames `j0 …`) where `layout` puts
/// them; with one set, each pair `i < j` to both halves (or once, condensed) and the
/// diagonal 0.
fn write_tile(
    layout: Layout,
    (na, nb): (usize, usize),
    (i0, j0): Corner,
    values: &[f32],
    out: &mut [f32],
) {
    for i in i0..(i0 + TILE).min(na) {
        for j in j0..(j0 + TILE).min(nb) {
            let v = values[(i - i0) * TILE + (j - j0)];
            match layout {
                Layout::Block => out[i * nb + j] = v,
                Layout::Square if j == i => out[i * na + j] = 0.0,
                Layout::Square if j > i => {
                    out[i * na + j] = v;
                    out[j * na + i] = v;
                }
                Layout::Condensed if j > i => out[condensed_start(i, na) + j - i - 1] = v,
                _ => {}
            }
        }
    }
}

/// The two sets (the same one twice for the pairs within one set) and what every pair
/// shares.
struct Pairs<'a, const D: usize> {
    rows: &'a Set<'a, D>,
    cols: &'a Set<'a, D>,
    weights: Option<&'a [f32]>,
    /// The weights in f64, which scale the row frames' centred coordinates.
    scaled: Option<Vec<f64>>,
    total: f64,
    n: usize,
}

/// A thread's buffers for its tiles, kept from one tile to the next.
struct Scratch<const D: usize> {
    /// `H` of each (row frame, group of four column frames), lane-minor.
    acc: Vec<[[FrameQuad; D]; D]>,
    /// A chunk of the row frames' weighted, centred coordinates.
    x: Vec<f64>,
    /// A chunk of the column frames' centred coordinates, four frames side by side.
    y: Vec<FrameQuad>,
}

impl<const D: usize> Default for Scratch<D> {
    fn default() -> Self {
        Scratch {
            acc: vec![[[FrameQuad([0.0; LANES]); D]; D]; TILE * TILE / LANES],
            x: vec![0.0; TILE * CHUNK * D],
            y: vec![FrameQuad([0.0; LANES]); TILE / LANES * CHUNK * D],
        }
    }
}

/// [`tile`] as a kernel, run at AVX2 at most (the tiles are four f64 lanes wide).
struct Tile<'a, 'p, const D: usize> {
    pairs: &'a Pairs<'p, D>,
    at: Corner,
    scratch: &'a mut Scratch<D>,
}

impl<const D: usize> Kernel for Tile<'_, '_, D>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    type Output = Vec<f32>;
    const WIDEST: SimdLevel = SimdLevel::Avx2;

    #[inline(always)]
    fn run<S: Isa>(self) -> Vec<f32> {
        tile::<D>(self.pairs, self.at, self.scratch)
    }
}

/// A tile's first row frame and first column frame.
type Corner = (usize, usize);

/// The RMSDs of the tile of row frames `i0 …` and column frames `j0 …` (up to [`TILE`] of
/// each; frame indices within the band's sets), `TILE · TILE` values row by row (those past
/// the sets' ends unset).
#[inline(always)]
fn tile<const D: usize>(p: &Pairs<'_, D>, (i0, j0): Corner, scratch: &mut Scratch<D>) -> Vec<f32>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let ti = TILE.min(p.rows.len() - i0);
    let tj = TILE.min(p.cols.len() - j0);
    let groups = tj.div_ceil(LANES);
    let Scratch { acc, x, y } = scratch;
    for k0 in (0..p.n).step_by(CHUNK) {
        let kc = CHUNK.min(p.n - k0);
        let atoms = k0 * D..(k0 + kc) * D;
        for (il, xi) in x.chunks_exact_mut(kc * D).take(ti).enumerate() {
            let (f, c) = (
                &p.rows.frames[i0 + il],
                &p.rows.frame(i0 + il)[atoms.clone()],
            );
            let points = xi.chunks_exact_mut(D).zip(c.chunks_exact(D));
            match &p.scaled {
                None => points.for_each(|(xk, ck)| centred(xk, ck, f, 1.0)),
                Some(w) => points
                    .zip(&w[k0..k0 + kc])
                    .for_each(|((xk, ck), &wk)| centred(xk, ck, f, wk)),
            }
        }
        for (g, yg) in y.chunks_exact_mut(kc * D).take(groups).enumerate() {
            // PairLanes past the tile's end repeat its last frame; their results are dropped.
            let j = |l: usize| j0 + (g * LANES + l).min(tj - 1);
            let f: [&Frame<D>; LANES] = core::array::from_fn(|l| &p.cols.frames[j(l)]);
            let c: [&[f32]; LANES] = core::array::from_fn(|l| &p.cols.frame(j(l))[atoms.clone()]);
            for (kk, yk) in yg.chunks_exact_mut(D).enumerate() {
                for b in 0..D {
                    for l in 0..LANES {
                        yk[b].0[l] = (f64::from(c[l][kk * D + b]) - f[l].hi[b]) - f[l].lo[b];
                    }
                }
            }
        }
        for il in 0..ti {
            let xi = &x[il * kc * D..][..kc * D];
            for g in 0..groups {
                let yg = &y[g * kc * D..][..kc * D];
                cross::<D>(&mut acc[il * groups + g], xi, yg, k0 == 0);
            }
        }
    }
    let mut out = vec![0.0f32; TILE * TILE];
    for il in 0..ti {
        let fa = &p.rows.frames[i0 + il];
        for g in 0..groups {
            let h = &acc[il * groups + g];
            let hl: Mat<PairLanes, D> = Mat(core::array::from_fn(|a| {
                core::array::from_fn(|b| Wide(h[a][b].0))
            }));
            let col = |l: usize| &p.cols.frames[j0 + (g * LANES + l).min(tj - 1)];
            let ea = PairLanes::splat(fa.e);
            let eb = PairLanes::from_fn(|l| col(l).e);
            let (lambda, err) = lambda_max::<PairLanes, D>(&hl, (ea + eb) * PairLanes::splat(0.5));
            let m2 = one_pass::<PairLanes>(ea, eb, lambda, err, p.total, p.n);
            let rmsd = m2.max(PairLanes::splat(0.0)).sqrt();
            for l in 0..LANES.min(tj - g * LANES) {
                let j = j0 + g * LANES + l;
                out[il * TILE + g * LANES + l] = if m2.lane(l) < 0.0 || fa.key == col(l).key {
                    p.pair(i0 + il, j, Some(m2.lane(l)).filter(|&v| v >= 0.0))
                } else {
                    rmsd.lane(l) as f32
                };
            }
        }
    }
    out
}

impl<const D: usize> Pairs<'_, D>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    /// The RMSD of column frame `j` onto row frame `i`, from the one-pass value `kept` (see
    /// [`pair_rmsd_of`]).
    fn pair(&self, i: usize, j: usize, kept: Option<f64>) -> f32 {
        let (fa, fb) = (&self.rows.frames[i], &self.cols.frames[j]);
        pair_rmsd_of::<D>(
            (self.rows.frame(i), self.cols.frame(j)),
            fa.key == fb.key,
            kept,
            self.weights,
        )
    }
}

/// `Σ wᵢ` of `n` points, in f64.
fn total_weight(w: Option<&[f32]>, n: usize) -> f64 {
    w.map_or(n as f64, |w| w.iter().map(|&x| f64::from(x)).sum())
}

/// `wk ((c − hi) − lo)` of one point's coordinates `c`: centred as the alignment centres
/// them, then weighted.
#[inline(always)]
fn centred<const D: usize>(out: &mut [f64], c: &[f32], f: &Frame<D>, wk: f64) {
    for a in 0..D {
        out[a] = wk * ((f64::from(c[a]) - f.hi[a]) - f.lo[a]);
    }
}

/// The one-pass mean squared deviation `(E_a + E_b − 2λ) / W` of each lane, or −1 where
/// its bound (see the module docs) could put the RMSD further than `16 ε₃₂ ρ` from the exact
/// one; `err` bounds `λ`'s own rounding.
#[inline(always)]
fn one_pass<L: Lane>(e_a: L, e_b: L, lambda: L, err: L, total: f64, n: usize) -> L {
    let (zero, two, total) = (L::splat(0.0), L::splat(2.0), L::splat(total));
    let gamma = L::splat((n + 4) as f64 * f64::EPSILON);
    let sum = e_a + e_b - two * lambda;
    let moved = L::splat(3.0 * 3f64.sqrt()) * gamma * (e_a * e_b).sqrt();
    let bound = gamma * (e_a + e_b) + two * (moved + err);
    let (m2, b2) = (sum.max(zero) / total, bound / total);
    let tau = L::splat(MARGIN * f64::from(f32::EPSILON)) * (e_a.max(e_b) / total).sqrt();
    let ok = b2.sqrt().le(tau) | (zero.lt(m2) & (b2 / m2.sqrt()).le(tau));
    L::select(ok, m2, L::splat(-1.0))
}

/// The RMSD of frame `y` onto frame `x`: exactly 0 for equal frames (`same_key` says they
/// may be), `√m2` for a kept one-pass value, else the two-pass alignment's.
fn pair_rmsd_of<const D: usize>(
    (x, y): (&[f32], &[f32]),
    same_key: bool,
    kept: Option<f64>,
    w: Option<&[f32]>,
) -> f32
where
    Mat<f64, D>: Decompose<f64, D>,
{
    if same_key && x == y {
        return 0.0;
    }
    match kept {
        Some(m2) => m2.sqrt() as f32,
        None => {
            PAIR_FALLBACKS.fetch_add(1, Ordering::Relaxed);
            align_item::<f32, D>(y, x, w, AlignOptions::default(), 0)
                .map_or(f32::NAN, |fit| fit.rmsd)
        }
    }
}

/// Pairs that took the two-pass way, counted since the process started ([`pair_fallbacks`]).
static PAIR_FALLBACKS: AtomicUsize = AtomicUsize::new(0);

/// How many pairs of [`rmsd_matrix`] (and [`pair_reference`]) took the two-pass alignment
/// instead of the one-pass value since the process started: a diagnostic for benchmarks
/// and tests.
pub fn pair_fallbacks() -> usize {
    PAIR_FALLBACKS.load(Ordering::Relaxed)
}
