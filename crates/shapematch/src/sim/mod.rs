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
//!
//! Refusals are the simulator's own [`SimError`], which `?` (or `into`) turns into the
//! crate's [`crate::Error`] with the same message.

mod cluster;
mod contacts;
mod damping;
mod energy;
mod error;
mod grid;
mod settings;
mod slots;
mod step;
mod walls;

pub use error::SimError;
pub use grid::grid_clusters;
pub use settings::{BodyDesc, Metrics, Mode, Plasticity, RotationMethod, WorldParams};

use crate::alloc::{filled, reserve, with_capacity};
use crate::decomp::Decompose;

use crate::mat::{Mat, Vector};
use cluster::Cluster;
use slots::Slots;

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
    /// [`SimError::InvalidParameter`] from [`WorldParams::validate`].
    pub fn new(params: WorldParams<D>) -> Result<Self, SimError> {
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
    /// [`SimError::InvalidParameter`] from [`WorldParams::validate`]; the settings are unchanged.
    pub fn set_params(&mut self, params: WorldParams<D>) -> Result<(), SimError> {
        params.validate()?;
        self.params = params;
        self.slack = 0.0;
        self.energy = None;
        Ok(())
    }

    /// Add a body; returns its index.
    ///
    /// # Errors
    /// [`SimError::InvalidBody`] naming the problem: no particles, lengths that differ,
    /// non-finite values, non-positive masses, out-of-range cluster indices, a particle in no
    /// cluster, parameters out of range.
    pub fn add_body(&mut self, body: BodyDesc<D>) -> Result<usize, SimError> {
        let n = body.positions.len();
        let bad = |reason: String| Err(SimError::InvalidBody { reason });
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
        let layout = Slots::of(&made, first, n, self.goals.len())?;
        layout.reserve_in(self)?;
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
        layout.append_to(self);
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
    /// [`SimError::InvalidParameter`] naming `positions` when `x` does not have one row per
    /// particle or holds a NaN or infinity; nothing is changed.
    pub fn set_positions(&mut self, x: &[[f64; D]]) -> Result<(), SimError> {
        self.check_rows("positions", x)?;
        copy_rows(self.positions_mut(), x);
        Ok(())
    }

    /// Overwrite every velocity, checked as [`Self::set_positions`].
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] naming `velocities`, as [`Self::set_positions`].
    pub fn set_velocities(&mut self, v: &[[f64; D]]) -> Result<(), SimError> {
        self.check_rows("velocities", v)?;
        copy_rows(self.velocities_mut(), v);
        Ok(())
    }

    fn check_rows(&self, name: &str, rows: &[[f64; D]]) -> Result<(), SimError> {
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
        Err(SimError::InvalidParameter {
            name: name.into(),
            reason,
        })
    }

    /// Overwrite positions in place; unchecked (a non-finite one makes the next step fail
    /// with [`SimError::Overflow`]): [`Self::set_positions`] checks them.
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
    /// [`SimError::InvalidParameter`] for a non-finite force or a drag that is negative or not
    /// finite; nothing is changed.
    pub fn set_force(&mut self, i: usize, force: [f64; D], drag: f64) -> Result<(), SimError> {
        if force.iter().any(|f| !f.is_finite()) {
            return Err(SimError::InvalidParameter {
                name: "force".into(),
                reason: format!("must be finite, got {force:?}"),
            });
        }
        if !(drag >= 0.0 && drag.is_finite()) {
            return Err(SimError::InvalidParameter {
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
    /// [`SimError::OutOfMemory`] where the result cannot be allocated.
    pub fn plastic_deformations(&self) -> Result<Vec<Mat<f64, D>>, SimError> {
        let mut out = with_capacity(self.clusters.len())?;
        out.extend(self.clusters.iter().map(|c| c.sp));
        Ok(out)
    }
}

/// A time step every entry point that takes one accepts: positive, finite and normal (a
/// subnormal `h` has no finite reciprocal, and the shape-matching potential divides by `h²`).
fn check_time_step(h: f64) -> Result<(), SimError> {
    if h.is_normal() && h > 0.0 {
        return Ok(());
    }
    Err(SimError::InvalidParameter {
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

fn copy_rows<const D: usize>(dst: &mut [Vector<f64, D>], src: &[[f64; D]]) {
    dst.iter_mut().zip(src).for_each(|(p, q)| *p = Vector(*q));
}

/// Below these sizes a step runs on the calling thread.
const PARALLEL_CLUSTERS: usize = 32;
const PARALLEL_PARTICLES: usize = 2048;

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
