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
//!
//! R comes from QCP: λ and the eigenvector that attains it ([`rotation_max`], with its own
//! error bound, kept below `MARGIN ε / 2`), the residual from λ; the SVD of a group's `H` is
//! computed only where a frame's QCP solution cannot promise the bounds ([`frame_fit`]).

use super::items::{first_error, set_lane, svd_lane, Batches, ALIGN_GROUP};
use super::qcp::{lambda_max, rotation_max};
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
    let trh = (rot * m.h).trace();
    let (c, m2) = kept_fit::<T, D>(m, r, opts, frame_is_source, n, (trh, 0.0), svd.s[0])?;
    Some(alignment_of(m, r, &rot, c, m2, rank, frame_is_source))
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
    /// `(E_x + E_r) / 2`, the bound on λ from above that QCP's Newton iteration starts at.
    fn upper(&self, r: &Reference<D>) -> f64 {
        (self.variance + r.variance) * 0.5
    }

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
/// The frames themselves are passed to each group's kernel apart (a job may be moving them).
pub(super) struct Frames<'a, T, const D: usize> {
    reference: &'a [T],
    centred: Reference<D>,
    weights: Option<&'a [T]>,
    frame_is_source: bool,
}

impl<'a, T: Real, const D: usize> Frames<'a, T, D> {
    /// Whether the one-pass way of this module applies: float32 items against one broadcast
    /// set, with weights shared by all or none.
    pub(super) fn apply(batches: Batches<'_, T>, count: usize) -> bool {
        let (source, target, weights) = batches;
        let shared = weights.is_none_or(|w| w.items == 1);
        size_of::<T>() == 4 && count >= 2 && shared && (source.items == 1) != (target.items == 1)
    }

    /// The one-pass way where it [applies](Self::apply), and the frames' values.
    pub(super) fn of(
        batches: Batches<'a, T>,
        count: usize,
    ) -> Result<Option<(Self, &'a [T])>, Error> {
        if !Self::apply(batches, count) {
            return Ok(None);
        }
        let (source, target, weights) = batches;
        let frame_is_source = target.items == 1;
        let (frames, reference) = if frame_is_source {
            (source, target.data)
        } else {
            (target, source.data)
        };
        let f = Self::against(reference, weights.map(|w| w.data), frame_is_source)?;
        Ok(Some((f, frames.data)))
    }

    /// Frames against `reference`, the weights (one per point or none) checked.
    pub(super) fn against(
        reference: &'a [T],
        weights: Option<&'a [T]>,
        frame_is_source: bool,
    ) -> Result<Self, Error> {
        super::validate_weights(weights, 0)?;
        Ok(Frames {
            reference,
            centred: Reference::new(reference, weights)?,
            weights,
            frame_is_source,
        })
    }

    /// One frame against `reference`, and its moments: the scalar references' start.
    fn one(
        frame: &'a [T],
        reference: &'a [T],
        weights: Option<&'a [T]>,
        frame_is_source: bool,
    ) -> Result<(Self, FrameMoments<D>), Error> {
        let f = Self::against(reference, weights, frame_is_source)?;
        let m = frame_moments::<T, D>(frame, weights, &f.centred, frame_is_source);
        Ok((f, m))
    }
}

impl<T: Real, const D: usize> Frames<'_, T, D> {
    /// The moments of the frames of `group` (one group at most, frame after frame) and,
    /// lane by lane, their `H` and QCP's upper bound on λ (the identity and 0 in unused
    /// lanes).
    #[inline(always)]
    fn group_moments(&self, group: &[T]) -> GroupMoments<D> {
        let mut moments = [None; ALIGN_GROUP];
        let mut h = Mat::<<f64 as Real>::Wide, D>::identity();
        let mut upper = <f64 as Real>::Wide::splat(0.0);
        let frames = group.chunks_exact(self.reference.len());
        for (l, (x, slot)) in frames.zip(&mut moments).enumerate() {
            let m = frame_moments::<T, D>(x, self.weights, &self.centred, self.frame_is_source);
            set_lane(&mut h, l, &m.h);
            upper.set_lane(l, m.upper(&self.centred));
            *slot = Some(m);
        }
        (moments, h, upper)
    }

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

/// A group's moments, frame by frame, and their `H` and λ's upper bounds in lanes.
type GroupMoments<const D: usize> = (
    [Option<FrameMoments<D>>; ALIGN_GROUP],
    Mat<<f64 as Real>::Wide, D>,
    <f64 as Real>::Wide,
);

/// Frames that took the two-pass way, counted since the process started ([`frame_fallbacks`]).
static FRAME_FALLBACKS: AtomicUsize = AtomicUsize::new(0);

/// How many frames aligned against one reference (float32 items against a broadcast set) took
/// the two-pass way instead of the one-pass sums, since the process started: a diagnostic for
/// benchmarks and tests (see the module docs).
pub fn frame_fallbacks() -> usize {
    FRAME_FALLBACKS.load(Ordering::Relaxed)
}

/// [`align_group`] for frames: one pass over each frame for its moments, λ and its rotation
/// of all their `H` at once by QCP ([`lambda_max`], [`rotation_max`]), then each fit from
/// those ([`frame_fit_qcp`]); the SVDs of the group's `H` only where one of them cannot
/// promise the bounds ([`frame_fit`]), and the two-pass way where that cannot either.
#[inline(always)]
fn frames_group<T: Real, const D: usize>(
    f: &Frames<'_, T, D>,
    group: &[T],
    first: usize,
    out: &mut [Alignment<T, D>],
    opts: AlignOptions,
) -> Result<(), Error>
where
    Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    let per = f.reference.len();
    let (moments, h, upper) = f.group_moments(group);
    let (lambda, err) = lambda_max(&h, upper);
    let (rot, bound) = rotation_max(&h, lambda, err);
    let mut svd = None;
    for (l, slot) in out.iter_mut().enumerate() {
        let m = moments[l].as_ref().expect("moments of every frame");
        let x = &group[l * per..][..per];
        let qcp = Qcp {
            lambda: lambda.lane(l),
            err: err.lane(l),
            rotation: Mat(core::array::from_fn(|i| {
                core::array::from_fn(|j| rot.0[i][j].lane(l))
            })),
            bound: bound.lane(l),
        };
        let svd = || svd_lane(svd.get_or_insert_with(|| h.svd_rotations()), l);
        *slot = frame_align(f, x, m, &qcp, svd, opts, first + l)?;
    }
    Ok(())
}

/// QCP's solution for one frame: λ with its error bound, and the rotation attaining it with
/// the bound on its error.
struct Qcp<const D: usize> {
    lambda: f64,
    err: f64,
    rotation: Mat<f64, D>,
    bound: f64,
}

/// The alignment of frame `x` (item `i`) from its moments: from QCP's solution where that
/// promises the bounds, else from the SVD of its `H` (`svd`, computed only then), else the
/// two-pass way (and always for a frame identical to the reference, whose RMSD is then 0).
fn frame_align<T: Real, const D: usize>(
    f: &Frames<'_, T, D>,
    x: &[T],
    m: &FrameMoments<D>,
    qcp: &Qcp<D>,
    svd: impl FnOnce() -> Svd<f64, D>,
    opts: AlignOptions,
    i: usize,
) -> Result<Alignment<T, D>, Error>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let n = x.len() / D;
    let fit = (x != f.reference)
        .then(|| {
            frame_fit_qcp::<T, D>(m, &f.centred, qcp, opts, f.frame_is_source, n)
                .or_else(|| frame_fit::<T, D>(m, &f.centred, &svd(), opts, f.frame_is_source, n))
        })
        .flatten();
    match fit {
        Some(fit) => Ok(fit),
        None => f.two_pass(x, opts, i),
    }
}

/// The alignment of a frame of `n` points from its moments and QCP's solution, or `None`
/// where that cannot promise the bounds: where the rotation's own bound exceeds `MARGIN ε/2`
/// (κ ≥ 1/2, so that this stays within `MARGIN εκ`), where `H`'s rank is not certainly
/// full (`|det H|` against `σ_d > d ε σ₁`, with `σ₁ ≤ ‖H‖_F` and the product of the
/// others at most `(‖H‖²_F / (d − 1))^((d − 1)/2)`), where a reflection is allowed and
/// `det H < 0`, and where [`frame_fit`] itself would not keep the fit (`σ₁ ≥ ‖H‖_F / √d`
/// standing in for the SVD's). The residual is `E_t − 2cλ + c² E_s`, λ's error added to
/// its bound as in [`frame_rmsd`].
#[inline(always)]
fn frame_fit_qcp<T: Real, const D: usize>(
    m: &FrameMoments<D>,
    r: &Reference<D>,
    qcp: &Qcp<D>,
    opts: AlignOptions,
    frame_is_source: bool,
    n: usize,
) -> Option<Alignment<T, D>> {
    let eps = T::epsilon().to_f64();
    if !(m.usable() && m.variance > 0.0 && qcp.err.is_finite()) || qcp.bound > 0.5 * MARGIN * eps {
        return None;
    }
    let frob2 = m.h.0.iter().flatten().map(|x| x * x).sum::<f64>();
    let abs_sum = m.h.0.iter().flatten().map(|x| x.abs()).sum::<f64>();
    let g = |i: usize, j: usize| m.h.0[i][j];
    // The plain cofactor expansion: the sums are in the safe range (`usable`).
    let (det, others) = if D == 2 {
        (g(0, 0) * g(1, 1) - g(0, 1) * g(1, 0), frob2.sqrt())
    } else {
        let minor = |a: usize, b: usize| g(1, a) * g(2, b) - g(1, b) * g(2, a);
        let det = g(0, 0) * minor(1, 2) - g(0, 1) * minor(0, 2) + g(0, 2) * minor(0, 1);
        (det, frob2 * 0.5)
    };
    let det_err = 16.0 * f64::EPSILON * abs_sum.powi(D as i32);
    let d = D as f64;
    if det.abs() - det_err <= d * eps * frob2.sqrt() * others || (opts.reflection && det < 0.0) {
        return None;
    }
    let trace = (qcp.lambda, qcp.err);
    let (c, m2) = kept_fit::<T, D>(m, r, opts, frame_is_source, n, trace, (frob2 / d).sqrt())?;
    Some(alignment_of(
        m,
        r,
        &qcp.rotation,
        c,
        m2,
        D as u32,
        frame_is_source,
    ))
}

/// The scale and the mean squared deviation of a fit whose `tr(R H)` is `trace` (within
/// `err`), or `None` where the one-pass sums cannot promise the bounds (module docs):
/// the residual `E_t − 2c tr(RH) + c² E_s` and its rounding, `H`'s rounding against
/// `MARGIN ε σ₁` (`sigma1` at most `H`'s largest singular value) and `E_s`'s against
/// `MARGIN ε E_s`.
fn kept_fit<T: Real, const D: usize>(
    m: &FrameMoments<D>,
    r: &Reference<D>,
    opts: AlignOptions,
    frame_is_source: bool,
    n: usize,
    (trace, err): (f64, f64),
    sigma1: f64,
) -> Option<(f64, f64)> {
    let eps = T::epsilon().to_f64();
    let (var_s, var_t, raw_s, raw_t) = if frame_is_source {
        (m.variance, r.variance, m.squares, r.variance)
    } else {
        (r.variance, m.variance, r.variance, m.squares)
    };
    let c = if opts.scale { trace / var_s } else { 1.0 };
    let sum = var_t - 2.0 * c * trace + c * c * var_s;
    let gamma = gamma(n);
    let dh = gamma * (raw_s * raw_t).sqrt();
    let bound = gamma * (raw_t + c * c * raw_s) + 2.0 * c.abs() * (D as f64 * dh + err);
    let rho = (var_t.max(c * c * var_s) / r.total).sqrt();
    let fit_ok = dh <= MARGIN * eps * sigma1 && gamma * raw_s <= MARGIN * eps * var_s;
    let m2 =
        kept_msd(sum, bound, rho, r.total, eps).filter(|_| fit_ok && c > 0.0 && c.is_finite())?;
    Some((c, m2))
}

/// The alignment with rotation `rot`, scale `c` and mean squared deviation `m2`: the
/// translation from the two centroids, every value in the input's precision.
fn alignment_of<T: Real, const D: usize>(
    m: &FrameMoments<D>,
    r: &Reference<D>,
    rot: &Mat<f64, D>,
    c: f64,
    m2: f64,
    rank: u32,
    frame_is_source: bool,
) -> Alignment<T, D> {
    let (cs, ct) = if frame_is_source {
        (m.mean, r.centre.centroid())
    } else {
        (r.centre.centroid(), m.mean)
    };
    let tr = ct - *rot * cs * c;
    let cast = |x: f64| T::splat(x);
    Alignment {
        rotation: Mat(rot.0.map(|row| row.map(cast))),
        translation: Vector(tr.0.map(cast)),
        scale: cast(c),
        rmsd: cast(m2.sqrt()),
        rank,
    }
}

/// [`frames_group`] as a kernel, run at AVX2 at most (as the alignment groups): `group`
/// holds the frames `first ..` that `out` is for.
pub(super) struct FramesGroup<'a, 'f, T: Real, const D: usize> {
    pub(super) f: &'a Frames<'f, T, D>,
    pub(super) group: &'a [T],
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
        frames_group::<T, D>(self.f, self.group, self.first, self.out, self.opts)
    }
}

/// [`frames_group`] for the RMSD alone: the moments of each frame, then λ of all their `H`
/// at once by QCP ([`lambda_max`]) instead of their SVDs, each RMSD from
/// `E_x + E_r − 2λ`, or the two-pass way where that cannot promise the bound.
#[inline(always)]
fn frames_rmsd_group<T: Real, const D: usize>(
    f: &Frames<'_, T, D>,
    group: &[T],
    first: usize,
    out: &mut [T],
) -> Result<(), Error>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let per = f.reference.len();
    let (moments, h, upper) = f.group_moments(group);
    let (lambda, err) = lambda_max(&h, upper);
    for (l, slot) in out.iter_mut().enumerate() {
        let m = moments[l].as_ref().expect("moments of every frame");
        let x = &group[l * per..][..per];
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
    group: &'a [T],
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
        frames_rmsd_group::<T, D>(self.f, self.group, self.first, self.out)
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
    let (f, m) = Frames::one(frame, reference, weights, frame_is_source)?;
    let solved = lambda_max::<f64, D>(&m.h, m.upper(&f.centred));
    frame_rmsd_or_align(&f, frame, &m, solved, 0)
}

/// The alignment of float32 `frame` onto `reference` (or `reference` onto `frame`) the way
/// [`super::batch::align`] takes each frame against one reference, one frame at a time in
/// scalar arithmetic: the reference that every lane of that batch reproduces bit for bit.
pub fn frame_align_reference<T: Real, const D: usize>(
    frame: &[T],
    reference: &[T],
    weights: Option<&[T]>,
    opts: AlignOptions,
    frame_is_source: bool,
) -> Result<Alignment<T, D>, Error>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let (f, m) = Frames::one(frame, reference, weights, frame_is_source)?;
    let (lambda, err) = lambda_max::<f64, D>(&m.h, m.upper(&f.centred));
    let (rotation, bound) = rotation_max::<f64, D>(&m.h, lambda, err);
    let qcp = Qcp {
        lambda,
        err,
        rotation,
        bound,
    };
    frame_align(&f, frame, &m, &qcp, || m.h.svd_rotations(), opts, 0)
}

/// The RMSD of each of `count` frames of `n` points against one reference, in parallel
/// jobs of whole groups.
pub(super) fn frames_rmsd<T: Real, const D: usize>(
    f: &Frames<'_, T, D>,
    frames: &[T],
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
            let first = first + g * ALIGN_GROUP;
            dispatch(FramesRmsdGroup {
                f,
                group: &frames[first * n * D..][..slots.len() * n * D],
                first,
                out: slots,
            })?;
        }
        Ok(())
    };
    by_jobs(&mut out, n, ALIGN_GROUP, run).map_err(|_| first_error(D, n, batches, count))?;
    Ok(out)
}
