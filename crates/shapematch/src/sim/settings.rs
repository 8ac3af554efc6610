//! What a world and its bodies are made of: the settings, each checked where it is given,
//! and the metrics a world reports.

use super::error::SimError;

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

/// A body to add to a [`super::World`].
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
    /// [`SimError::InvalidParameter`] naming the first bad setting: non-finite gravity, ground or
    /// walls, walls whose lower corner is not below the upper one, restitution or friction
    /// outside [0, 1], a contact radius that is not positive or whose contact distance
    /// `2 · contact_radius` is not finite.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |name: &str, reason: String| {
            Err(SimError::InvalidParameter {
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

/// Per-step diagnostics of a [`super::World`].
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
