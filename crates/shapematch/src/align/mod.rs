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
mod sums;

use crate::decomp::{Decompose, Svd};
use crate::error::Error;
use crate::lane::Real;
use crate::mat::{Mat, Vector};

pub(crate) use affine::affine_item;
pub use affine::{align_affine, AffineAlignment};
pub(crate) use sums::residual;
use sums::{centroids, covariance, source_variance};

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
    let m = a + b;
    let r = if m.norm() > 1e-6 {
        // Two half turns, about the bisector m of a and b and then about b, compose to the
        // rotation about a × b by the angle between them: H_b H_m a = H_b b = b.
        half_turn(b) * half_turn(m / m.norm())
    } else {
        // b = −a: every optimal R is a half turn about an axis orthogonal to a, all equally
        // far from the identity; take a deterministic one.
        half_turn(any_orthogonal(a))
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
    Ok(finish::<T, D>(s, t, w, &m, &m.h.svd_rotations(), opts))
}

/// Centroids, total weight and cross-covariance of one item: everything before the SVD.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Moments<const D: usize> {
    cs: Vector<f64, D>,
    ct: Vector<f64, D>,
    total: f64,
    /// The cross-covariance `H`.
    pub(crate) h: Mat<f64, D>,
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
    if !(cs.0.iter().chain(&ct.0).all(|x| x.is_finite())) {
        validate_coordinates(s, t, D, item)?;
    }
    let h = covariance::<T, D>(s, t, w, cs, ct);
    Ok(Moments { cs, ct, total, h })
}

/// The alignment of one item from its moments and `svd = H.svd_rotations()`: everything
/// after the SVD.
#[inline(always)]
pub(crate) fn finish<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
    m: &Moments<D>,
    svd: &Svd<f64, D>,
    opts: AlignOptions,
) -> Alignment<T, D> {
    let cast = |x: f64| T::splat(x);
    let Moments { cs, ct, total, h } = *m;
    let rank = rank_of::<T, D>(&svd.s);
    if s == t {
        // Identical inputs: the identity is exact, not merely optimal to rounding.
        return Alignment {
            rotation: Mat::identity(),
            translation: Vector::zero(),
            scale: T::splat(1.0),
            rmsd: T::splat(0.0),
            rank,
        };
    }
    let d = D as u32;
    let r = if rank + 1 < d {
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
    };
    let mut c = 1.0;
    if opts.scale && rank > 0 {
        c = (r * h).trace() / source_variance::<T, D>(s, w, cs);
    }
    let tr = ct - r * cs * c;
    let sum = residual::<T, D>(s, t, w, &(r * c), tr);
    Alignment {
        rotation: Mat(r.0.map(|row| row.map(cast))),
        translation: Vector(tr.0.map(cast)),
        scale: cast(c),
        rmsd: cast((sum / total).sqrt()),
        rank,
    }
}

/// `√(Σ wᵢ ‖tᵢ − sᵢ‖² / Σ wᵢ)` without any superposition.
pub(crate) fn plain_rmsd<T: Real, const D: usize>(s: &[T], t: &[T], w: Option<&[T]>) -> T {
    let (sum, total) = sums::plain_residual::<T, D>(s, t, w);
    T::splat((sum / total).sqrt())
}

#[inline(always)]
fn rank_of<T: Real, const D: usize>(s: &Vector<f64, D>) -> u32 {
    let tol = D as f64 * T::epsilon().to_f64() * s[0];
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
