//! The modified energy `Ẽ` a step keeps (symplectic Euler conserves it for a quadratic
//! potential) and the budget that holds it where the rotating shapes' potential is not
//! quadratic; the metrics (energies, momenta, the largest speed).

use super::cluster::Cluster;
use super::error::SimError;
use super::{check_time_step, cross3, Metrics, World, PARALLEL_PARTICLES};
use crate::decomp::Decompose;
use crate::mat::{Mat, Vector};
use rayon::prelude::*;

impl<const D: usize> World<D>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    /// The modified energy `Ẽ = E − (h/2) Σ vᵢ·∇ᵢU` of the current state (after
    /// [`Self::ensure_goals`]), with `E = ½ Σ mᵢ ‖vᵢ‖² + U_shape − Σ mᵢ g·xᵢ`: symplectic
    /// Euler (`v⁺ = v − h ∇U(x) / m`, `x⁺ = x + h v⁺`) conserves it exactly when `U` is
    /// quadratic, while `E` itself swings by up to the whole energy in play at α = 1. Also
    /// the sum of the terms' magnitudes, which bounds its rounding.
    pub(super) fn shadow_energy(&self, h: f64) -> (f64, f64) {
        // The shape-matching part of `vᵢ·∇ᵢU` summed over clusters: each particle's mass is
        // split evenly among its clusters and its goal is their mean, so `mᵢ (xᵢ − ḡᵢ)` is
        // `Σ_c w_c (xᵢ − g_c)`.
        let gravity = Vector(self.params.gravity);
        let particle = |i: usize| {
            let (m, v) = (self.m[i], self.v[i]);
            let terms = [
                0.5 * m * v.norm_squared(),
                -m * gravity.dot(self.x[i]),
                0.5 * h * v.dot(gravity * m + self.force[i]),
            ];
            [terms.iter().sum(), terms.iter().map(|t| t.abs()).sum()]
        };
        let [mut e, mut size] = chunked_sum(self.x.len(), PARALLEL_PARTICLES, particle);
        for (c, [misfit, cross]) in self.clusters.iter().zip(&self.misfits) {
            let k = self.stiffness_of(c) / (h * h);
            let terms = [0.5 * k * misfit, -0.5 * h * k * cross];
            e += terms[0] + terms[1];
            size += terms[0].abs() + terms[1].abs();
        }
        (e, size)
    }

    /// Hold the modified energy `Ẽ` of the state the step leaves to at most `start` (its
    /// value and magnitude when the step began) plus `work`, the work of the pull forces,
    /// plus the slack: what the conservative steps since the state was last set lowered it
    /// by (steps where walls, contacts, damping or drag acted add none), so that its swings
    /// below that level pass untouched, less any rise no scaling could take back.
    ///
    /// Symplectic Euler on the non-quadratic potential of rotating shapes keeps `Ẽ` only
    /// approximately, with an error that grows with the step: at α = 1 and steps where a
    /// body turns by a radian or more, the map is chaotic and `Ẽ` drifts without bound, as
    /// in Chirikov's kicked rotor (measured: a 4-particle rigid body at h = 1 s reached 18
    /// times its starting energy in 10⁴ steps). Where `Ẽ` would rise, the velocities that
    /// depart from each body's rigid motion are scaled by the largest `s ∈ [0, 1]` that
    /// keeps it (the energy budget of Dinev et al. 2018, "Stabilizing integrators for
    /// real-time physics"); `Ẽ` is quadratic in `s`. Rigid motions are untouched, so linear
    /// and angular momentum are kept, and so is a state that `Ẽ` already allows. Where no
    /// `s` is enough, the one that lowers `Ẽ` most is taken, and the rest is taken back in
    /// the steps that follow.
    pub(super) fn keep_energy(
        &mut self,
        h: f64,
        start: (f64, f64),
        work: f64,
        dissipated: bool,
        rigid: &mut Vec<Vector<f64, D>>,
    ) {
        let end = self.shadow_energy(h);
        let level = start.0 + work + self.slack;
        let tol = 64.0 * f64::EPSILON * (start.1.max(end.1) + work.abs());
        if !(level.is_finite() && end.0.is_finite()) {
            self.energy = Some((h, end));
            self.slack = 0.0;
            return;
        }
        let reached = if end.0 > level + tol {
            self.scale_deformation(h, end.0, level, rigid)
        } else {
            end.0
        };
        self.energy = Some((h, (reached, end.1)));
        // A dip of a conservative step is slack for a later swing; energy that walls,
        // contacts, damping or drag took is gone for good (with slack for it, a bouncing
        // body regained what each impact took), so such a step adds none. A rise that no
        // scaling could take back is a debt (negative slack) that later steps pay first.
        let gap = level - reached;
        self.slack = if dissipated {
            gap.min(self.slack.max(0.0))
        } else {
            gap
        };
    }

    /// Scale the velocities that depart from each body's rigid motion by the largest
    /// `s ∈ [0, 1]` that brings `Ẽ` from `end` to `level` (or, where none does, by the `s`
    /// that lowers it most); returns the `Ẽ` reached.
    /// `rigid` is scratch room for a copy of the velocities (reserved by the step).
    pub(super) fn scale_deformation(
        &mut self,
        h: f64,
        end: f64,
        level: f64,
        rigid: &mut Vec<Vector<f64, D>>,
    ) -> f64 {
        // Bodies are contiguous, in order: each gets its own part of `rigid`.
        rigid.clear();
        rigid.extend_from_slice(&self.v);
        if self.x.len() <= PARALLEL_PARTICLES {
            let mut rest: &mut [Vector<f64, D>] = rigid;
            for b in &self.bodies {
                let (head, tail) = std::mem::take(&mut rest).split_at_mut(b.len);
                self.rigid_part(b, &self.v, head);
                rest = tail;
            }
        } else {
            crate::threads::install(|| self.rigid_parts_in_parallel(&self.bodies, rigid));
        }
        // Ẽ(s) = Ẽ(0) + b s + a s² for v = r + s u, u = v − r.
        let term = |i: usize| {
            let u = self.v[i] - rigid[i];
            [
                0.5 * self.m[i] * u.norm_squared(),
                self.m[i] * rigid[i].dot(u) - 0.5 * h * u.dot(self.gradient(i, h)),
            ]
        };
        let [a, b] = chunked_sum(self.x.len(), PARALLEL_PARTICLES, term);
        if !a.is_finite() || a <= 0.0 {
            return end;
        }
        let c = end - a - b - level; // Ẽ(0) − level
        let disc = b * b - 4.0 * a * c;
        let largest = (-b + disc.max(0.0).sqrt()) / (2.0 * a);
        let s = if disc >= 0.0 && largest >= 0.0 {
            largest.min(1.0)
        } else {
            (-b / (2.0 * a)).clamp(0.0, 1.0)
        };
        for (v, r) in self.v.iter_mut().zip(rigid.iter()) {
            *v = *r + (*v - *r) * s;
        }
        self.velocities_stale = true;
        end - a - b + (b + a * s) * s
    }

    /// The shape-matching energy of [`Metrics::potential`] (after [`Self::compute_goals`]).
    pub(super) fn shape_energy(&self, h: f64) -> f64 {
        self.clusters
            .iter()
            .zip(&self.misfits)
            .map(|(c, e)| self.stiffness_of(c) / (2.0 * h * h) * e[0])
            .sum()
    }

    /// The stiffness α of a cluster's particles: a cluster lies within one body, whose
    /// particles share it.
    pub(super) fn stiffness_of(&self, c: &Cluster<D>) -> f64 {
        c.members.first().map_or(0.0, |&i| self.alpha[i])
    }

    /// Energy, momenta and the largest speed; the potential uses time step `h`.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] for an `h` that [`Self::step`] refuses (the potential
    /// divides by `h²`).
    pub fn metrics(&mut self, h: f64) -> Result<Metrics<D>, SimError> {
        check_time_step(h)?;
        self.ensure_goals(h);
        let mut out = Metrics {
            kinetic: 0.0,
            potential: self.shape_energy(h),
            linear_momentum: [0.0; D],
            angular_momentum: [0.0; 3],
            max_speed: 0.0,
        };
        for i in 0..self.x.len() {
            let (m, x, v) = (self.m[i], self.x[i], self.v[i]);
            out.kinetic += 0.5 * m * v.norm_squared();
            for k in 0..D {
                out.linear_momentum[k] += m * v[k];
            }
            let l = cross3(x, v);
            for k in 0..3 {
                out.angular_momentum[k] += m * l[k];
            }
            out.max_speed = out.max_speed.max(v.norm());
        }
        Ok(out)
    }
}

/// `Σ f(i)` over `0..n`, summed in runs of `run` terms in parallel where there are several,
/// then the runs' sums in order: the same rounding whatever the number of threads.
pub(super) fn chunked_sum(n: usize, run: usize, f: impl Fn(usize) -> [f64; 2] + Sync) -> [f64; 2] {
    let part = |k: usize| {
        let mut acc = [0.0; 2];
        for i in k * run..n.min((k + 1) * run) {
            let t = f(i);
            acc = [acc[0] + t[0], acc[1] + t[1]];
        }
        acc
    };
    let runs = n.div_ceil(run);
    let mut sum = [0.0; 2];
    // The runs' sums a block at a time, on the stack: a step allocates nothing here.
    let mut block = [[0.0; 2]; 64];
    for start in (0..runs).step_by(block.len()) {
        let parts = &mut block[..(runs - start).min(64)];
        if runs <= 1 {
            parts[0] = part(start);
        } else {
            crate::threads::install(|| {
                parts
                    .par_iter_mut()
                    .enumerate()
                    .for_each(|(k, p)| *p = part(start + k))
            });
        }
        for p in parts.iter() {
            sum = [sum[0] + p[0], sum[1] + p[1]];
        }
    }
    sum
}
