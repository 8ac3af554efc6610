//! Meshless deformable bodies by shape matching (Müller, Heidelberger, Teschner & Gross,
//! "Meshless deformations based on shape matching", SIGGRAPH 2005).
//!
//! Each body is a set of particles with masses, divided into (possibly overlapping)
//! clusters. Every step, each cluster's rest shape `qᵢ = x⁰ᵢ − x⁰_cm` is matched to the
//! current positions `pᵢ = xᵢ − x_cm` (mass-weighted, eq. 7): `A_pq = Σ mᵢ pᵢ qᵢᵀ`, `R` the
//! rotation of its polar decomposition (a proper rotation even for an inverted cluster), and
//! goal positions `gᵢ = T qᵢ + x_cm` with `T = R` (rigid), `β c A + (1 − β) R` with
//! `A = A_pq A_qq⁻¹` and `c = ‖Q⁰‖ / ‖A Q‖` (linear; the paper's eq. 9 has
//! `c = det(A)^(−1/d)`, which is not conservative, and switches to `R` where `det A ≤ 0`,
//! which makes the potential jump: both fed energy in, see `cluster.rs`), or the
//! quadratic `β Ã + (1 − β) [R 0 0]` on `q̃ = [q, q², cross terms]` (eq. 12–15). Particles in
//! several clusters take the mean of their goals. Integration (eq. 3):
//! `vᵢ += α (gᵢ − xᵢ)/h + h fᵢ/mᵢ`, `xᵢ += h vᵢ`.
//!
//! Conservation: a particle's mass is split evenly among its clusters, and every cluster
//! quantity (`x_cm`, `q`, `A_qq`) uses the split masses, so each cluster's goal displacements
//! sum to zero mass-weighted and `Σ mᵢ pᵢ (T qᵢ)ᵀ = A_pq Tᵀ` is symmetric for every `T`
//! above: with the exact polar rotation, linear and angular momentum are conserved to
//! rounding. The quadratic terms are centred (their mass-weighted mean subtracted) for the
//! same reason — the paper's uncentred `q̃` would move the centre of mass.
//!
//! Plasticity (eq. 16–17): per cluster, `S` the stretch of `A = A_pq A_qq⁻¹`; when
//! `‖S − I‖₂ > c_yield`, `S_p ← sym((I + min(h c_creep, 1) (S − I)) S_p)` normalised to
//! `det S_p = 1`;
//! when `‖S_p − I‖₂ > c_max`, `S_p` moves along the geodesic `S_p^t` (which keeps the
//! determinant 1) to the largest `t` with `‖S_p^t − I‖₂ = c_max`; the rest shape becomes
//! `S_p q⁰`.
//!
//! Energy: every goal is the closest point to the current shape of a set of shapes (rigid
//! copies, linear images of the rest size, quadratic images), so the pull
//! `α (gᵢ − xᵢ)/h` is the gradient of `Σ (α/2h²) wᵢ ‖g − x‖²` and the step is symplectic
//! Euler on a conservative system; contacts are resolved at the predicted positions through
//! the velocity (position-based, Müller et al. 2007: the push cancels the approach that
//! made the overlap; pushing positions without a velocity fed elastic energy in), plastic
//! flow is kept only when it lowers the elastic energy, drag is implicit, and walls,
//! contact impulses and damping only remove energy. Symplectic Euler keeps the modified
//! energy only approximately where the potential is not quadratic (rotations), and at large
//! steps not at all, so each step ends with an energy budget (`World::keep_energy`).
//!
//! The world adds gravity, a ground plane and box walls (restitution of the approach
//! speed, friction), pinned particles, per-particle forces and drag, particle–particle
//! contacts between bodies (spatial hash, inverse-mass weighted pushes, momentum-conserving
//! impulses) and the damping of position-based dynamics (Müller et al. 2007, §3.5). Steps
//! are deterministic whatever the number of threads: clusters and particles are processed
//! in parallel into their own slots, contacts serially in particle order. State is f64.

mod cluster;

use crate::alloc::{filled, reserve, with_capacity};
use crate::decomp::Decompose;
use crate::error::Error;
use crate::mat::{Mat, Vector};
use cluster::Cluster;
use rayon::prelude::*;
use std::collections::HashMap;

/// How a cluster's goal positions follow its matched motion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Mode {
    /// Goals from the best rotation only.
    Rigid,
    /// Blend of the best volume-preserving linear map and the rotation, by `beta` ∈ [0, 1].
    Linear {
        /// Weight of the linear map.
        beta: f64,
    },
    /// Blend of the best quadratic map and the rotation, by `beta` ∈ [0, 1].
    Quadratic {
        /// Weight of the quadratic map.
        beta: f64,
    },
}

/// How the rotation of `A_pq` is extracted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RotationMethod {
    /// The exact polar decomposition (via the SVD).
    Polar,
    /// Müller, Bender, Chentanez & Macklin 2016: a few iterations from last step's rotation.
    WarmStart {
        /// Iterations per step.
        iterations: u32,
    },
}

/// Plastic flow parameters (Müller et al. 2005, §4.4).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plasticity {
    /// Deformation `‖S − I‖₂` above which plastic flow starts.
    pub yield_limit: f64,
    /// Rate of plastic flow, per second.
    pub creep: f64,
    /// Largest plastic deformation `‖S_p − I‖₂`.
    pub max: f64,
}

/// A body to add to a [`World`].
#[derive(Clone, Debug)]
pub struct BodyDesc<const D: usize> {
    /// Rest (and initial) positions.
    pub positions: Vec<[f64; D]>,
    /// Initial velocities (empty: all zero).
    pub velocities: Vec<[f64; D]>,
    /// Masses (empty: all 1); positive.
    pub masses: Vec<f64>,
    /// Clusters as lists of particle indices within the body (empty: one cluster of all).
    pub clusters: Vec<Vec<usize>>,
    /// Goal mode.
    pub mode: Mode,
    /// Stiffness α ∈ [0, 1].
    pub stiffness: f64,
    /// Rotation extraction.
    pub rotation: RotationMethod,
    /// Plastic flow, if any.
    pub plasticity: Option<Plasticity>,
    /// Damping `k` ∈ [0, 1] of Müller et al. 2007 ("Position based dynamics", §3.5): every
    /// step removes the fraction `k` of each particle's velocity that departs from the body's
    /// rigid motion (the velocity field `v_cm + ω × r` with the body's linear and angular
    /// momentum), which conserves both momenta.
    pub damping: f64,
}

impl<const D: usize> BodyDesc<D> {
    /// A body of unit-mass particles at `positions`, one cluster, rigid, stiffness 1, no damping.
    pub fn new(positions: Vec<[f64; D]>) -> Self {
        BodyDesc {
            positions,
            velocities: Vec::new(),
            masses: Vec::new(),
            clusters: Vec::new(),
            mode: Mode::Rigid,
            stiffness: 1.0,
            rotation: RotationMethod::Polar,
            plasticity: None,
            damping: 0.0,
        }
    }
}

/// World-wide settings; `None` disables a feature.
#[derive(Clone, Debug, PartialEq)]
pub struct WorldParams<const D: usize> {
    /// Acceleration applied to every free particle.
    pub gravity: [f64; D],
    /// Height of the ground plane `x[1] = ground`.
    pub ground: Option<f64>,
    /// Box walls, lower and upper corner.
    pub walls: Option<([f64; D], [f64; D])>,
    /// Fraction of the approach speed kept (reversed) on wall contact, ∈ [0, 1].
    pub restitution: f64,
    /// Fraction of tangential velocity removed on wall contact, and of the relative tangential
    /// velocity of particles of two bodies in contact, per step, ∈ [0, 1].
    pub friction: f64,
    /// Particle radius for contacts between bodies.
    pub contact_radius: Option<f64>,
}

impl<const D: usize> WorldParams<D> {
    /// Check every setting.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] naming the first bad setting: non-finite gravity, ground or
    /// walls, walls whose lower corner is not below the upper one, restitution or friction
    /// outside [0, 1], a contact radius that is not positive or whose contact distance
    /// `2 · contact_radius` is not finite.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |name: &str, reason: String| {
            Err(Error::InvalidParameter {
                name: name.into(),
                reason,
            })
        };
        if self.gravity.iter().any(|g| !g.is_finite()) {
            return bad("gravity", format!("must be finite, got {:?}", self.gravity));
        }
        if let Some(g) = self.ground.filter(|g| !g.is_finite()) {
            return bad("ground", format!("must be finite, got {g}"));
        }
        if let Some((lo, hi)) = self.walls {
            if lo.iter().chain(&hi).any(|c| !c.is_finite()) || (0..D).any(|k| lo[k] >= hi[k]) {
                return bad(
                    "walls",
                    format!("must be finite with lower < upper, got {lo:?}, {hi:?}"),
                );
            }
        }
        for (name, value) in [
            ("restitution", self.restitution),
            ("friction", self.friction),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return bad(name, format!("must be in [0, 1], got {value}"));
            }
        }
        if let Some(r) = self.contact_radius {
            if !(r > 0.0 && (2.0 * r).is_finite()) {
                return bad(
                    "contact_radius",
                    format!("must be positive with 2 · contact_radius finite, got {r}"),
                );
            }
        }
        Ok(())
    }
}

impl<const D: usize> Default for WorldParams<D> {
    fn default() -> Self {
        WorldParams {
            gravity: [0.0; D],
            ground: None,
            walls: None,
            restitution: 0.0,
            friction: 0.0,
            contact_radius: None,
        }
    }
}

/// Per-step diagnostics of a [`World`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Metrics<const D: usize> {
    /// `½ Σ mᵢ ‖vᵢ‖²`.
    pub kinetic: f64,
    /// `Σ_c Σ_{i ∈ c} (αᵢ / 2h²) wᵢ ‖g_{c,i} − xᵢ‖²` over clusters `c` (split masses `wᵢ`,
    /// goals `g_{c,i}`), the shape-matching energy: its gradient is the pull of a step.
    pub potential: f64,
    /// `Σ mᵢ vᵢ`.
    pub linear_momentum: [f64; D],
    /// `Σ mᵢ xᵢ × vᵢ` (in 2D only the third component is non-zero).
    pub angular_momentum: [f64; 3],
    /// `max ‖vᵢ‖`.
    pub max_speed: f64,
}

/// Two overlapping particles of different bodies.
struct Contact<const D: usize> {
    i: usize,
    j: usize,
    normal: Vector<f64, D>,
    depth: f64,
}

struct BodyInfo {
    first: usize,
    len: usize,
    damping: f64,
}

/// A set of bodies stepped together.
pub struct World<const D: usize> {
    params: WorldParams<D>,
    x: Vec<Vector<f64, D>>,
    v: Vec<Vector<f64, D>>,
    m: Vec<f64>,
    alpha: Vec<f64>,
    body_of: Vec<u32>,
    pinned: Vec<bool>,
    force: Vec<Vector<f64, D>>,
    drag: Vec<f64>,
    bodies: Vec<BodyInfo>,
    clusters: Vec<Cluster<D>>,
    /// For each particle, the slots of its goals in `goals` (CSR: `slots[start[i]..start[i+1]]`).
    slot_start: Vec<usize>,
    slots: Vec<usize>,
    /// Goal of each (cluster, member), cluster after cluster.
    goals: Vec<Vector<f64, D>>,
    /// `[Σ wᵢ ‖xᵢ − gᵢ‖², Σ wᵢ vᵢ·(xᵢ − gᵢ)]` of each cluster, with its goals; the second is
    /// stale where `velocities_stale` says so.
    misfits: Vec<[f64; 2]>,
    velocities_stale: bool,
    cluster_offset: Vec<usize>,
    /// `goals` belong to the current positions (and plastic state): a step ends by computing
    /// them for its new positions, and the next step, [`World::metrics`] and
    /// [`World::goal_positions`] reuse them; overwriting positions or adding a body clears it.
    goals_fresh: bool,
    /// How far the modified energy `Ẽ` lies below what it may reach (negative: above it, a
    /// debt; see [`World::keep_energy`]); zero when the state is set (positions, velocities, bodies,
    /// pins or settings).
    slack: f64,
    /// `(h, (Ẽ, magnitude))` of the current state as the last step left it, which the next
    /// step of the same `h` starts from; anything that changes the state clears it.
    energy: Option<(f64, (f64, f64))>,
    /// Buffers a step reuses (next velocities, next positions, rigid motions), reserved
    /// fallibly at its start so that a step allocates nothing that could abort the process.
    spare_v: Vec<Vector<f64, D>>,
    spare_x: Vec<Vector<f64, D>>,
    spare_rigid: Vec<Vector<f64, D>>,
}

impl<const D: usize> World<D>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    /// An empty world.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] from [`WorldParams::validate`].
    pub fn new(params: WorldParams<D>) -> Result<Self, Error> {
        params.validate()?;
        Ok(World {
            params,
            x: Vec::new(),
            v: Vec::new(),
            m: Vec::new(),
            alpha: Vec::new(),
            body_of: Vec::new(),
            pinned: Vec::new(),
            force: Vec::new(),
            drag: Vec::new(),
            bodies: Vec::new(),
            clusters: Vec::new(),
            slot_start: filled(0, 1)?,
            slots: Vec::new(),
            goals: Vec::new(),
            misfits: Vec::new(),
            velocities_stale: false,
            cluster_offset: filled(0, 1)?,
            goals_fresh: false,
            slack: 0.0,
            energy: None,
            spare_v: Vec::new(),
            spare_x: Vec::new(),
            spare_rigid: Vec::new(),
        })
    }

    /// The world's settings.
    pub fn params(&self) -> &WorldParams<D> {
        &self.params
    }

    /// Change the world's settings.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] from [`WorldParams::validate`]; the settings are unchanged.
    pub fn set_params(&mut self, params: WorldParams<D>) -> Result<(), Error> {
        params.validate()?;
        self.params = params;
        self.slack = 0.0;
        self.energy = None;
        Ok(())
    }

    /// Add a body; returns its index.
    ///
    /// # Errors
    /// [`Error::InvalidBody`] naming the problem: no particles, lengths that differ,
    /// non-finite values, non-positive masses, out-of-range cluster indices, a particle in no
    /// cluster, parameters out of range.
    pub fn add_body(&mut self, body: BodyDesc<D>) -> Result<usize, Error> {
        let n = body.positions.len();
        let bad = |reason: String| Err(Error::InvalidBody { reason });
        if n == 0 {
            return bad("the body has no particles".into());
        }
        let masses = if body.masses.is_empty() {
            filled(1.0, n)?
        } else {
            body.masses
        };
        let vel = if body.velocities.is_empty() {
            filled([0.0; D], n)?
        } else {
            body.velocities
        };
        if masses.len() != n || vel.len() != n {
            return bad(format!(
                "{n} positions but {} masses and {} velocities",
                masses.len(),
                vel.len()
            ));
        }
        if let Some(i) = first_non_finite(&body.positions).or(first_non_finite(&vel)) {
            return bad(non_finite_reason(i));
        }
        if let Some(i) = masses.iter().position(|&m| !(m > 0.0 && m.is_finite())) {
            return bad(format!("mass {i} is not positive and finite"));
        }
        if !(0.0..=1.0).contains(&body.damping) {
            return bad(format!("damping {} is outside [0, 1]", body.damping));
        }
        if !(0.0..=1.0).contains(&body.stiffness) {
            return bad(format!("stiffness {} is outside [0, 1]", body.stiffness));
        }
        if let Mode::Linear { beta } | Mode::Quadratic { beta } = body.mode {
            if !(0.0..=1.0).contains(&beta) {
                return bad(format!("beta {beta} is outside [0, 1]"));
            }
        }
        if let Some(p) = body.plasticity {
            if ![p.yield_limit, p.creep, p.max]
                .iter()
                .all(|c| *c >= 0.0 && c.is_finite())
            {
                return bad("plasticity parameters must be non-negative and finite".into());
            }
        }
        let clusters = if body.clusters.is_empty() {
            let mut all = with_capacity(n)?;
            all.extend(0..n);
            let mut one = with_capacity(1)?;
            one.push(all);
            one
        } else {
            body.clusters
        };
        let mut count = filled(0usize, n)?;
        for (c, members) in clusters.iter().enumerate() {
            if members.is_empty() {
                return bad(format!("cluster {c} is empty"));
            }
            for &i in members {
                if i >= n {
                    return bad(format!("cluster {c} names particle {i} of {n}"));
                }
                count[i] += 1;
            }
        }
        if let Some(i) = count.iter().position(|&k| k == 0) {
            return bad(format!("particle {i} is in no cluster"));
        }
        let first = self.x.len();
        let index = self.bodies.len();
        // Everything the body needs is had first: a world that cannot take it stays as it was.
        let mut made = with_capacity(clusters.len())?;
        for members in &clusters {
            let mut global = with_capacity(members.len())?;
            global.extend(members.iter().map(|&i| first + i));
            let mut w = with_capacity(members.len())?;
            w.extend(members.iter().map(|&i| masses[i] / count[i] as f64));
            let mut rest = with_capacity(members.len())?;
            rest.extend(members.iter().map(|&i| Vector(body.positions[i])));
            made.push(Cluster::new(
                global,
                w,
                &rest,
                body.mode,
                body.rotation,
                body.plasticity,
            )?);
        }
        let layout = Slots::of(self.clusters.iter().chain(&made), first + n)?;
        reserve(&mut self.x, n)?;
        reserve(&mut self.v, n)?;
        reserve(&mut self.m, n)?;
        reserve(&mut self.alpha, n)?;
        reserve(&mut self.body_of, n)?;
        reserve(&mut self.pinned, n)?;
        reserve(&mut self.force, n)?;
        reserve(&mut self.drag, n)?;
        reserve(&mut self.clusters, clusters.len())?;
        reserve(&mut self.bodies, 1)?;
        for i in 0..n {
            self.x.push(Vector(body.positions[i]));
            self.v.push(Vector(vel[i]));
            self.m.push(masses[i]);
            self.alpha.push(body.stiffness);
            self.body_of.push(index as u32);
            self.pinned.push(false);
            self.force.push(Vector::zero());
            self.drag.push(0.0);
        }
        self.clusters.extend(made);
        self.bodies.push(BodyInfo {
            first,
            len: n,
            damping: body.damping,
        });
        Slots {
            cluster_offset: self.cluster_offset,
            slot_start: self.slot_start,
            slots: self.slots,
            goals: self.goals,
            misfits: self.misfits,
        } = layout;
        self.goals_fresh = false;
        self.slack = 0.0;
        self.energy = None;
        Ok(index)
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// True when the world has no particles.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Number of bodies.
    pub fn body_count(&self) -> usize {
        self.bodies.len()
    }

    /// Particle range `(first, len)` of body `b`.
    pub fn body_range(&self, b: usize) -> (usize, usize) {
        (self.bodies[b].first, self.bodies[b].len)
    }

    /// Positions of all particles, body after body.
    pub fn positions(&self) -> &[Vector<f64, D>] {
        &self.x
    }

    /// Velocities of all particles.
    pub fn velocities(&self) -> &[Vector<f64, D>] {
        &self.v
    }

    /// Masses of all particles.
    pub fn masses(&self) -> &[f64] {
        &self.m
    }

    /// Overwrite every position (for example to start from a deformed state), checked as
    /// [`Self::add_body`] checks a body's.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] naming `positions` when `x` does not have one row per
    /// particle or holds a NaN or infinity; nothing is changed.
    pub fn set_positions(&mut self, x: &[[f64; D]]) -> Result<(), Error> {
        self.check_rows("positions", x)?;
        copy_rows(self.positions_mut(), x);
        Ok(())
    }

    /// Overwrite every velocity, checked as [`Self::set_positions`].
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] naming `velocities`, as [`Self::set_positions`].
    pub fn set_velocities(&mut self, v: &[[f64; D]]) -> Result<(), Error> {
        self.check_rows("velocities", v)?;
        copy_rows(self.velocities_mut(), v);
        Ok(())
    }

    fn check_rows(&self, name: &str, rows: &[[f64; D]]) -> Result<(), Error> {
        let reason = if rows.len() != self.x.len() {
            format!(
                "needs {} rows (one per particle), got {}",
                self.x.len(),
                rows.len()
            )
        } else if let Some(i) = first_non_finite(rows) {
            format!("must be finite: {}", non_finite_reason(i))
        } else {
            return Ok(());
        };
        Err(Error::InvalidParameter {
            name: name.into(),
            reason,
        })
    }

    /// Overwrite positions in place; unchecked (a non-finite one makes the next step fail
    /// with [`Error::Overflow`]): [`Self::set_positions`] checks them.
    pub fn positions_mut(&mut self) -> &mut [Vector<f64, D>] {
        self.goals_fresh = false;
        self.slack = 0.0;
        self.energy = None;
        &mut self.x
    }

    /// Overwrite velocities in place; unchecked ([`Self::set_velocities`] checks them).
    pub fn velocities_mut(&mut self) -> &mut [Vector<f64, D>] {
        self.slack = 0.0;
        self.energy = None;
        self.velocities_stale = true;
        &mut self.v
    }

    /// Pin (or release) particle `i`: a pinned particle does not move.
    pub fn set_pinned(&mut self, i: usize, pinned: bool) {
        self.slack = 0.0;
        self.energy = None;
        self.velocities_stale = true;
        self.pinned[i] = pinned;
        if pinned {
            self.v[i] = Vector::zero();
        }
    }

    /// An external force on particle `i` and a drag coefficient (force `−drag · v`), so that a
    /// user can pull a body. Drag is integrated implicitly (`v / (1 + h · drag / m)`), so that
    /// it only ever removes energy, however large.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a non-finite force or a drag that is negative or not
    /// finite; nothing is changed.
    pub fn set_force(&mut self, i: usize, force: [f64; D], drag: f64) -> Result<(), Error> {
        if force.iter().any(|f| !f.is_finite()) {
            return Err(Error::InvalidParameter {
                name: "force".into(),
                reason: format!("must be finite, got {force:?}"),
            });
        }
        if !(drag >= 0.0 && drag.is_finite()) {
            return Err(Error::InvalidParameter {
                name: "drag".into(),
                reason: format!("must be non-negative and finite, got {drag}"),
            });
        }
        self.force[i] = Vector(force);
        self.energy = None;
        self.drag[i] = drag;
        Ok(())
    }

    /// The plastic deformation `S_p` of each cluster, cluster after cluster.
    ///
    /// # Errors
    /// [`Error::OutOfMemory`] where the result cannot be allocated.
    pub fn plastic_deformations(&self) -> Result<Vec<Mat<f64, D>>, Error> {
        let mut out = with_capacity(self.clusters.len())?;
        out.extend(self.clusters.iter().map(|c| c.sp));
        Ok(out)
    }

    /// Compute every cluster's goals from the current positions.
    fn compute_goals(&mut self, h: f64, update_state: bool) {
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
    fn goal_of(&self, i: usize) -> Vector<f64, D> {
        let s = &self.slots[self.slot_start[i]..self.slot_start[i + 1]];
        let mut g = Vector::zero();
        for &k in s {
            g = g + self.goals[k];
        }
        g / s.len() as f64
    }

    /// Goals for the current positions, unless the last step left them (see `goals_fresh`).
    fn ensure_goals(&mut self, h: f64) {
        if !self.goals_fresh {
            self.compute_goals(h, false);
            self.goals_fresh = true;
            self.velocities_stale = false;
        }
    }

    /// The clusters' `Σ wᵢ vᵢ·(xᵢ − gᵢ)` for the current velocities (after
    /// [`Self::ensure_goals`]).
    fn ensure_velocity_sums(&mut self) {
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
    /// level [`Self::keep_energy`] describes.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] when `h` is not a positive normal number (a subnormal `h`
    /// has no finite reciprocal); [`Error::Overflow`] when the step would leave a non-finite
    /// position or velocity. Either way the world is left as it was.
    pub fn step(&mut self, h: f64) -> Result<(), Error> {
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
            return Err(Error::Overflow { particle: i });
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
    fn gradient(&self, i: usize, h: f64) -> Vector<f64, D> {
        if self.pinned[i] {
            return Vector::zero();
        }
        (self.x[i] - self.goal_of(i)) * (self.alpha[i] * self.m[i] / (h * h))
            - Vector(self.params.gravity) * self.m[i]
            - self.force[i]
    }

    /// The modified energy `Ẽ = E − (h/2) Σ vᵢ·∇ᵢU` of the current state (after
    /// [`Self::ensure_goals`]), with `E = ½ Σ mᵢ ‖vᵢ‖² + U_shape − Σ mᵢ g·xᵢ`: symplectic
    /// Euler (`v⁺ = v − h ∇U(x) / m`, `x⁺ = x + h v⁺`) conserves it exactly when `U` is
    /// quadratic, while `E` itself swings by up to the whole energy in play at α = 1. Also
    /// the sum of the terms' magnitudes, which bounds its rounding.
    fn shadow_energy(&self, h: f64) -> (f64, f64) {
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
    fn keep_energy(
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
    fn scale_deformation(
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

    /// Müller et al. 2007, §3.5: per body with damping `k`, `vᵢ += k (v_cm + ω × rᵢ − vᵢ)`
    /// with `rᵢ = xᵢ − x_cm` and `ω = I⁻¹ Σ mᵢ rᵢ × vᵢ` (pseudo-inverse for collinear
    /// bodies). The correction carries no linear momentum (`Σ mᵢ (v_cm − vᵢ) = 0`,
    /// `Σ mᵢ rᵢ = 0`) and no angular momentum (`Σ mᵢ rᵢ × (ω × rᵢ) = I ω`), and removes
    /// kinetic energy (it moves `v` toward its mass-weighted projection on rigid motions).
    /// Pinned particles are left out.
    /// `rigid` is scratch room for the rigid motion of a body (reserved by the step).
    fn damp(&self, v: &mut [Vector<f64, D>], rigid: &mut Vec<Vector<f64, D>>) {
        for b in self.bodies.iter().filter(|b| b.damping > 0.0) {
            rigid.clear();
            rigid.resize(b.len, Vector::zero());
            self.rigid_part(b, v, rigid);
            for i in (b.first..b.first + b.len).filter(|&i| !self.pinned[i]) {
                v[i] = v[i] + (rigid[i - b.first] - v[i]) * b.damping;
            }
        }
    }

    /// [`Self::rigid_part`] of each of `bodies` (contiguous, in order) into `out`, halves in
    /// parallel: no list of the bodies' parts to allocate.
    fn rigid_parts_in_parallel(&self, bodies: &[BodyInfo], out: &mut [Vector<f64, D>]) {
        if let [b] = bodies {
            return self.rigid_part(b, &self.v, out);
        }
        let (left, right) = bodies.split_at(bodies.len() / 2);
        let (a, b) = out.split_at_mut(left.iter().map(|b| b.len).sum());
        rayon::join(
            || self.rigid_parts_in_parallel(left, a),
            || self.rigid_parts_in_parallel(right, b),
        );
    }

    /// The rigid motion `v_cm + ω × rᵢ` of body `b`'s free particles under velocities `v`
    /// (`rᵢ = xᵢ − x_cm`, `ω = I⁻¹ Σ mᵢ rᵢ × vᵢ`, pseudo-inverse for collinear bodies): the
    /// mass-weighted projection of `v` onto rigid motions, which has the same linear and
    /// angular momentum. Written into `out` (the body's particles) at the free particles.
    fn rigid_part(&self, b: &BodyInfo, v: &[Vector<f64, D>], out: &mut [Vector<f64, D>]) {
        let free = || (b.first..b.first + b.len).filter(|&i| !self.pinned[i]);
        let mass: f64 = free().map(|i| self.m[i]).sum();
        if free().next().is_none() {
            return;
        }
        let (mut xc, mut vc) = (Vector::<f64, D>::zero(), Vector::<f64, D>::zero());
        for i in free() {
            xc = xc + self.x[i] * self.m[i];
            vc = vc + v[i] * self.m[i];
        }
        let (xc, vc) = (xc / mass, vc / mass);
        let (mut l, mut inertia) = ([0.0; 3], Mat::<f64, 3>::zero());
        for i in free() {
            let r = embed(self.x[i] - xc);
            let li = cross3(self.x[i] - xc, v[i]);
            let r2 = r.norm_squared();
            for a in 0..3 {
                l[a] += self.m[i] * li[a];
                for c in 0..3 {
                    let delta = if a == c { r2 } else { 0.0 };
                    inertia.0[a][c] += self.m[i] * (delta - r[a] * r[c]);
                }
            }
        }
        let omega = pinv3(&inertia) * Vector(l);
        for i in free() {
            let spin = cross3(Vector(omega.0), embed(self.x[i] - xc));
            out[i - b.first] = vc + Vector(core::array::from_fn(|k| spin[k]));
        }
    }

    /// Particles behind a wall are put back on it; the normal velocity at which they came
    /// (`before`, their velocity at the start of the step), if toward the wall, is reversed
    /// and scaled by the restitution, any other normal velocity removed, and the tangential
    /// velocity reduced by the friction. Bouncing the velocity of the step instead would give
    /// a resting particle the bounce of one step of gravity every step, so it never settled.
    /// Returns whether any particle was behind a wall.
    fn walls(&mut self, before: &[Vector<f64, D>]) -> bool {
        let (e, mu) = (self.params.restitution, self.params.friction);
        // (axis, position, side +1 lower / -1 upper): the ground and two walls per axis, on
        // the stack (D ≤ 3).
        let mut planes = [(0usize, 0.0, 0.0); 7];
        let mut count = 0;
        if let Some(g) = self.params.ground {
            planes[count] = (1, g, 1.0);
            count += 1;
        }
        if let Some((lo, hi)) = self.params.walls {
            for k in 0..D {
                planes[count] = (k, lo[k], 1.0);
                planes[count + 1] = (k, hi[k], -1.0);
                count += 2;
            }
        }
        let planes = &planes[..count];
        let mut acted = false;
        if planes.is_empty() {
            return acted;
        }
        for i in 0..self.x.len() {
            if self.pinned[i] {
                continue;
            }
            for &(axis, pos, side) in planes {
                if (self.x[i][axis] - pos) * side < 0.0 {
                    acted = true;
                    self.x[i][axis] = pos;
                    if self.v[i][axis] * side < 0.0 {
                        self.v[i][axis] = -e * (before[i][axis] * side).min(0.0) * side;
                    }
                    for k in 0..D {
                        if k != axis {
                            self.v[i][k] *= 1.0 - mu;
                        }
                    }
                }
            }
        }
        acted
    }

    /// Overlapping pairs of particles of different bodies at positions `x`, with the unit
    /// normal from the first to the second and the overlap. A broad phase on the bodies'
    /// bounding boxes leaves out every body that touches no other, so separated bodies cost
    /// only their boxes.
    fn contact_pairs(&self, x: &[Vector<f64, D>], r: f64) -> Result<Vec<Contact<D>>, Error> {
        let reach = 2.0 * r;
        let mut boxes: Vec<([f64; D], [f64; D])> = with_capacity(self.bodies.len())?;
        boxes.extend(self.bodies.iter().map(|b| {
            let (mut lo, mut hi) = ([f64::INFINITY; D], [f64::NEG_INFINITY; D]);
            for p in &x[b.first..b.first + b.len] {
                for k in 0..D {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
            (lo, hi)
        }));
        let mut touching = filled(false, self.bodies.len())?;
        for a in 0..boxes.len() {
            for b in a + 1..boxes.len() {
                let overlap = (0..D).all(|k| {
                    boxes[a].0[k] <= boxes[b].1[k] + reach && boxes[b].0[k] <= boxes[a].1[k] + reach
                });
                if overlap {
                    touching[a] = true;
                    touching[b] = true;
                }
            }
        }
        let mut candidates = Vec::new();
        for (b, _) in self.bodies.iter().zip(&touching).filter(|(_, &t)| t) {
            reserve(&mut candidates, b.len)?;
            candidates.extend(b.first..b.first + b.len);
        }
        let mut pairs = Vec::new();
        if candidates.is_empty() {
            return Ok(pairs);
        }
        let key = |p: &Vector<f64, D>| -> [i64; D] {
            core::array::from_fn(|k| (p[k] / reach).floor() as i64)
        };
        let mut grid: HashMap<[i64; D], Vec<usize>> = HashMap::new();
        grid.try_reserve(candidates.len())
            .map_err(|_| Error::OutOfMemory {
                bytes: candidates
                    .len()
                    .saturating_mul(size_of::<([i64; D], Vec<usize>)>()),
            })?;
        for &i in &candidates {
            let cell = grid.entry(key(&x[i])).or_default();
            reserve(cell, 1)?;
            cell.push(i);
        }
        // The 3^D neighbouring cells' offsets, made as they are visited.
        let offset = |mut c: usize| -> [i64; D] {
            core::array::from_fn(|_| {
                let o = (c % 3) as i64 - 1;
                c /= 3;
                o
            })
        };
        for &i in &candidates {
            let base = key(&x[i]);
            for off in (0..3usize.pow(D as u32)).map(offset) {
                let k: [i64; D] = core::array::from_fn(|d| base[d] + off[d]);
                let Some(list) = grid.get(&k) else { continue };
                for &j in list {
                    if j <= i || self.body_of[i] == self.body_of[j] {
                        continue;
                    }
                    let d = x[j] - x[i];
                    let dist = d.norm();
                    if dist >= reach || dist == 0.0 {
                        continue;
                    }
                    if self.pinned[i] && self.pinned[j] {
                        continue;
                    }
                    reserve(&mut pairs, 1)?;
                    pairs.push(Contact {
                        i,
                        j,
                        normal: d / dist,
                        depth: reach - dist,
                    });
                }
            }
        }
        Ok(pairs)
    }

    /// Inverse mass, 0 for a pinned particle.
    fn inverse_mass(&self, i: usize) -> f64 {
        if self.pinned[i] {
            0.0
        } else {
            1.0 / self.m[i]
        }
    }

    /// The displacement of every particle that separates the contacts: each pair's overlap
    /// split by inverse mass (equal and opposite momentum) and divided by the larger number
    /// of contacts of its two particles, so that a particle in several contacts is not
    /// pushed several times over (which would make the step unstable).
    fn contact_pushes(&self, pairs: &[Contact<D>]) -> Result<Vec<Vector<f64, D>>, Error> {
        let mut count = filled(0u32, self.x.len())?;
        for c in pairs {
            count[c.i] += 1;
            count[c.j] += 1;
        }
        let mut push = filled(Vector::zero(), self.x.len())?;
        for c in pairs {
            let (wi, wj) = (self.inverse_mass(c.i), self.inverse_mass(c.j));
            let share = c.depth / ((wi + wj) * count[c.i].max(count[c.j]) as f64);
            push[c.i] = push[c.i] - c.normal * (share * wi);
            push[c.j] = push[c.j] + c.normal * (share * wj);
        }
        Ok(push)
    }

    /// Removes the approaching normal velocity of every contact by equal and opposite
    /// impulses (inelastic contact), then the fraction `friction` of the pair's relative
    /// tangential velocity, as the walls do: bodies resting on each other stop sliding.
    /// Equal and opposite, each impulse keeps the linear momentum and only removes kinetic
    /// energy (it shrinks a relative velocity); in pair order.
    fn contact_impulses(&self, pairs: &[Contact<D>], v: &mut [Vector<f64, D>]) {
        let mu = self.params.friction;
        for c in pairs {
            let (wi, wj) = (self.inverse_mass(c.i), self.inverse_mass(c.j));
            let vn = (v[c.j] - v[c.i]).dot(c.normal);
            if vn < 0.0 {
                let impulse = -vn / (wi + wj);
                v[c.i] = v[c.i] - c.normal * (impulse * wi);
                v[c.j] = v[c.j] + c.normal * (impulse * wj);
            }
            if mu > 0.0 {
                let rel = v[c.j] - v[c.i];
                let tangential = rel - c.normal * rel.dot(c.normal);
                let impulse = tangential * (mu / (wi + wj));
                v[c.i] = v[c.i] + impulse * wi;
                v[c.j] = v[c.j] - impulse * wj;
            }
        }
    }

    /// The combined goal position of every particle for the current state (no plastic update).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for an `h` that [`Self::step`] refuses;
    /// [`Error::OutOfMemory`] where the result cannot be allocated.
    pub fn goal_positions(&mut self, h: f64) -> Result<Vec<Vector<f64, D>>, Error> {
        check_time_step(h)?;
        self.ensure_goals(h);
        let mut out = with_capacity(self.x.len())?;
        out.extend((0..self.x.len()).map(|i| self.goal_of(i)));
        Ok(out)
    }

    /// The shape-matching energy of [`Metrics::potential`] (after [`Self::compute_goals`]).
    fn shape_energy(&self, h: f64) -> f64 {
        self.clusters
            .iter()
            .zip(&self.misfits)
            .map(|(c, e)| self.stiffness_of(c) / (2.0 * h * h) * e[0])
            .sum()
    }

    /// The stiffness α of a cluster's particles: a cluster lies within one body, whose
    /// particles share it.
    fn stiffness_of(&self, c: &Cluster<D>) -> f64 {
        c.members.first().map_or(0.0, |&i| self.alpha[i])
    }

    /// Energy, momenta and the largest speed; the potential uses time step `h`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for an `h` that [`Self::step`] refuses (the potential
    /// divides by `h²`).
    pub fn metrics(&mut self, h: f64) -> Result<Metrics<D>, Error> {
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

/// A time step every entry point that takes one accepts: positive, finite and normal (a
/// subnormal `h` has no finite reciprocal, and the shape-matching potential divides by `h²`).
fn check_time_step(h: f64) -> Result<(), Error> {
    if h.is_normal() && h > 0.0 {
        return Ok(());
    }
    Err(Error::InvalidParameter {
        name: "h".into(),
        reason: format!("(the time step) must be positive, finite and normal, got {h}"),
    })
}

/// The first particle whose coordinates are not all finite.
fn first_non_finite<const D: usize>(rows: &[[f64; D]]) -> Option<usize> {
    rows.iter().position(|p| p.iter().any(|c| !c.is_finite()))
}

/// What a body and the state setters say of a NaN or infinite coordinate.
fn non_finite_reason(particle: usize) -> String {
    format!("particle {particle} has a non-finite position or velocity")
}

/// `x × v` with 2D vectors embedded in the plane z = 0.
fn cross3<const D: usize>(x: Vector<f64, D>, v: Vector<f64, D>) -> [f64; 3] {
    let g = |a: Vector<f64, D>, k: usize| if k < D { a[k] } else { 0.0 };
    let (a, b) = ([g(x, 0), g(x, 1), g(x, 2)], [g(v, 0), g(v, 1), g(v, 2)]);
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// A vector of the plane z = 0 (2D) or of space (3D) as a 3-vector.
fn embed<const D: usize>(r: Vector<f64, D>) -> Vector<f64, 3> {
    Vector(core::array::from_fn(|k| if k < D { r[k] } else { 0.0 }))
}

/// Pseudo-inverse of a symmetric positive semi-definite 3×3 matrix (an inertia tensor):
/// eigenvalues at or below `1e-12 λ_max` are dropped (collinear bodies).
fn pinv3(a: &Mat<f64, 3>) -> Mat<f64, 3> {
    let e = a.eigh();
    let top = e.values[2];
    let inv = Vector(
        e.values
            .0
            .map(|l| if l > 1e-12 * top { 1.0 / l } else { 0.0 }),
    );
    e.vectors * Mat::from_diagonal(inv) * e.vectors.transpose()
}

/// `Σ f(i)` over `0..n`, summed in runs of `run` terms in parallel where there are several,
/// then the runs' sums in order: the same rounding whatever the number of threads.
fn chunked_sum(n: usize, run: usize, f: impl Fn(usize) -> [f64; 2] + Sync) -> [f64; 2] {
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

/// Where the goals of each cluster and each particle lie in `World::goals` (see the
/// fields of the same names there), made for a new set of clusters before the world takes
/// them.
struct Slots<const D: usize> {
    cluster_offset: Vec<usize>,
    slot_start: Vec<usize>,
    slots: Vec<usize>,
    goals: Vec<Vector<f64, D>>,
    misfits: Vec<[f64; 2]>,
}

impl<const D: usize> Slots<D> {
    /// The layout of `clusters` over `n` particles: each particle's slots in cluster order
    /// (a counting sort, so no list per particle).
    fn of<'a>(
        clusters: impl Iterator<Item = &'a Cluster<D>> + Clone,
        n: usize,
    ) -> Result<Self, Error> {
        let mut cluster_offset = with_capacity(clusters.clone().count() + 1)?;
        cluster_offset.push(0);
        let mut slot_start = filled(0, n + 1)?;
        let mut total = 0;
        for c in clusters.clone() {
            total += c.members.len();
            cluster_offset.push(total);
            for &i in &c.members {
                slot_start[i + 1] += 1;
            }
        }
        for i in 0..n {
            slot_start[i + 1] += slot_start[i];
        }
        let mut next = with_capacity(n)?;
        next.extend_from_slice(&slot_start[..n]);
        let mut slots = filled(0, total)?;
        let mut slot = 0;
        for c in clusters {
            for &i in &c.members {
                slots[next[i]] = slot;
                next[i] += 1;
                slot += 1;
            }
        }
        Ok(Slots {
            misfits: filled([0.0; 2], cluster_offset.len() - 1)?,
            goals: filled(Vector::zero(), total)?,
            cluster_offset,
            slot_start,
            slots,
        })
    }
}

/// Consecutive clusters with their goals (`goals` starts at the first one's offset) and
/// misfits: split in halves to be matched in parallel, with no list of parts to allocate.
struct ClusterRun<'a, const D: usize> {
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
    /// Every cluster's goals and misfits from positions `x` and velocities `v`, in order.
    fn goals(self, x: &[Vector<f64, D>], v: &[Vector<f64, D>], h: f64, update_state: bool) {
        let mut rest = self.goals;
        for (k, (c, e)) in self.clusters.iter_mut().zip(self.misfits).enumerate() {
            let len = self.offsets[k + 1] - self.offsets[k];
            let (out, tail) = std::mem::take(&mut rest).split_at_mut(len);
            *e = c.goals(x, v, out, h, update_state);
            rest = tail;
        }
    }

    /// [`Self::goals`], halves in parallel down to runs of `PARALLEL_CLUSTERS / 2`.
    fn goals_in_parallel(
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

fn copy_rows<const D: usize>(dst: &mut [Vector<f64, D>], src: &[[f64; D]]) {
    dst.iter_mut().zip(src).for_each(|(p, q)| *p = Vector(*q));
}

/// Below these sizes a step runs on the calling thread.
const PARALLEL_CLUSTERS: usize = 32;
const PARALLEL_PARTICLES: usize = 2048;

/// Overlapping grid clusters as in the paper: for every occupied cell of a grid of spacing
/// `cell`, the particles of the 2×2(×2) block of cells starting there. Clusters with fewer
/// than `D + 1` particles are dropped unless that leaves a particle in no cluster.
///
/// # Errors
/// [`Error::OutOfMemory`] where the clusters cannot be allocated.
pub fn grid_clusters<const D: usize>(
    positions: &[[f64; D]],
    cell: f64,
) -> Result<Vec<Vec<usize>>, Error> {
    let n = positions.len();
    let key = |p: &[f64; D]| -> [i64; D] { core::array::from_fn(|k| (p[k] / cell).floor() as i64) };
    let mut keys = with_capacity(n)?;
    keys.extend(positions.iter().map(key));
    // The particles sorted by cell, in index order within one: each cell is a run of them.
    let mut order = with_capacity(n)?;
    order.extend(0..n);
    order.sort_unstable_by_key(|&i| (keys[i], i));
    let mut cells: Vec<([i64; D], usize)> = Vec::new(); // (cell, where its run starts)
    for (at, &i) in order.iter().enumerate() {
        if cells.last().is_none_or(|c| c.0 != keys[i]) {
            reserve(&mut cells, 1)?;
            cells.push((keys[i], at));
        }
    }
    let run = |c: usize| {
        let end = cells.get(c + 1).map_or(n, |next| next.1);
        &order[cells[c].1..end]
    };
    let mut out: Vec<Vec<usize>> = Vec::new();
    let mut covered = filled(false, n)?;
    for &(base, _) in &cells {
        let mut members = Vec::new();
        for c in 0..(1usize << D) {
            let k: [i64; D] = core::array::from_fn(|d| base[d] + ((c >> d) & 1) as i64);
            if let Ok(at) = cells.binary_search_by(|probe| probe.0.cmp(&k)) {
                let list = run(at);
                reserve(&mut members, list.len())?;
                members.extend_from_slice(list);
            }
        }
        members.sort_unstable();
        if members.len() > D {
            for &i in &members {
                covered[i] = true;
            }
            reserve(&mut out, 1)?;
            out.push(members);
        }
    }
    // Particles of sparse regions join one cluster of all the uncovered ones.
    let uncovered = covered.iter().filter(|&&c| !c).count();
    if uncovered > 0 {
        let mut rest = with_capacity(uncovered)?;
        rest.extend((0..n).filter(|&i| !covered[i]));
        reserve(&mut out, 1)?;
        out.push(rest);
    }
    Ok(out)
}
