//! What a registration takes and gives: the method, the robust kernel and the other
//! options (each checked before anything runs), the starts, the pose, the status and the
//! result.

use super::target::{Search, Target, Tree};
use crate::error::Error;
use crate::lane::Real;
use crate::mat::{Mat, Vector};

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

/// Options of [`super::icp`].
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
    pub(super) fn apply(&self, x: &[f64; D]) -> Vector<f64, D> {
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

/// The result of [`super::icp`]: the winning start's final pose and its correspondences.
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

pub(super) fn invalid(name: &str, reason: &str) -> Error {
    Error::InvalidParameter {
        name: name.into(),
        reason: reason.into(),
    }
}

pub(super) fn check_options<const D: usize>(
    opts: &IcpOptions,
    target: &Target<D>,
) -> Result<(), Error>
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
