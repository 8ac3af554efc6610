//! The iterations of one start: the schedule of cuts of a guessed start, the updates, the
//! line search along the last updates' motion (Besl & McKay's acceleration), and when to
//! stop.

use super::cells::Cells;
use super::driver::{Event, Run, Watch};
use super::loss::Loss;
use super::matching::Match;
use super::options::{IcpOptions, Method, Pose, Status};
use super::plane;
use super::target::{Search, Target, Tree};
use crate::decomp::Decompose;
use crate::error::Error;
use crate::mat::{Mat, Vector};

/// Updates at most, and the relative change of the objective that ends a stage, at each
/// coarse cut of a guessed start's schedule (see [`Problem::run`]).
pub(super) const COARSE_ITERATIONS: usize = 10;

pub(super) const COARSE_TOLERANCE: f64 = 1e-3;

/// Coarse cuts at most, the coarsest first: they draw a start in from afar, which cuts
/// finer than `2⁻²⁴` of the radius, below any sampling's spacing, do not (a tiny
/// `max_distance` would otherwise make hundreds, each a few updates).
pub(super) const COARSE_STAGES: usize = 24;

/// The largest cut, in the target's units (its largest coordinate in [1, 2)): any larger
/// pairs as much, and its square and the kernels' costs stay finite.
pub(super) const MAX_CUT: f64 = 1e100;

/// What every start shares.
pub(super) struct Problem<'a, const D: usize>
where
    Tree<D>: Search<D>,
{
    pub(super) source: &'a [[f64; D]],
    pub(super) target: &'a Target<D>,
    pub(super) loss: Loss,
    pub(super) opts: &'a IcpOptions,
    /// The source's centroid and RMS radius (the plane step's frame).
    pub(super) centre: (Vector<f64, D>, f64),
    /// The RMS radius of the target's crowded points: the coarsest cut of the schedule.
    pub(super) radius: f64,
    /// The target's occupied cells, where the cut makes them few.
    pub(super) cells: Option<Cells<D>>,
    /// The squared size of the target's bounding box: changes of the objective below a
    /// 2⁻⁵² part of it (or of the cut's cost, if less) are rounding.
    pub(super) size2: f64,
    pub(super) watch: &'a Watch,
}

/// The rotation vector of `r` (3D: angle times axis; 2D: the angle, in the first slot), for
/// turns of at most 90°: a larger turn between two iterations is no creep.
pub(super) fn rotation_vector<const D: usize>(r: &Mat<f64, D>) -> Option<[f64; 3]> {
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
pub(super) enum Update<const D: usize> {
    Pose(Pose<D>),
    Plane(plane::Step<D>),
}

impl<const D: usize> Update<D> {
    /// The pose after the fraction `t` of the step from `from`.
    pub(super) fn at(&self, from: &Pose<D>, t: f64) -> Pose<D> {
        match self {
            Update::Pose(p) => *p,
            Update::Plane(s) => s.apply(from, t),
        }
    }
}

/// The poses of a run's last [`TRAIL`] updates (its start first), across the stages of the
/// schedule: the line [`Problem::carry_on`] searches.
pub(super) struct Trail<const D: usize>(pub(super) Vec<Pose<D>>);

/// Updates whose motion [`Problem::carry_on`] carries on.
pub(super) const TRAIL: usize = 8;

impl<const D: usize> Trail<D> {
    pub(super) fn push(&mut self, pose: Pose<D>) {
        if self.0.len() > TRAIL {
            self.0.remove(0);
        }
        self.0.push(pose);
    }
}

/// The best pose a point-to-plane run has left behind, and its pairs.
pub(super) struct Best<const D: usize> {
    pub(super) pose: Pose<D>,
    pub(super) objective: f64,
    pub(super) pairs: usize,
    pub(super) matches: Vec<Match>,
}

/// Scratch of the point-to-point step: the paired points and their weights.
#[derive(Default)]
pub(super) struct Buffers {
    pub(super) s: Vec<f64>,
    pub(super) t: Vec<f64>,
    pub(super) w: Vec<f64>,
}

impl<const D: usize> Problem<'_, D>
where
    Tree<D>: Search<D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    /// Iterate from `start` (see the module docs); a guessed start first takes the
    /// coarse-to-fine schedule: at most [`COARSE_ITERATIONS`] updates (to a relative change
    /// of [`COARSE_TOLERANCE`]) at each cut `δ·2ᵏ` from the largest below the target's RMS
    /// radius down to `2δ`, so that a start tens of degrees off is first drawn by the whole
    /// shape rather than by the few points that happen to lie within `δ`.
    /// At most [`COARSE_STAGES`] stages, the coarsest first, and none after one whose start
    /// has too few pairs; none where the cut is 0 (only coincident points pair, which no
    /// coarser cut helps find).
    pub(super) fn run(&self, start: Pose<D>, guess: bool) -> Result<Run<D>, Error> {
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
    pub(super) fn rounding(&self, loss: &Loss) -> f64 {
        const MOVED: f64 = 16.0 * f64::EPSILON;
        f64::EPSILON * loss.cap().min(self.size2) + MOVED * MOVED
    }

    /// Iterate from `start` under `loss` (see the module docs).
    pub(super) fn iterate(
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
    pub(super) fn carry_on(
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
