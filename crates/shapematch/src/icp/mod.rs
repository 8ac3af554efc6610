//! Registration without known correspondences: iterative closest points (Besl & McKay 1992;
//! point-to-plane after Chen & Medioni 1992, linearised as in Low 2004).
//!
//! [`icp`] finds the pose `x ↦ c R x + t` of a source point set on a [`Target`]: each
//! iteration pairs every moved source point with its nearest target point (a k-d tree built
//! once per target), keeps the pairs at most `max_distance` apart (the correspondences), and
//! solves for the pose that minimises their residuals: the weighted Kabsch/Umeyama fit of
//! [`mod@crate::align`] (point-to-point), or one Gauss–Newton step on the distances to the target
//! points' tangent planes (point-to-plane). They minimise the objective
//!
//! ```text
//! f(pose) = (1/n) Σᵢ min(ρ(rᵢ²), ρ(δ²))
//! ```
//!
//! over all `n` source points, `rᵢ` the residual to the nearest target point (its distance,
//! or its distance to that point's tangent plane) and `δ = max_distance`: a point without a
//! partner costs as much as one at the cut, so dropping points never pays. `ρ(s) = s`
//! without a kernel; with one, the iterations are reweighted least squares (weights
//! `ρ'(r²)`). Every point-to-point step decreases `f` (the fit for fixed pairs, then each
//! point's nearest partner, can only lower it, also under the kernels below); a
//! point-to-plane step, a linearisation, is halved while it raises `f` (see the `plane`
//! module). The kernels and their scales:
//!
//! * Huber, with threshold `k = δ/3` (the median spacing at the default `δ`):
//!   `ρ(s) = s` for `s ≤ k²`, `2k√s − k²` beyond; weight `min(1, k/r)`.
//! * Tukey's biweight, with `c = δ`: `ρ(s) = (c²/3)(1 − (1 − s/c²)³)`; weight `(1 − r²/c²)²`,
//!   which falls to zero exactly where pairs stop being correspondences.
//!
//! The iterations stop when `|Δf| ≤ tolerance · f` (or `Δf` is rounding: see
//! `Problem::rounding`), or after `max_iterations` steps. Everything runs on the points
//! times the power of two that brings the target's largest coordinate into [1, 2)
//! ([`Target::new`]), and the results are scaled back, exactly: the same bits at every
//! scale, and no squared distance overflows or underflows anywhere in f64's range. Point-to-point stops where the nearest partners
//! stop changing, often short of the pose on a sampled surface; before it counts as
//! converged, the line of its last updates is searched for a lower objective, and the
//! iterations go on from there (`Problem::carry_on`). Every start but a given `init` is a
//! guess, tens of degrees off: it first takes a coarse-to-fine schedule of cuts, from the
//! target's RMS radius down to `2δ` (`Problem::run`), so that the whole shape draws it
//! rather than the few points within `δ`. Several starts run in parallel (see [`Starts`]);
//! the lowest objective wins, ties to the lower index, and another start that ends more than
//! 5° away, within 1 % of the objective or within 3 standard errors of the per-point cost
//! differences (the points cannot tell the two apart), makes the result
//! [`Status::Ambiguous`].
//!
//! Everything is computed in f64. Queries run in parallel in fixed chunks, each into its own
//! slot, and every sum runs in one fixed order, so the result does not depend on the number
//! of threads. Four things make the exact searches cheaper without changing what they
//! find: the iterations take the source points in Morton order, so that consecutive queries
//! walk the same part of the tree from cache (the source's own order is restored in the
//! result); the target keeps its points in that order too, so that the partners read after
//! each search lie together in memory ([`Target::new`]); each search is bounded by the
//! distance to the point's partner under the previous pose or to the partner just found
//! for the point before it, whichever is nearer (the nearest is no farther), rather than by
//! the cut alone; and, where the cut makes a grid of cells a quarter of it wide hold few
//! cells (no more than one per 16 points; not at the default cut of 3 spacings), the grid
//! (`cells::Cells`) takes the far queries. A point without a partner within the cut there
//! that is farther than the cut plus a cell's reach from every occupied cell has none, and
//! is not searched; a search bounded by more than half a cell goes through the cells'
//! tight boxes of their points, nearest box first, instead of the k-d tree, whose cells
//! reach out from the surface towards a far query (half the search time of the first
//! iterations on 10⁵ surface points, a fifth of 30 point-to-point ones). Together they more than halve the time of
//! an iteration (measured in `benchmarks/README.md`).
//! The memory beyond the inputs: the target (see [`Target::new`]) and the cells; per source
//! point, its copy in order (8·D bytes) and its index (8), and 48 bytes of partners for each
//! start running at once.

mod cells;
mod driver;
mod iterate;
mod loss;
mod matching;
mod options;
mod plane;
mod point;
mod starts;
mod target;

use driver::{drive, registration_of, Run, Units, Watch};
use iterate::{Problem, MAX_CUT};
use loss::Loss;
use matching::Match;
use options::{check_finite, check_options, invalid};
pub use options::{IcpOptions, Kernel, Method, Pose, Registration, Starts, Status};
pub use target::{Search, Target, Tree, NORMAL_NEIGHBOURS};

use crate::decomp::Decompose;
use crate::error::Error;
use crate::lane::Real;
use crate::mat::{Mat, Vector};
use cells::Cells;
use std::sync::atomic::AtomicBool;
use std::sync::mpsc::channel;
use target::{as_points, scale_points, spatial_order, unit_of};

/// Register `source` (`n·D` row-major coordinates) onto `target` (see the module docs), from
/// `init` (or the identity rotation about the centroids) and the other `starts`:
/// [`icp_with_progress`] without a callback.
///
/// # Errors
/// As [`icp_with_progress`], but never [`Error::Interrupted`].
pub fn icp<T: Real, const D: usize>(
    source: &[T],
    target: &Target<D>,
    init: Option<Pose<D>>,
    starts: Starts<'_, D>,
    opts: &IcpOptions,
) -> Result<Registration<T, D>, Error>
where
    Tree<D>: Search<D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    icp_with_progress(source, target, init, starts, opts, |_| true)
}

/// [`icp`], reporting progress: `progress(k)`, on the calling thread while the starts run
/// on the pool, is told of the `k` starts that ended since its last call (0 while they
/// run): once as the first start begins, then at most every 50 ms, after an update or a
/// start's end. Returning `false` stops every start before its next update. The memory
/// beyond the module docs': about 300 bytes per start.
///
/// # Errors
/// [`Error::NoPoints`], [`Error::PartialItem`], [`Error::NonFinite`] for the source;
/// [`Error::InvalidParameter`] for options out of range, point-to-plane without normals or
/// with a scale, no starts, a default `max_distance` of a target whose points all coincide,
/// and a source too far from the target, for the target's size, to move in f64;
/// [`Error::OutOfMemory`] (starts too many to hold included); [`Error::Interrupted`] where
/// `progress` said stop.
pub fn icp_with_progress<T: Real, const D: usize>(
    source: &[T],
    target: &Target<D>,
    init: Option<Pose<D>>,
    starts: Starts<'_, D>,
    opts: &IcpOptions,
    progress: impl FnMut(usize) -> bool,
) -> Result<Registration<T, D>, Error>
where
    Tree<D>: Search<D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    check_options(opts, target)?;
    // Everything runs in the target's units (`Target::new`); the source takes the same
    // power of two, or, where a scale is fitted, its own.
    let unit = target.unit;
    let mut src = as_points::<T, D>(source, "source")?;
    let src_unit = if opts.scale { unit_of(&src) } else { unit };
    scale_points(&mut src, src_unit);
    if src.iter().flatten().any(|x| !x.is_finite()) {
        return Err(invalid(
            "source",
            "lies too far from the target, for the target's size, to be moved in f64",
        ));
    }
    let init = init.map(|p| Pose {
        rotation: p.rotation,
        translation: p.translation * unit,
        scale: p.scale * (unit / src_unit),
    });
    let max_distance = match opts.max_distance {
        Some(md) => (md * unit).min(MAX_CUT),
        None => {
            let spacing = target.spacing().ok_or_else(|| {
                invalid(
                    "max_distance",
                    "has no default: all target points coincide, so give one",
                )
            })?;
            3.0 * spacing
        }
    };
    let (poses, radius) = starts::poses(&src, target, init, starts, opts.scale)?;
    // The iterations take the source in spatial order: the same pairs, summed in that order.
    let order = spatial_order(&src)?;
    let mut sorted = crate::alloc::with_capacity(src.len())?;
    sorted.extend(order.iter().map(|&i| src[i]));
    let (events, rx) = channel();
    let watch = Watch {
        stop: AtomicBool::new(false),
        events,
    };
    let (lo, hi) = target::bounds(&target.points);
    let problem = Problem {
        source: &sorted,
        target,
        loss: Loss::new(opts.kernel, max_distance),
        opts,
        centre: starts::centre(&src),
        radius,
        cells: Cells::new(&target.points, max_distance),
        size2: (Vector(hi) - Vector(lo)).norm_squared(),
        watch: &watch,
    };
    let mut runs = crate::alloc::with_capacity(poses.len())?;
    runs.resize_with(poses.len(), || None);
    let best = drive(&problem, &poses, &mut runs, &rx, progress)?;
    let runs: Vec<Run<D>> = runs.into_iter().flatten().collect();
    let units = Units {
        unit,
        src_unit,
        max_distance: opts.max_distance.unwrap_or(max_distance / unit),
    };
    registration_of(&runs, best, &problem, &order, &units)
}

#[cfg(test)]
mod tests {
    use super::driver::angle_between;
    use super::loss::indistinct;
    use super::{Loss, Match};
    use crate::mat::Mat;

    fn matches(r2: impl Iterator<Item = f64>) -> Vec<Match> {
        r2.map(|r2| Match { j: 0, d2: r2, r2 }).collect()
    }

    #[test]
    fn indistinct_weighs_the_objectives_gap_against_its_standard_error() {
        let loss = Loss::new(None, 10.0);
        let n = 400;
        let a = matches((0..n).map(|_| 1.0));
        // Per-point differences ±1 about a mean of 0.02 (5 % of the objective): the standard
        // error is 1/√400 = 0.05, so the gap is 0.4 of it, and the points cannot tell the
        // two poses apart, though the objectives are more than 1 % apart.
        let spread = matches((0..n).map(|i| 1.02 + if i % 2 == 0 { 1.0 } else { -1.0 }));
        assert!(indistinct(&loss, &a, &spread));
        // The same mean gap on every point: no spread, so a real difference.
        let steady = matches((0..n).map(|_| 1.02));
        assert!(!indistinct(&loss, &a, &steady));
        // A gap of four standard errors.
        let far = matches((0..n).map(|i| 1.2 + if i % 2 == 0 { 1.0 } else { -1.0 }));
        assert!(!indistinct(&loss, &a, &far));
        // Points without a partner cost the cut's cost, 100 here: one lost point of 400 is a
        // gap of one standard error, every point lost a real difference.
        let lost = |count: usize| {
            let mut m = a.clone();
            m[..count].iter_mut().for_each(|m| m.d2 = 101.0);
            m
        };
        assert_eq!(loss.cap(), 100.0);
        assert!(indistinct(&loss, &a, &lost(1)));
        assert!(!indistinct(&loss, &a, &lost(n)));
    }

    #[test]
    fn angle_between_rotations_in_degrees_small_and_large() {
        let about_z = |deg: f64| {
            let (s, c) = deg.to_radians().sin_cos();
            Mat([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        };
        for deg in [1e-6, 0.5, 5.0, 90.0, 179.0] {
            let got = angle_between(&about_z(deg), &Mat::identity());
            assert!((got - deg).abs() <= 1e-9 * deg.max(1.0), "{deg}: {got}");
        }
        let a = about_z(30.0);
        assert!((angle_between(&(about_z(12.0) * a), &a) - 12.0).abs() < 1e-9);
    }
}
