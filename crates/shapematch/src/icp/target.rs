//! The registration's target: its points, the k-d tree over them (built once, then shared by
//! every iteration and every start), its normals and its median point spacing.

use super::check_finite;
use crate::alloc::with_capacity;
use crate::decomp::batch;
use crate::error::Error;
use crate::lane::Real;
use crate::mat::Vector;
use core::num::NonZeroUsize;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

/// Queries per parallel job: fixed, so the work (and every result) does not depend on the
/// thread count.
pub(crate) const CHUNK: usize = 1024;

/// Neighbours (the point itself included) whose covariance gives a point's normal.
pub const NORMAL_NEIGHBOURS: usize = 10;

/// A k-d tree over `D`-dimensional f64 points: [`kiddo`]'s immutable tree (the fastest to
/// query, and a target never changes), for the two dimensions the core supports.
pub struct Tree<const D: usize>(ImmutableKdTree<f64, D>);

/// The queries of a [`Tree`].
pub trait Search<const D: usize>: Sized + Send + Sync {
    /// A tree over `points` (at most 2³² − 1 of them).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] when the points are too many for the tree's indices.
    fn build(points: &[[f64; D]]) -> Result<Self, Error>;
    /// The squared distance to the nearest point at most `√r2` away (the boundary included)
    /// and its index: the search prunes every cell beyond, so a query far from all points
    /// costs little.
    fn nearest_within(&self, q: &[f64; D], r2: f64) -> Option<(f64, u32)>;
    /// The indices and squared distances of the `k ≥ 1` nearest points, nearest first.
    fn nearest_k(&self, q: &[f64; D], k: NonZeroUsize) -> Vec<(u32, f64)>;
    /// The indices of every point at most `√r2` away, in no particular order.
    fn within(&self, q: &[f64; D], r2: f64) -> Vec<u32>;
}

macro_rules! impl_search {
    ($d:literal) => {
        impl Search<$d> for Tree<$d> {
            fn build(points: &[[f64; $d]]) -> Result<Self, Error> {
                ImmutableKdTree::new_from_slice(points)
                    .map(Tree)
                    .map_err(|e| Error::InvalidParameter {
                        name: "target".into(),
                        reason: format!("cannot be indexed: {e}"),
                    })
            }
            #[inline]
            fn nearest_within(&self, q: &[f64; $d], r2: f64) -> Option<(f64, u32)> {
                self.0
                    .query(q)
                    .nearest_n::<SquaredEuclidean<f64>>(NonZeroUsize::MIN)
                    .within(r2)
                    .execute()
                    .first()
                    .map(|r| (r.distance, r.item))
            }
            fn nearest_k(&self, q: &[f64; $d], k: NonZeroUsize) -> Vec<(u32, f64)> {
                self.0
                    .query(q)
                    .nearest_n::<SquaredEuclidean<f64>>(k)
                    .execute()
                    .into_iter()
                    .map(|r| (r.item, r.distance))
                    .collect()
            }
            fn within(&self, q: &[f64; $d], r2: f64) -> Vec<u32> {
                self.0
                    .query(q)
                    .within::<SquaredEuclidean<f64>>(r2)
                    .unsorted()
                    .execute()
                    .into_iter()
                    .map(|r| r.item)
                    .collect()
            }
        }
    };
}
impl_search!(2);
impl_search!(3);

/// The point set registered onto, indexed for nearest-neighbour queries.
pub struct Target<const D: usize>
where
    Tree<D>: Search<D>,
{
    /// The points in spatial order (see [`Target::new`]).
    pub(crate) points: Vec<[f64; D]>,
    /// The caller's index of each point of `points`.
    pub(crate) index: Vec<u32>,
    pub(crate) tree: Tree<D>,
    /// Unit normals, one per point of `points`, when known.
    pub(crate) normals: Option<Vec<Vector<f64, D>>>,
    /// The power of two `points` are the caller's coordinates times (see [`Target::new`]).
    pub(crate) unit: f64,
}

impl<const D: usize> Target<D>
where
    Tree<D>: Search<D>,
{
    /// Index the `n·D` row-major coordinates `points` (converted to f64, exactly). They are
    /// kept in Morton order, so that the partners of nearby queries, which the iterations
    /// read after each search, lie together in memory rather than wherever the caller's
    /// order put them; indices in results are the caller's. They are also multiplied by the
    /// power of two that brings the largest coordinate into [1, 2) (`unit_of`): exact,
    /// and the same bits of every result (each is scaled back), but squared distances of
    /// sets near the ends of f64's range then neither overflow nor underflow. Memory: the
    /// points (8·D bytes each), their indices (4) and the tree.
    ///
    /// # Errors
    /// [`Error::NoPoints`], [`Error::PartialItem`], [`Error::NonFinite`] naming `target`.
    pub fn new<T: Real>(points: &[T]) -> Result<Self, Error> {
        let mut given = as_points::<T, D>(points, "target")?;
        let unit = unit_of(&given);
        scale_points(&mut given, unit);
        let order = spatial_order(&given)?;
        let mut points = with_capacity(given.len())?;
        points.extend(order.iter().map(|&i| given[i]));
        drop(given);
        let tree = crate::threads::install(|| Tree::<D>::build(&points))?;
        // The tree holds at most 2³² − 1 points, so every index fits.
        let mut index = with_capacity(order.len())?;
        index.extend(order.into_iter().map(|i| i as u32));
        Ok(Target {
            points,
            index,
            tree,
            normals: None,
            unit,
        })
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the target has no points (never: [`Target::new`] refuses an empty set).
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Use the given normals (`n·D` values, one vector per point, any non-zero length).
    ///
    /// # Errors
    /// [`Error::BufferLength`] for a wrong count, [`Error::NonFinite`] naming `normals`, and
    /// [`Error::InvalidParameter`] for a zero normal.
    pub fn set_normals<T: Real>(&mut self, normals: &[T]) -> Result<(), Error> {
        if normals.len() != self.points.len() * D {
            return Err(Error::BufferLength {
                buffer: "normals".into(),
                expected: self.points.len() * D,
                got: normals.len(),
            });
        }
        let raw = as_points::<T, D>(normals, "normals")?;
        let norm = |j: usize| Vector(raw[j]).norm();
        let directionless = |v: &[f64; D]| {
            let len = Vector(*v).norm();
            len == 0.0 || !len.is_finite()
        };
        if let Some(j) = raw.iter().position(directionless) {
            return Err(Error::InvalidParameter {
                name: format!("normals[{j}]"),
                reason: "has no direction (zero, or too long to normalise)".into(),
            });
        }
        let mut unit = with_capacity(raw.len())?;
        unit.extend(
            self.index
                .iter()
                .map(|&j| Vector(raw[j as usize]) / norm(j as usize)),
        );
        self.normals = Some(unit);
        Ok(())
    }

    /// Estimate every point's normal, unless known: the eigenvector of the smallest
    /// eigenvalue of the covariance of its [`NORMAL_NEIGHBOURS`] nearest points (itself
    /// included), from the batched `eigh`. Its sign is arbitrary, which point-to-plane
    /// residuals do not see.
    pub fn estimate_normals(&mut self) -> Result<(), Error>
    where
        crate::mat::Mat<<f64 as Real>::Wide, D>: crate::Decompose<<f64 as Real>::Wide, D>,
        crate::mat::Mat<<f64 as Real>::Wide512, D>: crate::Decompose<<f64 as Real>::Wide512, D>,
    {
        if self.normals.is_some() {
            return Ok(());
        }
        let m = self.points.len();
        let k = NonZeroUsize::new(NORMAL_NEIGHBOURS.min(m)).unwrap_or(NonZeroUsize::MIN);
        let mut cov = vec![0.0; m * D * D];
        crate::threads::install(|| {
            cov.par_chunks_mut(CHUNK * D * D)
                .enumerate()
                .for_each(|(c, block)| {
                    for (l, out) in block.chunks_exact_mut(D * D).enumerate() {
                        let p = &self.points[c * CHUNK + l];
                        let nb = self.tree.nearest_k(p, k);
                        local_covariance::<D>(&self.points, p, &nb, out);
                    }
                })
        });
        let mut values = vec![0.0; m * D];
        let mut vectors = vec![0.0; m * D * D];
        batch::eigh::<f64, D>(&cov, &mut values, &mut vectors)?;
        let normals = vectors
            .chunks_exact(D * D)
            // Eigenvalues ascend, so column 0 belongs to the smallest.
            .map(|v| Vector(core::array::from_fn(|i| v[i * D])))
            .collect();
        self.normals = Some(normals);
        Ok(())
    }

    /// The median distance from a point to its nearest other point (duplicates skipped
    /// where fewer than half the points are duplicates), or `None` when all points coincide.
    pub fn median_spacing(&self) -> Option<f64> {
        self.spacing().map(|s| s / self.unit)
    }

    /// [`Target::median_spacing`] in the units of `points`.
    pub(crate) fn spacing(&self) -> Option<f64> {
        let two = NonZeroUsize::MIN.saturating_add(1);
        let mut gaps: Vec<f64> = crate::threads::install(|| {
            self.points
                .par_iter()
                .with_min_len(CHUNK)
                .map(|p| {
                    let nb = self.tree.nearest_k(p, two);
                    nb.get(1).map_or(0.0, |&(_, d2)| d2.sqrt())
                })
                .collect()
        });
        let median = |v: &mut [f64]| {
            let mid = v.len() / 2;
            v.select_nth_unstable_by(mid, f64::total_cmp).1.to_owned()
        };
        let all = median(&mut gaps);
        if all > 0.0 {
            return Some(all);
        }
        let mut positive: Vec<f64> = gaps.into_iter().filter(|&g| g > 0.0).collect();
        (!positive.is_empty()).then(|| median(&mut positive))
    }
}

/// `Σ (x − x̄)(x − x̄)ᵀ` of the neighbours `nb` of `p`, row-major into `out` (centred on `p`
/// first: differences of nearby points are exact).
fn local_covariance<const D: usize>(
    points: &[[f64; D]],
    p: &[f64; D],
    nb: &[(u32, f64)],
    out: &mut [f64],
) {
    let k = nb.len().max(1) as f64;
    let diff = |j: u32| -> [f64; D] { core::array::from_fn(|a| points[j as usize][a] - p[a]) };
    let mut mean = [0.0; D];
    for &(j, _) in nb {
        let x = diff(j);
        for a in 0..D {
            mean[a] += x[a] / k;
        }
    }
    out.fill(0.0);
    for &(j, _) in nb {
        let x = diff(j);
        for a in 0..D {
            for b in 0..D {
                out[a * D + b] += (x[a] - mean[a]) * (x[b] - mean[b]);
            }
        }
    }
}

/// Relative widening of a bound drawn from a computed distance, far above the rounding of
/// the distances it is compared with (a few units of 2⁻⁵³).
pub(crate) const SLACK: f64 = 1.0 / (1u64 << 30) as f64;

/// The corners of the bounding box of `points`.
pub(crate) fn bounds<const D: usize>(points: &[[f64; D]]) -> ([f64; D], [f64; D]) {
    points.iter().fold(
        ([f64::INFINITY; D], [f64::NEG_INFINITY; D]),
        |(lo, hi), p| {
            (
                core::array::from_fn(|a| lo[a].min(p[a])),
                core::array::from_fn(|a| hi[a].max(p[a])),
            )
        },
    )
}

/// The order of `points` along a Morton (Z-order) curve over their bounding box: queries
/// taken in that order walk the tree's nodes in turn, from cache, where the order of a
/// random sampling sends each to another part of memory. Ties keep their index order.
pub(crate) fn spatial_order<const D: usize>(points: &[[f64; D]]) -> Result<Vec<usize>, Error> {
    let bits = 64 / D as u32;
    let (lo, hi) = bounds(points);
    let cells = (1u64 << bits) as f64;
    let key = |p: &[f64; D]| -> u64 {
        let q: [u64; D] = core::array::from_fn(|a| {
            let span = hi[a] - lo[a];
            let t = if span > 0.0 {
                (p[a] - lo[a]) / span
            } else {
                0.0
            };
            // `as` saturates: t = 1 lands in the last cell.
            ((t * cells) as u64).min((1u64 << bits) - 1)
        });
        let mut k = 0u64;
        for b in (0..bits).rev() {
            for qa in q {
                k = (k << 1) | ((qa >> b) & 1);
            }
        }
        k
    };
    let keyed = sorted_by_key(points, key)?;
    let mut order = with_capacity(points.len())?;
    order.extend(keyed.into_iter().map(|(_, i)| i));
    Ok(order)
}

/// Every point's key and index, in parallel, sorted by key and then index.
pub(super) fn sorted_by_key<const D: usize, K: Ord + Send>(
    points: &[[f64; D]],
    key: impl Fn(&[f64; D]) -> K + Sync,
) -> Result<Vec<(K, usize)>, Error> {
    let mut keyed = with_capacity(points.len())?;
    crate::threads::install(|| {
        keyed.par_extend(
            points
                .par_iter()
                .with_min_len(CHUNK)
                .enumerate()
                .map(|(i, p)| (key(p), i)),
        );
        keyed.par_sort_unstable();
    });
    Ok(keyed)
}

/// The power of two `2⁻ᵉ` that brings the largest magnitude among `points` into `[1, 2)`
/// (`e` within ±1000, so that the factor and its inverse are normal numbers; 1 for points
/// all at the origin).
pub(crate) fn unit_of<const D: usize>(points: &[[f64; D]]) -> f64 {
    let top = points
        .iter()
        .flatten()
        .fold(0.0, |m: f64, x| m.max(x.abs()));
    if top == 0.0 {
        return 1.0;
    }
    // The biased exponent field; subnormals (field 0) count as the smallest normal's.
    let e = ((top.to_bits() >> 52) as i64 & 0x7ff).max(1) - 1023;
    f64::from_bits(((1023 - e.clamp(-1000, 1000)) as u64) << 52)
}

/// Multiply every coordinate by `unit` (a power of two: exact unless the product leaves
/// f64's range).
pub(crate) fn scale_points<const D: usize>(points: &mut [[f64; D]], unit: f64) {
    if unit != 1.0 {
        points.iter_mut().flatten().for_each(|x| *x *= unit);
    }
}

/// `n·D` row-major coordinates as f64 points, checked finite.
pub(crate) fn as_points<T: Real, const D: usize>(
    c: &[T],
    name: &str,
) -> Result<Vec<[f64; D]>, Error> {
    if c.is_empty() {
        return Err(Error::NoPoints);
    }
    if !c.len().is_multiple_of(D) {
        return Err(Error::PartialItem {
            len: c.len(),
            item_len: D,
        });
    }
    check_finite(c, D, name)?;
    let mut out = with_capacity(c.len() / D)?;
    out.extend(
        c.chunks_exact(D)
            .map(|p| core::array::from_fn(|a| p[a].to_f64())),
    );
    Ok(out)
}
