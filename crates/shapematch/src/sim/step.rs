//! A step: symplectic Euler toward the clusters' goals (each cluster matched on its own, in
//! parallel, into its own slots, so the result does not depend on the threads), then the
//! walls, contacts and damping, and the energy budget of [`super::energy`].

use super::cluster::{Cluster, Moment};
use super::error::SimError;
use super::{check_time_step, World, PARALLEL_CLUSTERS, PARALLEL_PARTICLES};
use crate::alloc::{reserve, with_capacity};
use crate::decomp::Decompose;
use crate::lane::{Real, WideLane};
use crate::mat::{Mat, Vector};
use crate::simd::{dispatch, Isa, Kernel, SimdLevel};
use rayon::prelude::*;

impl<const D: usize> World<D>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    /// Compute every cluster's goals from the current positions.
    pub(super) fn compute_goals(&mut self, h: f64, update_state: bool) {
        let run = ClusterRun {
            clusters: &mut self.clusters,
            offsets: &self.cluster_offset,
            goals: &mut self.goals,
            misfits: &mut self.misfits,
        };
        let (x, v) = (&self.x, &self.v);
        if run.clusters.len() <= PARALLEL_CLUSTERS {
            // Small worlds: a hand-off to the pool costs more than the work.
            run.goals(x, v, h, update_state);
        } else {
            crate::threads::install(|| run.goals_in_parallel(x, v, h, update_state));
        }
    }

    /// The mean goal of each particle over its clusters (after [`Self::compute_goals`]).
    #[inline(always)]
    pub(super) fn goal_of(&self, i: usize) -> Vector<f64, D> {
        let s = &self.slots[self.slot_start[i]..self.slot_start[i + 1]];
        let mut g = Vector::zero();
        for &k in s {
            g = g + self.goals[k];
        }
        g / s.len() as f64
    }

    /// Goals for the current positions, unless the last step left them (see `goals_fresh`).
    pub(super) fn ensure_goals(&mut self, h: f64) {
        if !self.goals_fresh {
            self.compute_goals(h, false);
            self.goals_fresh = true;
            self.velocities_stale = false;
        }
    }

    /// The clusters' `Σ wᵢ vᵢ·(xᵢ − gᵢ)` for the current velocities (after
    /// [`Self::ensure_goals`]).
    pub(super) fn ensure_velocity_sums(&mut self) {
        if self.velocities_stale {
            for (k, c) in self.clusters.iter().enumerate() {
                let goals = &self.goals[self.cluster_offset[k]..];
                self.misfits[k][1] = c.velocity_sum(&self.x, &self.v, goals);
            }
        }
        self.velocities_stale = false;
    }

    /// Advance by one step of length `h`.
    ///
    /// The step ends by matching the clusters to the new positions (the plastic flow and
    /// warm-start rotation of this step), and then holds the modified energy `Ẽ` to the
    /// level `keep_energy` describes.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] when `h` is not a positive normal number (a subnormal `h`
    /// has no finite reciprocal); [`SimError::Overflow`] when the step would leave a non-finite
    /// position or velocity. Either way the world is left as it was.
    pub fn step(&mut self, h: f64) -> Result<(), SimError> {
        check_time_step(h)?;
        self.ensure_goals(h);
        let start = match self.energy {
            Some((at, e)) if at == h => e,
            _ => {
                self.ensure_velocity_sums();
                self.shadow_energy(h)
            }
        };
        let gravity = Vector(self.params.gravity);
        let n = self.x.len();
        let mut v = std::mem::take(&mut self.spare_v);
        let mut next = std::mem::take(&mut self.spare_x);
        let mut rigid = std::mem::take(&mut self.spare_rigid);
        for buffer in [&mut v, &mut next, &mut rigid] {
            buffer.clear();
            reserve(buffer, n)?;
        }
        let update = |i: usize| {
            if self.pinned[i] {
                return Vector::zero();
            }
            let g = self.goal_of(i);
            let v = self.v[i]
                + (g - self.x[i]) * (self.alpha[i] / h)
                + (gravity + self.force[i] / self.m[i]) * h;
            v / (1.0 + h * self.drag[i] / self.m[i])
        };
        if n <= PARALLEL_PARTICLES {
            v.extend((0..n).map(update));
        } else {
            crate::threads::install(|| {
                (0..n)
                    .into_par_iter()
                    .with_min_len(PARALLEL_PARTICLES / 2)
                    .map(update)
                    .collect_into_vec(&mut v)
            });
        }
        // Damping before the contacts, as in Müller et al. 2007 (after, it would undo part of
        // every push, and contacts would stay overlapped and jitter).
        self.damp(&mut v, &mut rigid);
        // Whether anything but the conservative step acted (see `keep_energy`).
        let mut dissipated = self.bodies.iter().any(|b| b.damping > 0.0)
            || (0..n).any(|i| self.drag[i] > 0.0 && !self.pinned[i]);
        if let Some(r) = self.params.contact_radius {
            // Position-based contacts: pairs overlapping at the predicted positions are
            // pushed apart through the velocity, which cancels the approach that made the
            // overlap (inelastic, as in Müller et al. 2007), then any approach left is
            // removed by impulses.
            next.extend(self.x.iter().zip(&v).map(|(x, v)| *x + *v * h));
            let pairs = self.contact_pairs(&next, r)?;
            dissipated |= !pairs.is_empty();
            for (vi, p) in v.iter_mut().zip(self.contact_pushes(&pairs)?) {
                *vi = *vi + p / h;
            }
            self.contact_impulses(&pairs, &mut v);
            next.clear();
        }
        next.extend(self.x.iter().zip(&v).map(|(x, v)| *x + *v * h));
        let finite = |p: &Vector<f64, D>| p.0.iter().all(|c| c.is_finite());
        if let Some(i) = (0..n).find(|&i| !(finite(&next[i]) && finite(&v[i]))) {
            return Err(SimError::Overflow { particle: i });
        }
        let x0 = std::mem::replace(&mut self.x, next);
        let before = std::mem::replace(&mut self.v, v);
        dissipated |= self.walls(&before);
        let work: f64 = (0..n).map(|i| self.force[i].dot(self.x[i] - x0[i])).sum();
        self.compute_goals(h, true);
        self.goals_fresh = true;
        self.velocities_stale = false;
        self.keep_energy(h, start, work, dissipated, &mut rigid);
        (self.spare_x, self.spare_v, self.spare_rigid) = (x0, before, rigid);
        Ok(())
    }

    /// `∇ᵢU = (αᵢ mᵢ / h²)(xᵢ − ḡᵢ) − mᵢ g − fᵢ`, the gradient of the potential whose negative
    /// drives a step (shape matching, gravity, pulls), at the current positions and goals;
    /// zero for a pinned particle.
    #[inline(always)]
    pub(super) fn gradient(&self, i: usize, h: f64) -> Vector<f64, D> {
        if self.pinned[i] {
            return Vector::zero();
        }
        (self.x[i] - self.goal_of(i)) * (self.alpha[i] * self.m[i] / (h * h))
            - Vector(self.params.gravity) * self.m[i]
            - self.force[i]
    }

    /// The combined goal position of every particle for the current state (no plastic update).
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] for an `h` that [`Self::step`] refuses;
    /// [`SimError::OutOfMemory`] where the result cannot be allocated.
    pub fn goal_positions(&mut self, h: f64) -> Result<Vec<Vector<f64, D>>, SimError> {
        check_time_step(h)?;
        self.ensure_goals(h);
        let mut out = with_capacity(self.x.len())?;
        out.extend((0..self.x.len()).map(|i| self.goal_of(i)));
        Ok(out)
    }
}

/// Consecutive clusters with their goals (`goals` starts at the first one's offset) and
/// misfits: split in halves to be matched in parallel, with no list of parts to allocate.
pub(super) struct ClusterRun<'a, const D: usize> {
    clusters: &'a mut [Cluster<D>],
    /// `offsets[k]` is cluster `k`'s first goal slot, one more at the end.
    offsets: &'a [usize],
    goals: &'a mut [Vector<f64, D>],
    misfits: &'a mut [[f64; 2]],
}

impl<const D: usize> ClusterRun<'_, D>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    /// Every cluster's goals and misfits from positions `x` and velocities `v`, in order:
    /// compiled for the SIMD level in use ([`GoalsKernel`]).
    pub(super) fn goals(
        self,
        x: &[Vector<f64, D>],
        v: &[Vector<f64, D>],
        h: f64,
        update_state: bool,
    ) {
        dispatch(GoalsKernel {
            run: self,
            x,
            v,
            h,
            update_state,
        });
    }

    /// [`Self::goals`]' work.
    #[inline(always)]
    fn goals_here(self, x: &[Vector<f64, D>], v: &[Vector<f64, D>], h: f64, update_state: bool) {
        let mut rest = self.goals;
        let groups = self.clusters.chunks_mut(POLAR_GROUP);
        for (g, (group, misfits)) in groups.zip(self.misfits.chunks_mut(POLAR_GROUP)).enumerate() {
            let mut moments = [None; POLAR_GROUP];
            for (m, c) in moments.iter_mut().zip(&*group) {
                *m = Some(c.moment(x));
            }
            // The exact polar rotations of the group's A_pq at once, in lanes.
            if group.iter().any(Cluster::exact_polar) {
                dispatch(PolarLanes {
                    moments: &mut moments,
                });
            }
            for (l, (c, e)) in group.iter_mut().zip(misfits).enumerate() {
                let k = g * POLAR_GROUP + l;
                let len = self.offsets[k + 1] - self.offsets[k];
                let (out, tail) = std::mem::take(&mut rest).split_at_mut(len);
                let mut m = moments[l].expect("a moment for every cluster");
                if !c.exact_polar() {
                    m.polar = None;
                }
                *e = c.goals(x, v, out, h, update_state, m);
                rest = tail;
            }
        }
    }

    /// [`Self::goals`], halves in parallel down to runs of `PARALLEL_CLUSTERS / 2`.
    pub(super) fn goals_in_parallel(
        self,
        x: &[Vector<f64, D>],
        v: &[Vector<f64, D>],
        h: f64,
        update_state: bool,
    ) {
        let n = self.clusters.len();
        if n <= PARALLEL_CLUSTERS / 2 {
            return self.goals(x, v, h, update_state);
        }
        let mid = n / 2;
        let (c0, c1) = self.clusters.split_at_mut(mid);
        let (g0, g1) = self.goals.split_at_mut(self.offsets[mid] - self.offsets[0]);
        let (m0, m1) = self.misfits.split_at_mut(mid);
        let halves = (
            ClusterRun {
                clusters: c0,
                offsets: &self.offsets[..=mid],
                goals: g0,
                misfits: m0,
            },
            ClusterRun {
                clusters: c1,
                offsets: &self.offsets[mid..],
                goals: g1,
                misfits: m1,
            },
        );
        rayon::join(
            || halves.0.goals_in_parallel(x, v, h, update_state),
            || halves.1.goals_in_parallel(x, v, h, update_state),
        );
    }
}

/// [`ClusterRun::goals`] as a kernel: the same IEEE operations in the same order on every
/// level (so the same bits), the passes over each cluster's members and its 3×9 quadratic
/// terms vectorised by the compiler to the level's width.
struct GoalsKernel<'a, 'r, const D: usize> {
    run: ClusterRun<'r, D>,
    x: &'a [Vector<f64, D>],
    v: &'a [Vector<f64, D>],
    h: f64,
    update_state: bool,
}

impl<const D: usize> Kernel for GoalsKernel<'_, '_, D>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    type Output = ();
    const WIDEST: SimdLevel = SimdLevel::Avx2;

    #[inline(always)]
    fn run<S: Isa>(self) {
        self.run
            .goals_here(self.x, self.v, self.h, self.update_state);
    }
}

/// Clusters whose polar rotations are computed together: one lane each.
const POLAR_GROUP: usize = <<f64 as Real>::Wide as WideLane>::LANES;

/// The polar rotation of each moment's `A_pq` (into its `polar`), all in one lane-parallel
/// polar decomposition: the algorithm of `Mat::polar`, lane by lane the same bits.
struct PolarLanes<'a, const D: usize> {
    moments: &'a mut [Option<Moment<D>>; POLAR_GROUP],
}

impl<const D: usize> Kernel for PolarLanes<'_, D> {
    type Output = ();
    const WIDEST: SimdLevel = SimdLevel::Avx2;

    #[inline(always)]
    fn run<S: Isa>(self) {
        match D {
            2 => polar_lanes::<D, 2>(self.moments),
            _ => polar_lanes::<D, 3>(self.moments),
        }
    }
}

/// [`PolarLanes`] at `N = D` (a generic `D` has no `Decompose` for wide lanes to call; the
/// values go across by index). Unused lanes hold the identity.
#[inline(always)]
fn polar_lanes<const D: usize, const N: usize>(moments: &mut [Option<Moment<D>>; POLAR_GROUP])
where
    Mat<<f64 as Real>::Wide, N>: Decompose<<f64 as Real>::Wide, N>,
{
    type W = <f64 as Real>::Wide;
    let a = Mat::<W, N>(core::array::from_fn(|i| {
        core::array::from_fn(|j| {
            W::from_fn(|l| match &moments[l] {
                Some(m) => m.apq.0[i][j],
                None => f64::from(u8::from(i == j)),
            })
        })
    }));
    let r = a.polar().rotation;
    for (l, m) in moments.iter_mut().enumerate() {
        if let Some(m) = m {
            m.polar = Some(Mat(core::array::from_fn(|i| {
                core::array::from_fn(|j| r.0[i][j].lane(l))
            })));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simd::force_simd_level;

    /// The lanes' polar rotations equal `Mat::polar`'s, bit for bit, on every level, with
    /// lanes left empty (a short last group) and `A_pq` of every kind: general, inverted,
    /// rank-deficient, zero.
    #[test]
    fn polar_lanes_are_the_scalar_polar() {
        fn check<const D: usize>()
        where
            Mat<f64, D>: Decompose<f64, D>,
        {
            let mut seed = 3u64;
            let mut next = || {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            };
            let mut all: Vec<Mat<f64, D>> = (0..2 * POLAR_GROUP + 3)
                .map(|_| Mat(core::array::from_fn(|_| core::array::from_fn(|_| next()))))
                .collect();
            all[1].0[0] = [-1.0; D];
            all[2] = Mat::zero();
            all[3].0[1] = all[3].0[0];
            for level in [Some(SimdLevel::Baseline), None] {
                force_simd_level(level);
                for group in all.chunks(POLAR_GROUP) {
                    let mut moments = [None; POLAR_GROUP];
                    for (m, a) in moments.iter_mut().zip(group) {
                        *m = Some(Moment {
                            cm: Vector::zero(),
                            apq: *a,
                            polar: None,
                        });
                    }
                    dispatch(PolarLanes {
                        moments: &mut moments,
                    });
                    for (m, a) in moments.iter().zip(group) {
                        let got = m.expect("filled").polar.expect("computed");
                        let want = a.polar().rotation;
                        assert_eq!(
                            got.0.map(|r| r.map(f64::to_bits)),
                            want.0.map(|r| r.map(f64::to_bits))
                        );
                    }
                    assert!(moments[group.len()..].iter().all(Option::is_none));
                }
            }
            force_simd_level(None);
        }
        check::<2>();
        check::<3>();
    }
}
