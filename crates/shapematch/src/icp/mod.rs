//! Registration without known correspondences: iterative closest points (Besl & McKay 1992;
//! point-to-plane after Chen & Medioni 1992, linearised as in Low 2004).
//!
//! [`icp`] finds the pose `x ↦ c R x + t` of a source point set on a [`Target`]: each
//! iteration pairs every moved source point with its nearest target point (a k-d tree built
//! once per target), keeps the pairs at most `max_distance` apart (the correspondences), and
//! solves for the pose that minimises their residuals: the weighted Kabsch/Umeyama fit of
//! [`crate::align`] (point-to-point), or one Gauss–Newton step on the distances to the target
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
//! (`target::Cells`) takes the far queries. A point without a partner within the cut there
//! that is farther than the cut plus a cell's reach from every occupied cell has none, and
//! is not searched; a search bounded by more than half a cell goes through the cells'
//! tight boxes of their points, nearest box first, instead of the k-d tree, whose cells
//! reach out from the surface towards a far query (half the search time of the first
//! iterations on 10⁵ surface points, a fifth of 30 point-to-point ones). Together they take
//! the mean of 30 such iterations from 126-131 ms to 51-56 ms on one core
//! (`benchmarks/README.md`).
//! The memory beyond the inputs: the target (see [`Target::new`]) and the cells; per source
//! point, its copy in order (8·D bytes) and its index (8), and 48 bytes of partners for each
//! start running at once.

mod plane;
mod starts;
mod target;

pub use target::{Search, Target, Tree, NORMAL_NEIGHBOURS};

use crate::align::{align_item, AlignOptions};
use crate::decomp::Decompose;
use crate::error::Error;
use crate::lane::Real;
use crate::mat::{Mat, Vector};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::{Mutex, PoisonError};
use std::time::Instant;
use target::{as_points, scale_points, spatial_order, unit_of, Cells, CHUNK, SLACK};

/// What the residuals measure.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Method {
    /// The distance to the nearest target point.
    #[default]
    Point,
    /// The distance to the nearest target point's tangent plane (needs the target's normals).
    Plane,
}

/// A robust loss on the residuals (see the module docs for their scales).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// Huber's loss, quadratic to `max_distance / 3` and linear beyond.
    Huber,
    /// Tukey's biweight, flat from `max_distance` on.
    Tukey,
}

/// Options of [`icp`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IcpOptions {
    /// Point-to-point or point-to-plane residuals.
    pub method: Method,
    /// Also fit a uniform scale (point-to-point only).
    pub scale: bool,
    /// Pairs farther apart are not correspondences; `None` for 3× the target's median
    /// nearest-neighbour spacing.
    pub max_distance: Option<f64>,
    /// A robust loss, or `None` for least squares.
    pub kernel: Option<Kernel>,
    /// At most this many pose updates per start at `max_distance` (a guessed start first
    /// takes up to 10 at each coarser cut of its schedule, counted apart, in
    /// [`Registration::coarse_iterations`]).
    pub max_iterations: usize,
    /// Stop when the objective changes by at most this fraction of itself.
    pub tolerance: f64,
}

impl Default for IcpOptions {
    fn default() -> Self {
        IcpOptions {
            method: Method::Point,
            scale: false,
            max_distance: None,
            kernel: None,
            max_iterations: 30,
            tolerance: 1e-6,
        }
    }
}

/// The similarity transform `x ↦ scale · rotation · x + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose<const D: usize> {
    /// A proper rotation.
    pub rotation: Mat<f64, D>,
    /// The translation.
    pub translation: Vector<f64, D>,
    /// The scale, positive.
    pub scale: f64,
}

impl<const D: usize> Pose<D> {
    /// The identity.
    pub fn identity() -> Self {
        Pose {
            rotation: Mat::identity(),
            translation: Vector::zero(),
            scale: 1.0,
        }
    }

    #[inline(always)]
    fn apply(&self, x: &[f64; D]) -> Vector<f64, D> {
        self.rotation * Vector(*x) * self.scale + self.translation
    }
}

/// Where the iterations start.
#[derive(Clone, Copy, Debug)]
pub enum Starts<'a, const D: usize> {
    /// Up to this many (at least 1): the initial pose (or the identity rotation about the
    /// centroids), then the principal-axes frames (every proper rotation taking the
    /// source's principal axes onto the target's, axes in their order first: 4 sign
    /// combinations; where two of the target's variances are within 10 % of each other,
    /// those 4 turned about the distinct axis by each multiple of 11.25° up to 168.75°, in
    /// bit-reversed order, 60 more; then the 20 that permute the axes; 2, 30 and 2 in 2D),
    /// then seeded random rotations, all but the first about the centroids. Centroids and
    /// axes are those of each set's crowded points: outliers, whose 6th-nearest neighbour is
    /// beyond 3× the median such distance, do not count. A larger count only adds starts.
    Count(usize),
    /// These rotations, each about the centroids (source centroid onto target centroid).
    Rotations(&'a [Mat<f64, D>]),
}

/// How a registration ended: why the winning start stopped, or that another start's pose
/// is as good.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    /// The objective's relative change fell to the tolerance, at the pose returned.
    Converged,
    /// `max_iterations` updates were made (none for 0) before the change fell to the
    /// tolerance.
    MaxIterations,
    /// Point-to-plane steps settled (the change fell to the tolerance) at a pose whose
    /// objective is above that of an earlier pose by more than the tolerance: the linearised
    /// step cycles there, and the earlier, better pose is returned.
    Stalled,
    /// Another start ended more than 5° away, within 1 % of the objective or within 3
    /// standard errors of the per-point cost differences.
    Ambiguous,
    /// Too few correspondences (fewer than `d + 1`) to fit a pose.
    NoOverlap,
    /// The correspondences do not determine a pose: the kernel's weights all vanish, or
    /// point-to-plane's normals leave every direction unconstrained.
    Degenerate,
}

impl Status {
    /// The status as the Python layer names it.
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Converged => "converged",
            Status::MaxIterations => "max_iterations",
            Status::Stalled => "stalled",
            Status::Ambiguous => "ambiguous",
            Status::NoOverlap => "no_overlap",
            Status::Degenerate => "degenerate",
        }
    }
}

/// The result of [`icp`]: the winning start's final pose and its correspondences.
#[derive(Clone, Debug, PartialEq)]
pub struct Registration<T, const D: usize> {
    /// A proper rotation.
    pub rotation: Mat<T, D>,
    /// The translation.
    pub translation: Vector<T, D>,
    /// The scale (1 unless fitted).
    pub scale: T,
    /// `√(Σ wᵢ dᵢ² / Σ wᵢ)` over the final correspondences, `dᵢ` their distances and `wᵢ`
    /// the kernel's weights (1 without one); NaN without correspondences.
    pub rmsd: T,
    /// `√(Σ dᵢ² / m)` over the `m` final correspondences; NaN without any.
    pub inlier_rmse: T,
    /// The fraction of source points with a partner.
    pub fitness: T,
    /// The objective `f` at the final pose (see the module docs).
    pub objective: T,
    /// Each source point's partner in the target, or −1.
    pub correspondences: Vec<i64>,
    /// Pose updates the winning start made at `max_distance` (at most `max_iterations`).
    pub iterations: usize,
    /// Pose updates the winning start made at the coarser cuts of its schedule before
    /// (none for a given `init`).
    pub coarse_iterations: usize,
    /// Whether the winning start met the tolerance.
    pub converged: bool,
    /// How the registration ended.
    pub status: Status,
    /// Index of the winning start.
    pub start: usize,
    /// The `max_distance` used.
    pub max_distance: T,
}

/// Updates at most, and the relative change of the objective that ends a stage, at each
/// coarse cut of a guessed start's schedule (see [`Problem::run`]).
const COARSE_ITERATIONS: usize = 10;
const COARSE_TOLERANCE: f64 = 1e-3;
/// Coarse cuts at most, the coarsest first: they draw a start in from afar, which cuts
/// finer than `2⁻²⁴` of the radius, below any sampling's spacing, do not (a tiny
/// `max_distance` would otherwise make hundreds, each a few updates).
const COARSE_STAGES: usize = 24;
/// The largest cut, in the target's units (its largest coordinate in [1, 2)): any larger
/// pairs as much, and its square and the kernels' costs stay finite.
const MAX_CUT: f64 = 1e100;
/// Seconds at least between two calls of the progress callback (the first comes at once).
const REPORT_EVERY: f64 = 0.05;

/// Angle beyond which two starts' rotations count as different poses.
const AMBIGUOUS_DEGREES: f64 = 5.0;
/// Relative objective difference within which two starts count as equally good.
const AMBIGUOUS_OBJECTIVE: f64 = 0.01;
/// Standard errors of the per-point cost differences within which two starts' objectives
/// count as equally good (see [`indistinct`]).
const AMBIGUOUS_STANDARD_ERRORS: f64 = 3.0;

/// The robust loss `ρ` of squared residuals, cut at `max_distance`.
#[derive(Clone, Copy, Debug)]
struct Loss {
    kernel: Option<Kernel>,
    /// `max_distance` and its square (0 where it underflows: only coincident points pair).
    cut: f64,
    cut2: f64,
    /// The kernel's scale squared (Huber's `k²`, Tukey's `c²`).
    k2: f64,
}

impl Loss {
    fn new(kernel: Option<Kernel>, max_distance: f64) -> Self {
        let k = match kernel {
            Some(Kernel::Huber) => max_distance / 3.0,
            _ => max_distance,
        };
        Loss {
            kernel,
            cut: max_distance,
            cut2: max_distance * max_distance,
            k2: k * k,
        }
    }

    /// `ρ(s)` for a squared residual `s ≤ cut2`.
    #[inline(always)]
    fn rho(&self, s: f64) -> f64 {
        match self.kernel {
            None => s,
            Some(Kernel::Huber) if s <= self.k2 => s,
            Some(Kernel::Huber) => 2.0 * (self.k2 * s).sqrt() - self.k2,
            Some(Kernel::Tukey) => {
                let u = 1.0 - (s / self.k2).min(1.0);
                self.k2 / 3.0 * (1.0 - u * u * u)
            }
        }
    }

    /// The cost of a point without a partner.
    fn cap(&self) -> f64 {
        self.rho(self.cut2)
    }

    /// The reweighting `ρ'(s)`.
    #[inline(always)]
    fn weight(&self, s: f64) -> f64 {
        match self.kernel {
            None => 1.0,
            Some(Kernel::Huber) if s <= self.k2 => 1.0,
            Some(Kernel::Huber) => (self.k2 / s).sqrt(),
            Some(Kernel::Tukey) => {
                let u = 1.0 - (s / self.k2).min(1.0);
                u * u
            }
        }
    }
}

/// A source point's nearest target point: its index, squared distance, and the squared
/// residual the objective takes (the distance, or the distance to the tangent plane).
#[derive(Clone, Copy, Debug, Default)]
struct Match {
    j: u32,
    d2: f64,
    r2: f64,
}

/// The nearest target point of `y` within `√cut2` and its squared distance. `near` are
/// target points likely near it (the point's partner under a nearby pose, the partner just
/// found for the source point before it in spatial order): the nearest is no farther than
/// either, so where one is within the cut the search skips every cell beyond it. Otherwise
/// the grid of occupied cells may prove that there is no partner before the search bounded
/// by the cut. Where the bound is more than half a grid cell, the search goes through the
/// grid's tight boxes rather than the k-d tree (see [`Cells`]); `scratch` is its buffer.
#[inline(always)]
fn nearest<const D: usize>(
    tgt: &Target<D>,
    cells: Option<&Cells<D>>,
    y: &Vector<f64, D>,
    near: [Option<u32>; 2],
    cut2: f64,
    scratch: &mut Vec<(f64, u32)>,
) -> Option<(u32, f64)>
where
    Tree<D>: Search<D>,
{
    let d2 = |j: u32| (*y - Vector(tgt.points[j as usize])).norm_squared();
    let bound = near
        .into_iter()
        .flatten()
        .map(d2)
        .fold(f64::INFINITY, f64::min)
        * (1.0 + SLACK);
    if bound >= cut2 && cells.is_some_and(|c| c.clear(&y.0, cut2)) {
        return None;
    }
    let bound = bound.min(cut2);
    match cells {
        Some(c) if bound > c.far2 => c.nearest_within(&tgt.points, &y.0, bound, scratch),
        _ => {
            let (_, j) = tgt.tree.nearest_within(&y.0, bound)?;
            Some((j, d2(j)))
        }
    }
}

/// One start's end.
struct Run<const D: usize> {
    pose: Pose<D>,
    objective: f64,
    /// The pairs at `pose` (kept for the best start only, once it has ended).
    matches: Vec<Match>,
    pairs: usize,
    iterations: usize,
    coarse: usize,
    converged: bool,
    status: Status,
}

impl<const D: usize> Run<D> {
    /// Whether the start ended with a pose fitted to enough pairs.
    fn fitted(&self) -> bool {
        !matches!(self.status, Status::NoOverlap | Status::Degenerate)
    }

    /// The order of the starts: those with a fit first, then the lowest objective, then
    /// the lowest index (`k`, this start's).
    fn rank(&self, k: usize) -> (bool, f64, usize) {
        (!self.fitted(), self.objective, k)
    }
}

/// Whether the rank `a` comes before `b` (see [`Run::rank`]).
fn before(a: (bool, f64, usize), b: (bool, f64, usize)) -> bool {
    a.0.cmp(&b.0)
        .then(a.1.total_cmp(&b.1))
        .then(a.2.cmp(&b.2))
        .is_lt()
}

/// What the starts tell the calling thread, which reports progress while they run.
enum Event {
    /// A pose update (or a start beginning).
    Update,
    /// A start ended.
    Finished,
    /// Every start has ended (or the work stopped).
    Done,
}

/// Shared by the starts: whether the caller asked to stop, and where to tell it of events.
struct Watch {
    stop: AtomicBool,
    events: Sender<Event>,
}

impl Watch {
    /// [`Error::Interrupted`] once the caller has asked to stop; otherwise tell it of `event`.
    fn tick(&self, event: Event) -> Result<(), Error> {
        if self.stop.load(Ordering::Relaxed) {
            return Err(Error::Interrupted);
        }
        // A receiver gone has nothing left to report.
        let _ = self.events.send(event);
        Ok(())
    }
}

/// Sends [`Event::Done`] when the work ends, by unwinding too, so the caller stops waiting.
struct Done<'a>(&'a Sender<Event>);

impl Drop for Done<'_> {
    fn drop(&mut self) {
        let _ = self.0.send(Event::Done);
    }
}

/// What every start shares.
struct Problem<'a, const D: usize>
where
    Tree<D>: Search<D>,
{
    source: &'a [[f64; D]],
    target: &'a Target<D>,
    loss: Loss,
    opts: &'a IcpOptions,
    /// The source's centroid and RMS radius (the plane step's frame).
    centre: (Vector<f64, D>, f64),
    /// The RMS radius of the target's crowded points: the coarsest cut of the schedule.
    radius: f64,
    /// The target's occupied cells, where the cut makes them few.
    cells: Option<Cells<D>>,
    /// The squared size of the target's bounding box: changes of the objective below a
    /// 2⁻⁵² part of it (or of the cut's cost, if less) are rounding.
    size2: f64,
    watch: &'a Watch,
}

impl<const D: usize> Problem<'_, D>
where
    Tree<D>: Search<D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    /// Every source point's nearest target point under `pose` within `√cut2`, in parallel;
    /// an infinite distance for none (farther partners are no correspondences, and the
    /// bounded search skips the far cells, where most of the time goes when few points are
    /// within the cut). The partners under a nearby pose (`hint`) narrow each search further
    /// without changing its result.
    fn correspond(&self, pose: &Pose<D>, cut2: f64, hint: Option<&[Match]>, out: &mut [Match]) {
        let (src, tgt, cells) = (self.source, self.target, self.cells.as_ref());
        let normals = match self.opts.method {
            Method::Plane => tgt.normals.as_deref(),
            Method::Point => None,
        };
        let job = |(c, slots): (usize, &mut [Match])| {
            // The partner of the chunk's previous point: where the pose has moved far, often
            // nearer than the point's own old partner (and known within the chunk alone, so
            // nothing depends on how chunks are spread over threads).
            let mut last = None;
            let mut scratch = Vec::new();
            for (l, m) in slots.iter_mut().enumerate() {
                let i = c * CHUNK + l;
                let y = pose.apply(&src[i]);
                let old = hint.map(|h| h[i]).filter(|o| o.d2.is_finite());
                let found = nearest(tgt, cells, &y, [old.map(|o| o.j), last], cut2, &mut scratch);
                *m = match found {
                    Some((j, d2)) if d2 <= cut2 => {
                        last = Some(j);
                        let r2 = match normals {
                            Some(nv) => {
                                let r = (y - Vector(tgt.points[j as usize])).dot(nv[j as usize]);
                                r * r
                            }
                            None => d2,
                        };
                        Match { j, d2, r2 }
                    }
                    _ => Match {
                        j: 0,
                        d2: f64::INFINITY,
                        r2: f64::INFINITY,
                    },
                };
            }
        };
        if out.len() <= CHUNK {
            job((0, out));
        } else {
            crate::threads::install(|| out.par_chunks_mut(CHUNK).enumerate().for_each(job));
        }
    }

    /// The objective and the number of correspondences.
    fn objective(loss: &Loss, matches: &[Match]) -> (f64, usize) {
        let (cap, cut2) = (loss.cap(), loss.cut2);
        let mut sum = 0.0;
        let mut pairs = 0;
        for m in matches {
            if m.d2 <= cut2 {
                sum += loss.rho(m.r2);
                pairs += 1;
            } else {
                sum += cap;
            }
        }
        (sum / matches.len() as f64, pairs)
    }

    /// The point-to-point step: the weighted Kabsch/Umeyama fit of the source onto its
    /// partners; `None` when the weights vanish.
    fn point_step(&self, loss: &Loss, matches: &[Match], buf: &mut Buffers) -> Option<Pose<D>> {
        buf.s.clear();
        buf.t.clear();
        buf.w.clear();
        let weighted = loss.kernel.is_some();
        for (i, m) in matches.iter().enumerate() {
            if m.d2 > loss.cut2 {
                continue;
            }
            let w = loss.weight(m.r2);
            if w == 0.0 {
                continue;
            }
            buf.s.extend_from_slice(&self.source[i]);
            buf.t.extend_from_slice(&self.target.points[m.j as usize]);
            if weighted {
                buf.w.push(w);
            }
        }
        if buf.s.is_empty() {
            return None;
        }
        let w = weighted.then_some(&buf.w[..]);
        let opts = AlignOptions {
            scale: self.opts.scale,
            reflection: false,
        };
        let fit = align_item::<f64, D>(&buf.s, &buf.t, w, opts, 0).ok()?;
        Some(Pose {
            rotation: fit.rotation,
            translation: fit.translation,
            scale: fit.scale,
        })
    }

    /// Iterate from `start` (see the module docs); a guessed start first takes the
    /// coarse-to-fine schedule: at most [`COARSE_ITERATIONS`] updates (to a relative change
    /// of [`COARSE_TOLERANCE`]) at each cut `δ·2ᵏ` from the largest below the target's RMS
    /// radius down to `2δ`, so that a start tens of degrees off is first drawn by the whole
    /// shape rather than by the few points that happen to lie within `δ`.
    /// At most [`COARSE_STAGES`] stages, the coarsest first, and none after one whose start
    /// has too few pairs; none where the cut is 0 (only coincident points pair, which no
    /// coarser cut helps find).
    fn run(&self, start: Pose<D>, guess: bool) -> Result<Run<D>, Error> {
        let mut pose = start;
        let mut coarse = 0;
        let mut trail = Trail(vec![start]);
        if guess && self.opts.max_iterations > 0 {
            let cut = self.loss.cut;
            let mut k = (self.radius / cut).log2().floor();
            let mut stages = 0;
            while k.is_finite() && k >= 1.0 && stages < COARSE_STAGES {
                let loss = Loss::new(self.opts.kernel, cut * k.exp2());
                let stage =
                    self.iterate(pose, &loss, COARSE_ITERATIONS, COARSE_TOLERANCE, &mut trail)?;
                if stage.fitted() {
                    pose = stage.pose;
                } else if stage.iterations == 0 {
                    // Too few pairs from this pose at this cut: fewer still at the finer ones.
                    break;
                }
                coarse += stage.iterations;
                k -= 1.0;
                stages += 1;
            }
        }
        let mut run = self.iterate(
            pose,
            &self.loss,
            self.opts.max_iterations,
            self.opts.tolerance,
            &mut trail,
        )?;
        run.coarse = coarse;
        Ok(run)
    }

    /// Changes of the objective under `loss` that are rounding: a 2⁻⁵² part of the cut's
    /// cost, or of the target's squared size where the cut reaches beyond it (an exact fit
    /// then still converges), and that of the squared distances themselves: moving a point
    /// whose coordinates are below 2 (the target's, in its units) rounds each by a few ε,
    /// which far from the origin (2⁴⁰ of the spread) outweighs the first.
    fn rounding(&self, loss: &Loss) -> f64 {
        const MOVED: f64 = 16.0 * f64::EPSILON;
        f64::EPSILON * loss.cap().min(self.size2) + MOVED * MOVED
    }

    /// Iterate from `start` under `loss` (see the module docs).
    fn iterate(
        &self,
        start: Pose<D>,
        loss: &Loss,
        max_iterations: usize,
        tolerance: f64,
        trail: &mut Trail<D>,
    ) -> Result<Run<D>, Error> {
        let n = self.source.len();
        let mut matches = crate::alloc::with_capacity(n)?;
        matches.resize(n, Match::default());
        let mut next = crate::alloc::with_capacity(n)?;
        next.resize(n, Match::default());
        let mut buf = Buffers::default();
        let mut pose = start;
        self.correspond(&pose, loss.cut2, None, &mut matches);
        let (mut f, mut pairs) = Self::objective(loss, &matches);
        let (mut iterations, mut converged) = (0, false);
        let mut stuck = false;
        let mut best: Option<Best<D>> = None;
        while iterations < max_iterations {
            if pairs <= D {
                break;
            }
            self.watch.tick(Event::Update)?;
            let step = match self.opts.method {
                Method::Point => self.point_step(loss, &matches, &mut buf).map(Update::Pose),
                Method::Plane => plane::step(self, loss, &pose, &matches).map(Update::Plane),
            };
            let Some(step) = step else {
                stuck = true;
                break;
            };
            let prev = f;
            let from = pose;
            // The step, then (point-to-plane) halves of it while they raise the objective.
            let mut accepted = None;
            for fraction in [1.0, 0.5, 0.25, 0.125, 0.0625] {
                let new = step.at(&from, fraction);
                self.correspond(&new, loss.cut2, Some(&matches), &mut next);
                let (f_new, pairs_new) = Self::objective(loss, &next);
                if f_new <= prev || matches!(step, Update::Pose(_)) {
                    accepted = Some((new, f_new, pairs_new));
                    break;
                }
            }
            (pose, f, pairs) = match accepted {
                Some(a) => a,
                None => {
                    // No fraction descends: the full step is taken after all, as Gauss–Newton
                    // would (past a change of pairs that raises the objective on the way), and
                    // the best pose seen so far is kept.
                    if best.as_ref().is_none_or(|b| prev < b.objective) {
                        let mut kept = crate::alloc::with_capacity(n)?;
                        kept.extend_from_slice(&matches);
                        best = Some(Best {
                            pose: from,
                            objective: prev,
                            pairs,
                            matches: kept,
                        });
                    }
                    let new = step.at(&from, 1.0);
                    self.correspond(&new, loss.cut2, Some(&matches), &mut next);
                    let (f_new, pairs_new) = Self::objective(loss, &next);
                    (new, f_new, pairs_new)
                }
            };
            iterations += 1;
            core::mem::swap(&mut matches, &mut next);
            trail.push(pose);
            let settled = tolerance * prev + self.rounding(loss);
            if (prev - f).abs() <= settled {
                if self.opts.method == Method::Point && iterations < max_iterations {
                    let anchor = trail.0[0];
                    if let Some(jump) =
                        self.carry_on(loss, &anchor, &pose, (f, f - settled), &mut next)
                    {
                        (pose, f, pairs) = jump;
                        core::mem::swap(&mut matches, &mut next);
                        trail.push(pose);
                        iterations += 1;
                        continue;
                    }
                }
                converged = true;
                break;
            }
        }
        let mut stalled = false;
        if let Some(b) = best.filter(|b| b.objective < f) {
            // An earlier pose was better than where the iterations ended; still converged
            // where the two differ by rounding or the tolerance (an exact fit, say).
            let close = f - b.objective <= tolerance * f + self.rounding(loss);
            stalled = converged && !close;
            (pose, f, pairs, matches, converged) =
                (b.pose, b.objective, b.pairs, b.matches, converged && close);
        }
        let status = if pairs <= D {
            Status::NoOverlap
        } else if stuck {
            Status::Degenerate
        } else if converged {
            Status::Converged
        } else if stalled {
            Status::Stalled
        } else {
            Status::MaxIterations
        };
        Ok(Run {
            pose,
            objective: f,
            matches,
            pairs,
            iterations,
            coarse: 0,
            converged,
            status,
        })
    }
}

impl<const D: usize> Problem<'_, D>
where
    Tree<D>: Search<D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    /// Point-to-point stops where the nearest partners stop changing, which on a sampled
    /// surface is often short of the pose, partway down the valley it crept along (each
    /// point stuck between two samples of the target), or past it after a jump. As Besl &
    /// McKay's accelerated ICP, search the line of the last updates' motion, from `anchor`
    /// to `pose`, on past `pose` and back, by moves of the size of the residuals (the
    /// points' RMS displacement 4, 2, 1, ½ and ¼ times `√f`, then −½ and −1 times): a
    /// point stuck between two samples is about that far from where it belongs, whatever
    /// the last updates' own length (a creep slows down geometrically). The first pose
    /// whose objective falls below `below` is where the iterations go on, its pairs in
    /// `out`; `None` where none does: the fixed point is a minimum along that line too.
    fn carry_on(
        &self,
        loss: &Loss,
        anchor: &Pose<D>,
        pose: &Pose<D>,
        (f, below): (f64, f64),
        out: &mut [Match],
    ) -> Option<(Pose<D>, f64, usize)> {
        if below <= 0.0 {
            return None;
        }
        let (c, rs) = self.centre;
        let turn = rotation_vector(&(pose.rotation * anchor.rotation.transpose()))?;
        let (y0, y1) = (anchor.apply(&c.0), pose.apply(&c.0));
        // The source points' RMS displacement along the line, per unit of it (at most).
        let angle2: f64 = turn.iter().map(|w| w * w).sum();
        let growth = (pose.scale / anchor.scale).ln();
        let reach = rs * pose.scale;
        let per_unit =
            ((y1 - y0).norm_squared() + (angle2 + growth * growth) * reach * reach).sqrt();
        if per_unit == 0.0 || !per_unit.is_finite() {
            return None;
        }
        let unit = f.sqrt() / per_unit;
        for lambda in [4.0, 2.0, 1.0, 0.5, 0.25, -0.5, -1.0].map(|k| k * unit) {
            let rotation = plane::rotation::<D>(&turn.map(|w| lambda * w)) * pose.rotation;
            let scale = pose.scale * (pose.scale / anchor.scale).powf(lambda);
            let y = y1 + (y1 - y0) * lambda;
            let next = Pose {
                rotation,
                translation: y - rotation * c * scale,
                scale,
            };
            self.correspond(&next, loss.cut2, None, out);
            let (f, pairs) = Self::objective(loss, out);
            if f < below {
                return Some((next, f, pairs));
            }
        }
        None
    }
}

/// The rotation vector of `r` (3D: angle times axis; 2D: the angle, in the first slot), for
/// turns of at most 90°: a larger turn between two iterations is no creep.
fn rotation_vector<const D: usize>(r: &Mat<f64, D>) -> Option<[f64; 3]> {
    let m = &r.0;
    let (w, cos) = if D == 2 {
        ([m[1][0], 0.0, 0.0], m[0][0])
    } else {
        let w = [
            (m[2][1] - m[1][2]) / 2.0,
            (m[0][2] - m[2][0]) / 2.0,
            (m[1][0] - m[0][1]) / 2.0,
        ];
        (w, ((0..D).map(|i| m[i][i]).sum::<f64>() - 1.0) / 2.0)
    };
    let sin = w.iter().map(|x| x * x).sum::<f64>().sqrt();
    if cos < 0.0 {
        return None;
    }
    if sin == 0.0 {
        return Some([0.0; 3]);
    }
    let angle = sin.atan2(cos);
    Some(w.map(|x| x * angle / sin))
}

/// A step's result: the pose itself (point-to-point), or an increment to scale back should
/// it overshoot (point-to-plane).
enum Update<const D: usize> {
    Pose(Pose<D>),
    Plane(plane::Step<D>),
}

impl<const D: usize> Update<D> {
    /// The pose after the fraction `t` of the step from `from`.
    fn at(&self, from: &Pose<D>, t: f64) -> Pose<D> {
        match self {
            Update::Pose(p) => *p,
            Update::Plane(s) => s.apply(from, t),
        }
    }
}

/// The poses of a run's last [`TRAIL`] updates (its start first), across the stages of the
/// schedule: the line [`Problem::carry_on`] searches.
struct Trail<const D: usize>(Vec<Pose<D>>);

/// Updates whose motion [`Problem::carry_on`] carries on.
const TRAIL: usize = 8;

impl<const D: usize> Trail<D> {
    fn push(&mut self, pose: Pose<D>) {
        if self.0.len() > TRAIL {
            self.0.remove(0);
        }
        self.0.push(pose);
    }
}

/// The best pose a point-to-plane run has left behind, and its pairs.
struct Best<const D: usize> {
    pose: Pose<D>,
    objective: f64,
    pairs: usize,
    matches: Vec<Match>,
}

/// Scratch of the point-to-point step: the paired points and their weights.
#[derive(Default)]
struct Buffers {
    s: Vec<f64>,
    t: Vec<f64>,
    w: Vec<f64>,
}

/// Whether the points cannot tell two poses apart: the mean of the per-point differences
/// of their costs (the difference of the objectives) is within [`AMBIGUOUS_STANDARD_ERRORS`]
/// standard errors of that mean. A wrong pose of a shape that nearly maps onto itself (a
/// nut's threads, a part seen in part) is a few per cent worse than the right one, well
/// within the scatter of its points' costs, so neither deserves trust.
fn indistinct(loss: &Loss, a: &[Match], b: &[Match]) -> bool {
    let cost = |m: &Match| {
        if m.d2 <= loss.cut2 {
            loss.rho(m.r2)
        } else {
            loss.cap()
        }
    };
    let n = a.len() as f64;
    let diff = || a.iter().zip(b).map(|(x, y)| cost(y) - cost(x));
    let mean = diff().sum::<f64>() / n;
    let var = diff().map(|d| (d - mean) * (d - mean)).sum::<f64>() / (n - 1.0).max(1.0);
    mean.abs() <= AMBIGUOUS_STANDARD_ERRORS * (var / n).sqrt()
}

/// The angle between two rotations, in degrees: `‖A − B‖_F = 2√2 sin(θ/2)` in 2D and 3D,
/// accurate for small angles too (unlike the arccosine of the trace).
fn angle_between<const D: usize>(a: &Mat<f64, D>, b: &Mat<f64, D>) -> f64 {
    let half = ((*a - *b).frobenius_norm() / (2.0 * core::f64::consts::SQRT_2)).min(1.0);
    2.0 * half.asin().to_degrees()
}

/// Check that every value is finite, naming the first bad point.
pub(crate) fn check_finite<T: Real>(c: &[T], d: usize, name: &str) -> Result<(), Error> {
    match c.iter().position(|x| !x.is_finite()) {
        Some(k) => Err(Error::NonFinite {
            argument: name.into(),
            item: 0,
            point: k / d,
        }),
        None => Ok(()),
    }
}

fn invalid(name: &str, reason: &str) -> Error {
    Error::InvalidParameter {
        name: name.into(),
        reason: reason.into(),
    }
}

fn check_options<const D: usize>(opts: &IcpOptions, target: &Target<D>) -> Result<(), Error>
where
    Tree<D>: Search<D>,
{
    if let Some(md) = opts.max_distance {
        if !(md.is_finite() && md > 0.0) {
            return Err(invalid("max_distance", "must be finite and positive"));
        }
    }
    if !(opts.tolerance.is_finite() && opts.tolerance >= 0.0) {
        return Err(invalid("tolerance", "must be finite and non-negative"));
    }
    if opts.method == Method::Plane {
        if opts.scale {
            return Err(invalid(
                "scale",
                "cannot be fitted point-to-plane (the linearised step has no scale)",
            ));
        }
        if target.normals.is_none() {
            return Err(invalid(
                "normals",
                "are needed point-to-plane: set or estimate the target's normals first",
            ));
        }
    }
    Ok(())
}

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
    finish(&runs, best, &problem, &order, &units)
}

/// The caller's units: the target's coordinates times `unit` and the source's times
/// `src_unit` are those the iterations ran in; the caller's `max_distance`.
struct Units {
    unit: f64,
    src_unit: f64,
    max_distance: f64,
}

/// The pairs of the best start so far (by [`Run::rank`]) and its rank.
type Leader = Mutex<Option<((bool, f64, usize), Vec<Match>)>>;

/// Run every start into `runs` (on the pool, the calling thread reporting `progress`
/// meanwhile; one after the other on the calling thread without a pool), each start's
/// pairs dropped but the best one's; returns the best start's index and pairs.
fn drive<const D: usize>(
    problem: &Problem<'_, D>,
    poses: &[(Pose<D>, bool)],
    runs: &mut [Option<Run<D>>],
    rx: &Receiver<Event>,
    mut progress: impl FnMut(usize) -> bool,
) -> Result<(usize, Vec<Match>), Error>
where
    Tree<D>: Search<D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    let leader: Leader = Mutex::new(None);
    let one = |k: usize, &(pose, guess): &(Pose<D>, bool), slot: &mut Option<Run<D>>| {
        problem.watch.tick(Event::Update)?;
        let mut run = problem.run(pose, guess)?;
        let matches = core::mem::take(&mut run.matches);
        let rank = run.rank(k);
        let mut lead = leader.lock().unwrap_or_else(PoisonError::into_inner);
        if lead.as_ref().is_none_or(|(r, _)| before(rank, *r)) {
            *lead = Some((rank, matches));
        }
        drop(lead);
        *slot = Some(run);
        problem.watch.tick(Event::Finished)
    };
    let mut done: Result<(), Error> = Ok(());
    let mut stopped = false;
    crate::threads::in_place_scope(|scope| match scope {
        Some(scope) => {
            let (done, events) = (&mut done, &problem.watch.events);
            scope.spawn(move |_| {
                let _end = Done(events);
                *done = poses
                    .par_iter()
                    .zip(runs.par_iter_mut())
                    .enumerate()
                    .try_for_each(|(k, (p, slot))| one(k, p, slot));
            });
            stopped = !report(rx, &problem.watch.stop, &mut progress);
        }
        None => {
            for (k, (p, slot)) in poses.iter().zip(runs.iter_mut()).enumerate() {
                done = one(k, p, slot);
                while rx.try_recv().is_ok() {}
                stopped = done.is_ok() && !progress(1);
                if done.is_err() || stopped {
                    break;
                }
            }
        }
    });
    if stopped {
        return Err(Error::Interrupted);
    }
    done?;
    let lead = leader.into_inner().unwrap_or_else(PoisonError::into_inner);
    lead.map(|((_, _, k), m)| (k, m)).ok_or(Error::Interrupted)
}

/// Call `progress` as the events come (see [`icp_with_progress`]) until the work is done;
/// `false` where it asked to stop (and `stop` is then set).
fn report(
    rx: &Receiver<Event>,
    stop: &AtomicBool,
    progress: &mut impl FnMut(usize) -> bool,
) -> bool {
    let mut last: Option<Instant> = None;
    let mut ended = 0;
    let mut go_on = true;
    while let Ok(event) = rx.recv() {
        match event {
            Event::Done => break,
            Event::Finished => ended += 1,
            Event::Update => {}
        }
        if go_on && last.is_none_or(|t| t.elapsed().as_secs_f64() >= REPORT_EVERY) {
            go_on = progress(core::mem::take(&mut ended));
            last = Some(Instant::now());
            if !go_on {
                stop.store(true, Ordering::Relaxed);
            }
        }
    }
    if go_on && ended > 0 {
        go_on = progress(ended);
    }
    go_on
}

/// The winning run, `best` (its index and pairs), as a [`Registration`] in the caller's
/// units.
fn finish<T: Real, const D: usize>(
    runs: &[Run<D>],
    (best, matches): (usize, Vec<Match>),
    problem: &Problem<'_, D>,
    order: &[usize],
    units: &Units,
) -> Result<Registration<T, D>, Error>
where
    Tree<D>: Search<D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    let win = &runs[best];
    let loss = &problem.loss;
    // Objectives of exact fits are rounding noise, so differences below a 10⁻¹² part of the
    // cut's cost count as none.
    let floor = 1e-12 * loss.cap();
    // A mean per-point difference beyond 3 standard errors of costs in [0, cap] cannot be
    // indistinct: only closer starts have their pairs found again.
    let n = matches.len() as f64;
    let reach = AMBIGUOUS_STANDARD_ERRORS * loss.cap() / (n - 1.0).max(1.0).sqrt();
    let mut other = Vec::new();
    let mut ambiguous = false;
    if win.fitted() {
        for (k, r) in runs.iter().enumerate() {
            let gap = (r.objective - win.objective).abs();
            if k == best
                || !r.fitted()
                || angle_between(&r.pose.rotation, &win.pose.rotation) <= AMBIGUOUS_DEGREES
            {
                continue;
            }
            if gap <= AMBIGUOUS_OBJECTIVE * r.objective.max(win.objective) + floor {
                ambiguous = true;
                break;
            }
            if gap <= reach {
                if other.is_empty() {
                    other = crate::alloc::with_capacity(matches.len())?;
                    other.resize(matches.len(), Match::default());
                }
                problem.correspond(&r.pose, loss.cut2, None, &mut other);
                if indistinct(loss, &matches, &other) {
                    ambiguous = true;
                    break;
                }
            }
        }
    }
    let status = if ambiguous {
        Status::Ambiguous
    } else {
        win.status
    };
    let (mut wsum, mut wd2, mut d2) = (0.0, 0.0, 0.0);
    let mut correspondences = crate::alloc::with_capacity(order.len())?;
    correspondences.resize(order.len(), -1);
    for (m, &i) in matches.iter().zip(order) {
        if m.d2 <= loss.cut2 {
            let w = loss.weight(m.r2);
            wsum += w;
            wd2 += w * m.d2;
            d2 += m.d2;
            correspondences[i] = i64::from(problem.target.index[m.j as usize]);
        }
    }
    let cast = |x: f64| T::splat(x);
    // Lengths back in the caller's units: exact, the units being powers of two.
    let length = |x: f64| T::splat(x / units.unit);
    let nan = f64::NAN;
    Ok(Registration {
        rotation: Mat(win.pose.rotation.0.map(|row| row.map(cast))),
        translation: Vector(win.pose.translation.0.map(length)),
        scale: cast(win.pose.scale * (units.src_unit / units.unit)),
        rmsd: length(if wsum > 0.0 { (wd2 / wsum).sqrt() } else { nan }),
        inlier_rmse: length(if win.pairs > 0 {
            (d2 / win.pairs as f64).sqrt()
        } else {
            nan
        }),
        fitness: cast(win.pairs as f64 / n),
        objective: cast(win.objective / units.unit / units.unit),
        correspondences,
        iterations: win.iterations,
        coarse_iterations: win.coarse,
        converged: win.converged,
        status,
        start: best,
        max_distance: cast(units.max_distance),
    })
}

#[cfg(test)]
mod tests {
    use super::{angle_between, indistinct, Loss, Match};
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
