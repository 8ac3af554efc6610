//! Point-set alignment with known correspondences: rigid (Kabsch 1976), similarity
//! (Umeyama 1991) and affine least squares.
//!
//! Given source points `sᵢ`, target points `tᵢ` and weights `wᵢ ≥ 0`, [`align`] finds the
//! rotation `R`, translation `t` and scale `c` minimising
//!
//! ```text
//! E(R, t, c) = Σᵢ wᵢ ‖tᵢ − (c R sᵢ + t)‖²
//! ```
//!
//! so that `c R s + t ≈ target`. With centroids `s̄`, `t̄` and centred points `s'ᵢ`, `t'ᵢ`,
//! the optimal translation is `t = t̄ − c R s̄` and `R` maximises `tr(R H)` for the
//! cross-covariance `H = Σ wᵢ s'ᵢ t'ᵢᵀ` (Kabsch 1976; Umeyama 1991, eq. 37–40). With the
//! SVD `H = U Σ Vᵀ` in the rotation convention (det U = det V = +1, the sign of det H on the
//! smallest singular value) `R = V Uᵀ` is the optimal proper rotation: it is Umeyama's
//! `V S Uᵀ` with `S = diag(1, …, sign det H)` (eq. 39) without forming `S`. The optimal scale
//! is `c = tr(R H) / Σ wᵢ ‖s'ᵢ‖²` (eq. 42).
//!
//! Centroids, covariance and residuals are accumulated in f64 whatever the input precision,
//! in two passes (centroids first), so large offsets do not cancel. The RMSD is computed from
//! the residuals, not from `E₀ − 2 tr(RH)`, which cancels for good fits, and is exactly 0 for
//! identical inputs.
//!
//! Degenerate items never fail: `rank` is the number of singular values of `H` above
//! `d·ε·σ₁(H)` (ε of the input precision). `R` is unique for rank ≥ d − 1; below that the
//! optimal `R` closest to the identity is returned (the identity at rank 0, the shortest
//! rotation taking the one source direction onto the target one at rank 1 in 3D), and the
//! scale is 1 at rank 0.

mod affine;
pub mod batch;
mod frames;
mod items;
pub mod qcp;
mod sums;

use crate::decomp::{Decompose, Svd};
use crate::error::Error;
use crate::lane::Real;
use crate::mat::{Mat, Vector};

use affine::affine_item;
pub use affine::{align_affine, AffineAlignment};
#[cfg(target_arch = "x86_64")]
pub(crate) use sums::Avx;
use sums::{centroids, covariance, residual, source_variance, Centre};
pub(crate) use sums::{Block, BlockMath, P};

/// Which transformations [`align`] may use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AlignOptions {
    /// Fit a uniform scale (Umeyama's similarity transform) instead of fixing it to 1.
    pub scale: bool,
    /// Allow an improper orthogonal `R` (det −1) when it fits better.
    pub reflection: bool,
}

/// The transformation `x ↦ scale · rotation · x + translation` found by [`align`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Alignment<T, const D: usize> {
    /// Orthogonal; a proper rotation unless a reflection was allowed and fits better.
    pub rotation: Mat<T, D>,
    /// The translation `t`.
    pub translation: Vector<T, D>,
    /// The scale `c` (1 for rigid alignment).
    pub scale: T,
    /// `√(Σ wᵢ ‖rᵢ‖² / Σ wᵢ)` of the residuals after alignment.
    pub rmsd: T,
    /// Number of singular values of `H` above `d·ε·σ₁(H)`.
    pub rank: u32,
}

impl<T: Real, const D: usize> Alignment<T, D> {
    /// All zeros: a slot of a batch's output before its item is aligned.
    pub(crate) fn unset() -> Self {
        Alignment {
            rotation: Mat::zero(),
            translation: Vector::zero(),
            scale: T::splat(0.0),
            rmsd: T::splat(0.0),
            rank: 0,
        }
    }
}

/// `n` points of dimension `D`, flat and row-major, with optional weights: one item.
#[derive(Clone, Copy, Debug)]
pub struct Points<'a, T> {
    /// `n·D` coordinates.
    pub coords: &'a [T],
    /// `n` weights, or `None` for all ones.
    pub weights: Option<&'a [T]>,
}

#[inline(always)]
fn point<T: Real, const D: usize>(c: &[T], i: usize) -> Vector<f64, D> {
    Vector(core::array::from_fn(|k| c[i * D + k].to_f64()))
}

#[inline(always)]
fn weight<T: Real>(w: Option<&[T]>, i: usize) -> f64 {
    w.map_or(1.0, |w| w[i].to_f64())
}

/// Whether every value is finite: `x · 0` is ±0 for finite `x` and NaN otherwise, summed in
/// eight independent lanes so the loop vectorises (a search that stops at the first bad value
/// does not).
#[inline(always)]
fn all_finite<T: Real>(c: &[T]) -> bool {
    let mut acc = [T::splat(0.0); 8];
    let chunks = c.chunks_exact(8);
    let tail = chunks.remainder();
    for ch in chunks {
        for k in 0..8 {
            acc[k] += ch[k] * T::splat(0.0);
        }
    }
    for (k, &x) in tail.iter().enumerate() {
        acc[k] += x * T::splat(0.0);
    }
    acc.iter().all(|&a| a == T::splat(0.0))
}

/// Check one item's inputs: finite coordinates and weights, weights ≥ 0 and not all zero.
pub(crate) fn validate<T: Real>(
    source: &[T],
    target: &[T],
    weights: Option<&[T]>,
    d: usize,
    item: usize,
) -> Result<(), Error> {
    validate_coordinates(source, target, d, item)?;
    validate_weights(weights, item)
}

/// The coordinates part of [`validate`].
fn validate_coordinates<T: Real>(
    source: &[T],
    target: &[T],
    d: usize,
    item: usize,
) -> Result<(), Error> {
    for (name, c) in [("source", source), ("target", target)] {
        if all_finite(c) {
            continue;
        }
        if let Some(k) = c.iter().position(|x| !x.is_finite()) {
            return Err(Error::NonFinite {
                argument: name.into(),
                item,
                point: k / d,
            });
        }
    }
    Ok(())
}

/// The weights part of [`validate`]: finite, ≥ 0 and not all zero.
pub(crate) fn validate_weights<T: Real>(weights: Option<&[T]>, item: usize) -> Result<(), Error> {
    if let Some(w) = weights {
        if let Some(point) = w.iter().position(|x| !x.is_finite()) {
            return Err(Error::NonFinite {
                argument: "weights".into(),
                item,
                point,
            });
        }
        if let Some(point) = w.iter().position(|&x| x < T::splat(0.0)) {
            return Err(Error::NegativeWeight { item, point });
        }
        if w.iter().all(|&x| x == T::splat(0.0)) {
            return Err(Error::ZeroWeights { item });
        }
    }
    Ok(())
}

/// The optimal proper rotation for a rank-deficient `H = U Σ Vᵀ` that is closest to the
/// identity: the identity at rank 0; in 3D at rank 1 the shortest rotation with `R u₀ = v₀`.
fn degenerate_rotation<const D: usize>(u: &Mat<f64, D>, v: &Mat<f64, D>, rank: u32) -> Mat<f64, D> {
    if rank == 0 || D != 3 {
        return Mat::identity();
    }
    let a = Vector([u.0[0][0], u.0[1][0], u.0[2][0]]);
    let b = Vector([v.0[0][0], v.0[1][0], v.0[2][0]]);
    let half_turn = |x: Vector<f64, 3>| x.outer(x) * 2.0 - Mat::identity();
    // Two half turns, about the unit bisector m of x and y and then about y, compose to the
    // rotation about x × y by the angle between them: H_y H_m x = H_y y = y. Accurate while
    // m is long, i.e. for x and y at most a right angle apart.
    let shortest = |x: Vector<f64, 3>, y: Vector<f64, 3>| {
        let m = x + y;
        half_turn(y) * half_turn(m / m.norm())
    };
    let r = if a.dot(b) >= 0.0 {
        shortest(a, b)
    } else {
        // Nearly opposite: a half turn about an axis w ⟂ a takes a to −a exactly, then the
        // short rotation from −a to b. With w along a × b (made exactly orthogonal to a) the
        // product is the shortest rotation; an inaccurate w still gives R a = b, where
        // forming the bisector a + b directly would lose R a = b to cancellation.
        let c = a.cross(b);
        let w = c - a * c.dot(a);
        let w = if w.norm() > 1e-150 {
            w / w.norm()
        } else {
            any_orthogonal(a)
        };
        shortest(-a, b) * half_turn(w)
    };
    Mat(core::array::from_fn(|i| {
        core::array::from_fn(|j| r.0[i][j])
    }))
}

fn any_orthogonal(a: Vector<f64, 3>) -> Vector<f64, 3> {
    let w = if a[2].abs() < a[0].abs() {
        Vector([-a[1], a[0], 0.0])
    } else {
        Vector([0.0, -a[2], a[1]])
    };
    w / w.norm()
}

/// Align item `item`, whose weights are valid (its coordinates are checked by [`moments`]);
/// `rank` is measured in the precision of `T`. The point sums pick their instruction set
/// themselves.
pub(crate) fn align_item<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
    opts: AlignOptions,
    item: usize,
) -> Result<Alignment<T, D>, Error>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let m = moments::<T, D>(s, t, w, item)?;
    Ok(fit_from_moments::<T, D>(
        s,
        t,
        w,
        &m,
        &m.h.svd_rotations(),
        opts,
    ))
}

/// The weighted centroid of one point set as the nearest float `hi` and the exact rest
/// `lo`, as [`moments`] finds it (relative to the first point, so far from the origin it
/// keeps the spread's accuracy).
pub(crate) fn centre_of<const D: usize>(x: &[f32], w: Option<&[f32]>) -> ([f64; D], [f64; D]) {
    let (c, _, _) = centroids::<f32, D>(x, x, w);
    (c.hi.0, c.lo.0)
}

/// Centroids, total weight and cross-covariance of one item: everything before the SVD.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Moments<const D: usize> {
    cs: Centre<D>,
    ct: Centre<D>,
    total: f64,
    /// The cross-covariance `H`.
    pub(crate) h: Mat<f64, D>,
}

/// Bounds within which the sums of an item are computed without scaling: `H` and the total
/// weight inside them leave every product of centred values and weights far from overflow
/// and underflow. Outside (f64 coordinates beyond about 1e±45, extreme weights, or `H = 0`),
/// the item is recomputed from scaled copies ([`rescaled`]).
pub(crate) const SAFE_LOW: f64 =
    1.0 / (1u128 << 100) as f64 / (1u128 << 100) as f64 / (1u128 << 100) as f64;
pub(crate) const SAFE_HIGH: f64 = 1.0 / SAFE_LOW;

impl<const D: usize> Moments<D> {
    /// Whether `H` and the total weight lie in the safe range, from `σ₁ = ‖H‖₂` (NaN for a
    /// non-finite `H`): `max |Hᵢⱼ| ≤ σ₁ ≤ D · max |Hᵢⱼ|`, so `σ₁ ∈ [D · SAFE_LOW, SAFE_HIGH]`
    /// puts every entry's size in the range, without a pass over the entries.
    fn in_safe_range(&self, sigma1: f64) -> bool {
        let safe = SAFE_LOW..=SAFE_HIGH;
        (D as f64 * SAFE_LOW..=SAFE_HIGH).contains(&sigma1) && safe.contains(&self.total)
    }
}

/// The moments of item `item`, whose weights are valid. Its coordinates are validated on the
/// way: a NaN or an infinity makes the centroid sums non-finite, so the first pass over the
/// points doubles as the check, and only then are they searched for the culprit (finite
/// coordinates whose sums overflowed go on, as they would after a separate check).
#[inline(always)]
pub(crate) fn moments<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
    item: usize,
) -> Result<Moments<D>, Error> {
    let (cs, ct, total) = centroids::<T, D>(s, t, w);
    let offsets = cs.hi.0.iter().chain(&ct.hi.0);
    if !(offsets.chain([&total]).all(|x| x.is_finite())) {
        validate_coordinates(s, t, D, item)?;
    }
    let h = covariance::<T, D>(s, t, w, &cs, &ct, total);
    Ok(Moments { cs, ct, total, h })
}

/// The optimal `R`, the scale `c` in the units of the sums, the weighted residual sum and
/// the rank, from the moments and `svd = H.svd_rotations()`.
struct Solution<const D: usize> {
    r: Mat<f64, D>,
    c: f64,
    sum: f64,
    rank: u32,
}

/// The optimal `R` from `svd = H.svd_rotations()` and the rank of `H`.
#[inline(always)]
pub(crate) fn rotation_of<const D: usize>(
    svd: &Svd<f64, D>,
    rank: u32,
    opts: AlignOptions,
) -> Mat<f64, D> {
    let d = D as u32;
    if rank + 1 < d {
        degenerate_rotation(&svd.u, &svd.v, rank)
    } else if opts.reflection && rank == d && svd.s[D - 1] < 0.0 {
        // Improper fits better: flip the sign of the smallest singular direction (eq. 39 with
        // S = I instead of diag(1, …, −1)).
        let mut v = svd.v;
        for i in 0..D {
            v.0[i][D - 1] = -v.0[i][D - 1];
        }
        v * svd.u.transpose()
    } else {
        svd.v * svd.u.transpose()
    }
}

/// Solve one item (see [`Solution`]) whose source is in units `unit` times the target's (the
/// rigid scale in the sums' units); `eps` is the precision the rank is measured in. With
/// `scaled` (the sums of [`rescaled`]) the residual is left to the caller; otherwise the
/// flag says whether every sum stayed in the safe range (if not, the item is recomputed
/// scaled).
#[inline(always)]
fn solve<U: Real, const D: usize>(
    (s, t, w): (&[U], &[U], Option<&[U]>),
    m: &Moments<D>,
    svd: &Svd<f64, D>,
    opts: AlignOptions,
    (eps, unit, scaled): (f64, f64, bool),
) -> (Solution<D>, bool) {
    let rank = rank_of(eps, &svd.s);
    let r = rotation_of(svd, rank, opts);
    let (mut c, mut in_range) = (unit, true);
    if opts.scale && rank > 0 {
        let var = source_variance::<U, D>(s, w, &m.cs, m.total);
        in_range = (SAFE_LOW..=SAFE_HIGH).contains(&var);
        c = (r * m.h).trace() / var;
    }
    let sum = if scaled || !in_range {
        0.0
    } else {
        residual::<U, D>(s, t, w, &(r * c), (&m.cs, &m.ct), m.total)
    };
    in_range &= sum <= SAFE_HIGH;
    (Solution { r, c, sum, rank }, in_range)
}

/// The alignment of one item from its moments and `svd = H.svd_rotations()`: everything
/// after the SVD.
#[inline(always)]
pub(crate) fn fit_from_moments<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
    m: &Moments<D>,
    svd: &Svd<f64, D>,
    opts: AlignOptions,
) -> Alignment<T, D>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let cast = |x: f64| T::splat(x);
    if s == t {
        // Identical inputs: the identity is exact, not merely optimal to rounding.
        return Alignment {
            rotation: Mat::identity(),
            translation: Vector::zero(),
            scale: T::splat(1.0),
            rmsd: T::splat(0.0),
            rank: rank_of(T::epsilon().to_f64(), &svd.s),
        };
    }
    if !m.in_safe_range(svd.s[0]) {
        return rescaled::<T, D>(s, t, w, opts);
    }
    let eps = T::epsilon().to_f64();
    let (fit, in_range) = solve::<T, D>((s, t, w), m, svd, opts, (eps, 1.0, false));
    if !in_range {
        return rescaled::<T, D>(s, t, w, opts);
    }
    let tr = m.ct.centroid() - fit.r * m.cs.centroid() * fit.c;
    Alignment {
        rotation: Mat(fit.r.0.map(|row| row.map(cast))),
        translation: Vector(tr.0.map(cast)),
        scale: cast(fit.c),
        rmsd: cast((fit.sum / m.total).sqrt()),
        rank: fit.rank,
    }
}

/// `x · 2ᵏ` for `|k| ≤ 3000`, in three steps so that no factor leaves the normal range; it
/// rounds only where the result does.
fn ldexp(x: f64, k: i32) -> f64 {
    let pow2 = |e: i32| f64::from_bits(((e.clamp(-1022, 1023) + 1023) as u64) << 52);
    let third = k / 3;
    x * pow2(third) * pow2(third) * pow2(k - 2 * third)
}

/// The exponent `e` with `2ᵉ ≤ x < 2ᵉ⁺¹` of a positive finite `x`; 0 for 0.
fn exponent(x: f64) -> i32 {
    if x == 0.0 {
        return 0;
    }
    let (y, lift) = if x < f64::MIN_POSITIVE {
        (x * ldexp(1.0, 64), 64)
    } else {
        (x, 0)
    };
    ((y.to_bits() >> 52) & 0x7ff) as i32 - 1023 - lift
}

/// `(xᵢ − x₀) · 2⁻ᵉ` of each coordinate `xᵢ` of `c`, with `2ᵉ` the largest `|xᵢ − x₀|`
/// rounded down to a power of two (so the values lie in (−2, 2)) unless `e` is given, and
/// `(e, x₀)`; `e` is `None` where every point is `x₀`. Values beyond 2¹⁰²¹ are halved
/// before the difference, which could overflow otherwise.
fn scaled_copy<T: Real, const D: usize>(
    c: &[T],
    e: Option<i32>,
) -> (Vec<f64>, Option<i32>, Vector<f64, D>) {
    let origin: Vector<f64, D> = Vector(core::array::from_fn(|a| c[a].to_f64()));
    let halve = c.iter().any(|x| x.to_f64().abs() >= ldexp(1.0, 1021));
    let h = if halve { 0.5 } else { 1.0 };
    let diff = |i: usize| c[i].to_f64() * h - origin[i % D] * h;
    let e = e.or_else(|| {
        let m = (0..c.len()).map(|i| diff(i).abs()).fold(0.0, f64::max);
        (m > 0.0).then(|| exponent(m) + i32::from(halve))
    });
    let k = e.unwrap_or(0) - i32::from(halve);
    (
        (0..c.len()).map(|i| ldexp(diff(i), -k)).collect(),
        e,
        origin,
    )
}

/// [`fit_from_moments`] for an item whose sums leave the safe range (f64 coordinates beyond about
/// 1e±45, weights near the ends of the range): recomputed from copies of the centred source
/// and target each scaled by a power of two to values below 2, and weights to a largest
/// weight in [1, 2), all exact. Scaling source and target separately keeps both in range for
/// the rotation and scale whatever their ratio; the residual then takes both in the target's
/// units where the source is scaled to fit, otherwise in the larger set's units, where the
/// smaller one is negligible where it underflows.
#[cold]
#[inline(never)]
fn rescaled<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
    opts: AlignOptions,
) -> Alignment<T, D>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let w: Option<Vec<f64>> = w.map(|w| {
        let k = exponent(w.iter().map(|x| x.to_f64()).fold(0.0, f64::max));
        w.iter().map(|x| ldexp(x.to_f64(), -k)).collect()
    });
    let w = w.as_deref();
    let (ps, ea, s0) = scaled_copy::<T, D>(s, None);
    let (pt, eb, t0) = scaled_copy::<T, D>(t, None);
    // A set whose points all coincide is all zeros at any scale.
    let (a, b) = (ea.unwrap_or(0), eb.unwrap_or(0));
    let (cs, ct, total) = centroids::<f64, D>(&ps, &pt, w);
    let h = covariance::<f64, D>(&ps, &pt, w, &cs, &ct, total);
    let m = Moments { cs, ct, total, h };
    let svd = h.svd_rotations();
    let eps = T::epsilon().to_f64();
    let unit = ldexp(1.0, a - b);
    let (fit, _) = solve::<f64, D>((&ps, &pt, w), &m, &svd, opts, (eps, unit, true));
    // The scale in the caller's units: c_sc maps 2⁻ᵃ-scaled sources onto 2⁻ᵇ-scaled targets.
    let c = if opts.scale { ldexp(fit.c, b - a) } else { 1.0 };
    let rmsd = if opts.scale && fit.rank > 0 {
        // The optimal scale maps the source to at most the target's size (Cauchy–Schwarz),
        // so both sides of the residual are in the target's units, whatever the ratio of the
        // inputs' sizes (in the larger input's units the target could underflow).
        let sum = residual::<f64, D>(&ps, &pt, w, &(fit.r * fit.c), (&m.cs, &m.ct), total);
        ldexp((sum / total).sqrt(), b)
    } else {
        let big = ea.max(eb).unwrap_or(0);
        let (qs, _, _) = scaled_copy::<T, D>(s, Some(big));
        let (qt, _, _) = scaled_copy::<T, D>(t, Some(big));
        let (qcs, qct, qtotal) = centroids::<f64, D>(&qs, &qt, w);
        let sum = residual::<f64, D>(&qs, &qt, w, &(fit.r * c), (&qcs, &qct), qtotal);
        ldexp((sum / qtotal).sqrt(), big)
    };
    let centroid = |origin: Vector<f64, D>, centre: &Centre<D>, e: i32| {
        Vector(core::array::from_fn(|k| origin[k] + ldexp(centre.hi[k], e)))
    };
    let tr = centroid(t0, &m.ct, b) - fit.r * centroid(s0, &m.cs, a) * c;
    let cast = |x: f64| T::splat(x);
    Alignment {
        rotation: Mat(fit.r.0.map(|row| row.map(cast))),
        translation: Vector(tr.0.map(cast)),
        scale: cast(c),
        rmsd: cast(rmsd),
        rank: fit.rank,
    }
}

/// `√(Σ wᵢ ‖tᵢ − sᵢ‖² / Σ wᵢ)` without any superposition.
pub(crate) fn plain_rmsd<T: Real, const D: usize>(s: &[T], t: &[T], w: Option<&[T]>) -> T {
    let (sum, total) = sums::plain_residual::<T, D>(s, t, w);
    T::splat((sum / total).sqrt())
}

/// The number of singular values above `d·eps·σ₁`.
#[inline(always)]
pub(crate) fn rank_of<const D: usize>(eps: f64, s: &Vector<f64, D>) -> u32 {
    let tol = D as f64 * eps * s[0];
    s.0.iter().filter(|x| x.abs() > tol).count() as u32
}

/// Align `source` onto `target` (see the module docs): `c R source + t ≈ target`.
///
/// # Errors
/// [`Error::NoPoints`], [`Error::BufferLength`] when the two point sets (or the weights)
/// differ in length, and the value errors of the inputs: [`Error::NonFinite`],
/// [`Error::NegativeWeight`], [`Error::ZeroWeights`].
pub fn align<T: Real, const D: usize>(
    source: Points<'_, T>,
    target: &[T],
    opts: AlignOptions,
) -> Result<Alignment<T, D>, Error>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let s = source.coords;
    check_lengths::<T, D>(s, target, source.weights)?;
    validate_weights(source.weights, 0)?;
    align_item::<T, D>(s, target, source.weights, opts, 0)
}

pub(crate) fn check_lengths<T, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
) -> Result<(), Error> {
    if s.is_empty() {
        return Err(Error::NoPoints);
    }
    if !s.len().is_multiple_of(D) {
        return Err(Error::PartialItem {
            len: s.len(),
            item_len: D,
        });
    }
    if t.len() != s.len() {
        return Err(Error::BufferLength {
            buffer: "target".into(),
            expected: s.len(),
            got: t.len(),
        });
    }
    if let Some(w) = w {
        if w.len() != s.len() / D {
            return Err(Error::BufferLength {
                buffer: "weights".into(),
                expected: s.len() / D,
                got: w.len(),
            });
        }
    }
    Ok(())
}
