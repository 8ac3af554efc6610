//! Many float32 frames against one reference (a trajectory and its reference structure): one
//! pass over each frame.
//!
//! The reference is centred once, in f64 ([`Reference`]); a frame `x` then needs only
//! `Σ wᵢ xᵢ`, `Σ wᵢ ‖xᵢ‖²` and `Σ xᵢ (wᵢ r′ᵢ)ᵀ`, from which
//!
//! - `x̄ = Σ wᵢ xᵢ / W` and `E_x = Σ wᵢ ‖xᵢ − x̄‖² = Σ wᵢ ‖xᵢ‖² − W ‖x̄‖²`;
//! - `H = Σ (xᵢ − x̄)(wᵢ r′ᵢ)ᵀ = Σ xᵢ (wᵢ r′ᵢ)ᵀ − x̄ (Σ wᵢ r′ᵢ)ᵀ`;
//! - the residual `E_t − 2c tr(RH) + c² E_s` (`c = 1`, or `tr(RH) / E_s` with a scale),
//!
//! with no centring pass and no residual pass. The frame's sums are uncentred, so each is off
//! by up to `γ = 2(K + n/4K + 8)ε₆₄` of the sum of its terms' magnitudes (runs of `K = 64`
//! blocks of four points summed apart, then added up) (`S = Σ wᵢ ‖xᵢ‖²`, which
//! carries the frame's offset from the origin): `E_x` by `γS`, `H` by `γ√(S E_r)` (Cauchy–
//! Schwarz), and the residual by `γ(S_t + c²S_s) + 2|c| d γ√(S E_r)` (R and c are optimal, so
//! their own errors enter it only to second order). Each frame is checked against those
//! bounds: the result is kept only where the RMSD is within `16ε·ρ` of the exact one (ε of
//! float32, ρ the RMS size of the centred sets, as in the documented guarantee of `100ε·ρ`),
//! `H` within `16ε·σ₁` and `E_s` within `16ε·E_s`. Everything else (frames identical to the
//! reference, near-perfect fits far from the origin, rank-deficient `H`, sums outside the
//! safe range, non-finite values) is aligned the two-pass way, [`super::align_item`]. Float32
//! coordinates leave 29 bits between the two epsilons, so fallbacks are rare: a fit far
//! closer than the coordinates' own spread times 2⁻¹⁹ or so. Float64 input always takes the
//! two-pass way.

use super::items::{first_error, item, set_lane, svd_lane, Batches, PointBatch, ALIGN_GROUP};
use super::qcp::lambda_max;
use super::sums::{frame_sums, Reference, FRAME_RUN};
use super::{rank_of, rotation_of, AlignOptions, Alignment, SAFE_HIGH, SAFE_LOW};
use crate::alloc::with_capacity;
use crate::decomp::{Decompose, Svd};
use crate::error::Error;
use crate::lane::{Lane, Real, WideLane};
use crate::mat::{Mat, Vector};
use crate::simd::{dispatch, Isa, Kernel, SimdLevel};
use crate::threads::by_jobs;
use core::sync::atomic::{AtomicUsize, Ordering};

/// The share of the documented bounds (100ε) the one-pass sums may take up: where their
/// rounding could exceed `MARGIN·ε`, the frame takes the two-pass way.
const MARGIN: f64 = 16.0;

/// What a frame's one pass gives.
#[derive(Clone, Copy, Debug)]
pub(crate) struct FrameMoments<const D: usize> {
    mean: Vector<f64, D>,
    /// `Σ wᵢ ‖xᵢ‖²`: the size of the sums' rounding.
    squares: f64,
    /// `E_x`.
    pub(crate) variance: f64,
    /// `H`, source by target.
    pub(crate) h: Mat<f64, D>,
}

/// The moments of frame `x` against `r`; `frame_is_source` says which way `H` goes.
#[inline(always)]
pub(crate) fn frame_moments<T: Real, const D: usize>(
    x: &[T],
    w: Option<&[T]>,
    r: &Reference<D>,
    frame_is_source: bool,
) -> FrameMoments<D> {
    let (first, squares, cross) = frame_sums::<T, D>(x, w, &r.weighted);
    let mean = first / r.total;
    let h = cross - mean.outer(r.first);
    FrameMoments {
        mean,
        squares,
        variance: squares - r.total * mean.norm_squared(),
        h: if frame_is_source { h } else { h.transpose() },
    }
}

/// The alignment of a frame of `n` points from its moments and `svd = h.svd_rotations()`,
/// or `None` where the one-pass sums cannot promise the bounds (see the module docs).
#[inline(always)]
pub(crate) fn frame_fit<T: Real, const D: usize>(
    m: &FrameMoments<D>,
    r: &Reference<D>,
    svd: &Svd<f64, D>,
    opts: AlignOptions,
    frame_is_source: bool,
    n: usize,
) -> Option<Alignment<T, D>> {
    if !m.usable() {
        return None;
    }
    let eps = T::epsilon().to_f64();
    let rank = rank_of(eps, &svd.s);
    // Finite: `squares` is in the safe range and `mean` finite.
    if rank < D as u32 || m.variance <= 0.0 {
        return None;
    }
    let rot = rotation_of(svd, rank, opts);
    let (var_s, var_t, raw_s, raw_t) = if frame_is_source {
        (m.variance, r.variance, m.squares, r.variance)
    } else {
        (r.variance, m.variance, r.variance, m.squares)
    };
    let trh = (rot * m.h).trace();
    let c = if opts.scale { trh / var_s } else { 1.0 };
    let sum = var_t - 2.0 * c * trh + c * c * var_s;
    let gamma = gamma(n);
    let dh = gamma * (raw_s * raw_t).sqrt();
    let bound = gamma * (raw_t + c * c * raw_s) + 2.0 * c.abs() * D as f64 * dh;
    let rho = (var_t.max(c * c * var_s) / r.total).sqrt();
    let fit_ok = dh <= MARGIN * eps * svd.s[0] && gamma * raw_s <= MARGIN * eps * var_s;
    let m2 =
        kept_msd(sum, bound, rho, r.total, eps).filter(|_| fit_ok && c > 0.0 && c.is_finite())?;
    let (cs, ct) = if frame_is_source {
        (m.mean, r.centre.centroid())
    } else {
        (r.centre.centroid(), m.mean)
    };
    let tr = ct - rot * cs * c;
    let cast = |x: f64| T::splat(x);
    Some(Alignment {
        rotation: Mat(rot.0.map(|row| row.map(cast))),
        translation: Vector(tr.0.map(cast)),
        scale: cast(c),
        rmsd: cast(m2.sqrt()),
        rank,
    })
}

/// The RMSD alone of a frame of `n` points from its moments and `λ = max_R tr(R H)` (QCP's
/// largest eigenvalue, [`lambda_max`]) with `err` the bound on λ's own
/// rounding: `√((E_x + E_r − 2λ) / W)`, no rotation and no SVD; or `None` where the one-pass
/// sums and λ cannot promise the RMSD's bound (the test of [`frame_fit`]'s RMSD, λ's error
/// added; an infinite `err`, a double root, always falls back).
#[inline(always)]
pub(crate) fn frame_rmsd<T: Real, const D: usize>(
    m: &FrameMoments<D>,
    r: &Reference<D>,
    lambda: f64,
    err: f64,
    n: usize,
) -> Option<f64> {
    if !(m.usable() && m.variance > 0.0 && err.is_finite()) {
        return None;
    }
    let sum = r.variance + m.variance - 2.0 * lambda;
    let gamma = gamma(n);
    let dh = gamma * (m.squares * r.variance).sqrt();
    let bound = gamma * (r.variance + m.squares) + 2.0 * (D as f64 * dh + err);
    let rho = (r.variance.max(m.variance) / r.total).sqrt();
    kept_msd(sum, bound, rho, r.total, T::epsilon().to_f64()).map(f64::sqrt)
}

impl<const D: usize> FrameMoments<D> {
    /// Whether the sums are finite and inside the safe range (else the frame falls back).
    fn usable(&self) -> bool {
        let safe = SAFE_LOW..=SAFE_HIGH;
        let finite = self.h.is_finite() && self.mean.0.iter().all(|x| x.is_finite());
        finite && safe.contains(&self.h.max_abs()) && safe.contains(&self.squares)
    }
}

/// `γ` of the module docs: the one-pass sums' rounding over `n` points, as a share of the sum
/// of their terms' magnitudes.
fn gamma(n: usize) -> f64 {
    2.0 * (FRAME_RUN.min(n / 4 + 1) + n / (4 * FRAME_RUN) + 8) as f64 * f64::EPSILON
}

/// The mean squared deviation `sum / W` (`W = total`) where `bound` on the rounding of `sum`
/// keeps the RMSD within `MARGIN ε ρ` of the exact one (`ε` of the input's precision), else
/// `None`.
fn kept_msd(sum: f64, bound: f64, rho: f64, total: f64, eps: f64) -> Option<f64> {
    let (tau, m2, b) = (MARGIN * eps * rho, sum.max(0.0) / total, bound / total);
    (b.sqrt() <= tau || (m2 > 0.0 && b / m2.sqrt() <= tau)).then_some(m2)
}

/// Frames against one reference: which side the frames are, and the reference centred once.
pub(super) struct Frames<'a, T, const D: usize> {
    frames: PointBatch<'a, T>,
    reference: &'a [T],
    centred: Reference<D>,
    weights: Option<&'a [T]>,
    frame_is_source: bool,
}

impl<'a, T: Real, const D: usize> Frames<'a, T, D> {
    /// The one-pass way of this module where it applies: float32 items against one
    /// broadcast set, with weights shared by all or none.
    pub(super) fn of(batches: Batches<'a, T>, count: usize) -> Result<Option<Self>, Error> {
        let (source, target, weights) = batches;
        let shared = weights.is_none_or(|w| w.items == 1);
        if size_of::<T>() != 4 || count < 2 || !shared || (source.items == 1) == (target.items == 1)
        {
            return Ok(None);
        }
        let weights = weights.map(|w| w.data);
        super::validate_weights(weights, 0)?;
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
        super::align_item::<T, D>(s, t, self.weights, opts, i)
    }
}

/// Frames that took the two-pass way, counted since the process started ([`frame_fallbacks`]).
static FRAME_FALLBACKS: AtomicUsize = AtomicUsize::new(0);

/// How many frames aligned against one reference (float32 items against a broadcast set) took
/// the two-pass way instead of the one-pass sums, since the process started: a diagnostic for
/// benchmarks and tests (see the module docs).
pub fn frame_fallbacks() -> usize {
    FRAME_FALLBACKS.load(Ordering::Relaxed)
}

/// [`align_group`] for frames: one pass over each frame for its moments, the SVDs of all
/// their `H` at once, then each fit from its moments, or the two-pass way where the one-pass
/// sums cannot promise the bounds (see the module docs).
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

/// [`frames_group`] as a kernel, run at AVX2 at most (as the alignment groups).
pub(super) struct FramesGroup<'a, 'f, T: Real, const D: usize> {
    pub(super) f: &'a Frames<'f, T, D>,
    pub(super) first: usize,
    pub(super) out: &'a mut [Alignment<T, D>],
    pub(super) opts: AlignOptions,
}

impl<T: Real, const D: usize> Kernel for FramesGroup<'_, '_, T, D>
where
    Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    type Output = Result<(), Error>;
    const WIDEST: SimdLevel = SimdLevel::Avx2;

    #[inline(always)]
    fn run<S: Isa>(self) -> Self::Output {
        frames_group::<T, D>(self.f, self.first, self.out, self.opts)
    }
}

/// [`frames_group`] for the RMSD alone: the moments of each frame, then λ of all their `H`
/// at once by QCP ([`lambda_max`]) instead of their SVDs, each RMSD from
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
    let (lambda, err) = lambda_max(&h, upper);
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
    m: &FrameMoments<D>,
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

/// [`frames_rmsd_group`] as a kernel, run at AVX2 at most (as the alignment groups).
struct FramesRmsdGroup<'a, 'f, T: Real, const D: usize> {
    f: &'a Frames<'f, T, D>,
    first: usize,
    out: &'a mut [T],
}

impl<T: Real, const D: usize> Kernel for FramesRmsdGroup<'_, '_, T, D>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    type Output = Result<(), Error>;
    const WIDEST: SimdLevel = SimdLevel::Avx2;

    #[inline(always)]
    fn run<S: Isa>(self) -> Self::Output {
        frames_rmsd_group::<T, D>(self.f, self.first, self.out)
    }
}

/// The RMSD of float32 `frame` onto `reference` (or the other way round, the same value)
/// the way [`super::batch::rmsd`] takes each frame against one reference, one frame at a time in scalar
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
    let solved = lambda_max::<f64, D>(&m.h, (m.variance + f.centred.variance) * 0.5);
    frame_rmsd_or_align(&f, frame, &m, solved, 0)
}

/// The RMSD of each of `count` frames of `n` points against one reference, in parallel
/// jobs of whole groups.
pub(super) fn frames_rmsd<T: Real, const D: usize>(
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
            dispatch(FramesRmsdGroup {
                f,
                first: first + g * ALIGN_GROUP,
                out: slots,
            })?;
        }
        Ok(())
    };
    by_jobs(&mut out, n, ALIGN_GROUP, run).map_err(|_| first_error(D, n, batches, count))?;
    Ok(out)
}
