//! Running the starts: in parallel on the pool, the calling thread reporting progress; the
//! best start (ties to the lower index), the ambiguity of the result, and the registration
//! in the caller's units.

use super::iterate::Problem;
use super::loss::{indistinct, AMBIGUOUS_STANDARD_ERRORS};
use super::matching::Match;
use super::options::{Pose, Registration, Status};
use super::target::{Search, Tree};
use crate::decomp::Decompose;
use crate::error::Error;
use crate::lane::Real;
use crate::mat::{Mat, Vector};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender};
use std::sync::{Mutex, PoisonError};
use std::time::Instant;

/// Seconds at least between two calls of the progress callback (the first comes at once).
pub(super) const REPORT_EVERY: f64 = 0.05;

/// Angle beyond which two starts' rotations count as different poses.
pub(super) const AMBIGUOUS_DEGREES: f64 = 5.0;

/// Relative objective difference within which two starts count as equally good.
pub(super) const AMBIGUOUS_OBJECTIVE: f64 = 0.01;

/// One start's end.
pub(super) struct Run<const D: usize> {
    pub(super) pose: Pose<D>,
    pub(super) objective: f64,
    /// The pairs at `pose` (kept for the best start only, once it has ended).
    pub(super) matches: Vec<Match>,
    pub(super) pairs: usize,
    pub(super) iterations: usize,
    pub(super) coarse: usize,
    pub(super) converged: bool,
    pub(super) status: Status,
}

impl<const D: usize> Run<D> {
    /// Whether the start ended with a pose fitted to enough pairs.
    pub(super) fn fitted(&self) -> bool {
        !matches!(self.status, Status::NoOverlap | Status::Degenerate)
    }

    /// The order of the starts: those with a fit first, then the lowest objective, then
    /// the lowest index (`k`, this start's).
    pub(super) fn rank(&self, k: usize) -> (bool, f64, usize) {
        (!self.fitted(), self.objective, k)
    }
}

/// Whether the rank `a` comes before `b` (see [`Run::rank`]).
pub(super) fn before(a: (bool, f64, usize), b: (bool, f64, usize)) -> bool {
    a.0.cmp(&b.0)
        .then(a.1.total_cmp(&b.1))
        .then(a.2.cmp(&b.2))
        .is_lt()
}

/// What the starts tell the calling thread, which reports progress while they run.
pub(super) enum Event {
    /// A pose update (or a start beginning).
    Update,
    /// A start ended.
    Finished,
    /// Every start has ended (or the work stopped).
    Done,
}

/// Shared by the starts: whether the caller asked to stop, and where to tell it of events.
pub(super) struct Watch {
    pub(super) stop: AtomicBool,
    pub(super) events: Sender<Event>,
}

impl Watch {
    /// [`Error::Interrupted`] once the caller has asked to stop; otherwise tell it of `event`.
    pub(super) fn tick(&self, event: Event) -> Result<(), Error> {
        if self.stop.load(Ordering::Relaxed) {
            return Err(Error::Interrupted);
        }
        // A receiver gone has nothing left to report.
        let _ = self.events.send(event);
        Ok(())
    }
}

/// Sends [`Event::Done`] when the work ends, by unwinding too, so the caller stops waiting.
pub(super) struct Done<'a>(pub(super) &'a Sender<Event>);

impl Drop for Done<'_> {
    fn drop(&mut self) {
        let _ = self.0.send(Event::Done);
    }
}

/// The angle between two rotations, in degrees: `‖A − B‖_F = 2√2 sin(θ/2)` in 2D and 3D,
/// accurate for small angles too (unlike the arccosine of the trace).
pub(super) fn angle_between<const D: usize>(a: &Mat<f64, D>, b: &Mat<f64, D>) -> f64 {
    let half = ((*a - *b).frobenius_norm() / (2.0 * core::f64::consts::SQRT_2)).min(1.0);
    2.0 * half.asin().to_degrees()
}

/// The caller's units: the target's coordinates times `unit` and the source's times
/// `src_unit` are those the iterations ran in; the caller's `max_distance`.
pub(super) struct Units {
    pub(super) unit: f64,
    pub(super) src_unit: f64,
    pub(super) max_distance: f64,
}

/// The pairs of the best start so far (by [`Run::rank`]) and its rank.
pub(super) type Leader = Mutex<Option<((bool, f64, usize), Vec<Match>)>>;

/// Run every start into `runs` (on the pool, the calling thread reporting `progress`
/// meanwhile; one after the other on the calling thread without a pool), each start's
/// pairs dropped but the best one's; returns the best start's index and pairs.
pub(super) fn drive<const D: usize>(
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
pub(super) fn report(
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
pub(super) fn registration_of<T: Real, const D: usize>(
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
