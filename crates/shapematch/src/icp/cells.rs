//! A grid of cells over the target for the far queries: each occupied cell's points and
//! their tight bounding box, and the grid centres in a k-d tree, so that a query far from
//! the surface reads few points (see the module docs of [`super`]).

use super::target::{bounds, sorted_by_key, Search, Tree, CHUNK, SLACK};
use crate::alloc::with_capacity;
use crate::mat::Vector;
use rayon::prelude::*;

/// The cells of a grid that hold target points, with the points of each and their bounding
/// box. Every target point lies within `reach` of its cell's centre, so a query farther
/// than `cut + reach` from every occupied centre is farther than `cut` from every point
/// ([`Cells::clear`]). A k-d tree's cells are bounded by its split planes alone, so near a
/// surface they reach far out of it, and an exact search from a point far off visits every
/// leaf whose cell reaches within its distance; the boxes here hold their points tightly,
/// and a search through them ([`Cells::nearest_within`]) reads far fewer points there.
pub(crate) struct Cells<const D: usize>
where
    Tree<D>: Search<D>,
{
    /// The grid centres of the occupied cells, in the order of `cells`.
    centres: Tree<D>,
    reach: f64,
    cells: Vec<Cell<D>>,
    /// Indices of the target points, cell by cell.
    members: Vec<u32>,
    /// Squared search bounds above which [`Cells::nearest_within`] beats the k-d tree.
    pub(crate) far2: f64,
}

/// An occupied cell: its points `members[start..end]` and their bounding box.
struct Cell<const D: usize> {
    start: u32,
    end: u32,
    lo: [f64; D],
    hi: [f64; D],
}

/// Cells per cut along each axis, and at most one occupied cell per this many points (a
/// finer grid, for a cut of a few spacings, would be as large as the target itself).
const CELLS_PER_CUT: f64 = 4.0;
const POINTS_PER_CELL: usize = 16;

impl<const D: usize> Cells<D>
where
    Tree<D>: Search<D>,
{
    /// The occupied cells of a grid of `cut / 4` over `points` (at most 2³² − 1 of them),
    /// or `None` where they would be too many. Memory: `8·(D + 1)` bytes per point during
    /// the build, then 4 per point and `8·(2D + 1)` per cell, and the centres' tree.
    pub(crate) fn new(points: &[[f64; D]], cut: f64) -> Option<Self> {
        let h = cut / CELLS_PER_CUT;
        if !(h > 0.0 && h.is_finite()) {
            return None;
        }
        let (lo, _) = bounds(points);
        let cell =
            |p: &[f64; D]| -> [i64; D] { core::array::from_fn(|a| ((p[a] - lo[a]) / h) as i64) };
        let centre = |k: &[i64; D]| -> [f64; D] {
            core::array::from_fn(|a| lo[a] + (k[a] as f64 + 0.5) * h)
        };
        // Only an accelerator: without the memory for it, the searches go on without it.
        let keyed = sorted_by_key(points, cell).ok()?;
        let mut centres: Vec<[f64; D]> = Vec::new();
        let mut cells: Vec<Cell<D>> = Vec::new();
        for (k, (key, j)) in keyed.iter().enumerate() {
            let p = &points[*j];
            match cells.last_mut() {
                Some(c) if keyed[k - 1].0 == *key => {
                    c.end = k as u32 + 1;
                    c.lo = core::array::from_fn(|a| c.lo[a].min(p[a]));
                    c.hi = core::array::from_fn(|a| c.hi[a].max(p[a]));
                }
                _ => {
                    if (cells.len() + 1) * POINTS_PER_CELL > points.len() {
                        return None;
                    }
                    centres.push(centre(key));
                    cells.push(Cell {
                        start: k as u32,
                        end: k as u32 + 1,
                        lo: *p,
                        hi: *p,
                    });
                }
            }
        }
        // The reach measured, not assumed: rounding may put a point just outside its cell.
        let reach = crate::threads::install(|| {
            points
                .par_iter()
                .with_min_len(CHUNK)
                .map(|p| (Vector(*p) - Vector(centre(&cell(p)))).norm())
                // NaN kept (f64::max would drop it), and refused below.
                .reduce(
                    || 0.0,
                    |a, b| {
                        if a.is_nan() || b.is_nan() {
                            f64::NAN
                        } else {
                            a.max(b)
                        }
                    },
                )
        });
        if !reach.is_finite() {
            return None;
        }
        let centres = Tree::<D>::build(&centres).ok()?;
        let mut members = with_capacity(keyed.len()).ok()?;
        members.extend(keyed.into_iter().map(|(_, j)| j as u32));
        Some(Cells {
            centres,
            reach: reach * (1.0 + SLACK),
            cells,
            members,
            far2: (h / 2.0) * (h / 2.0),
        })
    }

    /// Whether no target point is within `√cut2` of `y` (`false`: there may be one).
    #[inline(always)]
    pub(crate) fn clear(&self, y: &[f64; D], cut2: f64) -> bool {
        self.centres.nearest_within(y, self.widen(cut2)).is_none()
    }

    /// The squared reach of a search to `√r2` from a cell's centre, widened against the
    /// rounding of the distances compared.
    fn widen(&self, r2: f64) -> f64 {
        let r = r2.sqrt() + self.reach;
        r * r * (1.0 + SLACK)
    }

    /// The nearest of `points` (those the cells were built over) at most `√r2` from `y`
    /// and its squared distance, the lower index among equally near ones: the cells whose
    /// centres are within reach, nearest box first, each box skipped once it is farther
    /// than the best point found. `scratch` holds the cells between calls.
    pub(crate) fn nearest_within(
        &self,
        points: &[[f64; D]],
        y: &[f64; D],
        r2: f64,
        scratch: &mut Vec<(f64, u32)>,
    ) -> Option<(u32, f64)> {
        scratch.clear();
        for c in self.centres.within(y, self.widen(r2)) {
            let cell = &self.cells[c as usize];
            let e2: f64 = (0..D)
                .map(|a| {
                    let e = (cell.lo[a] - y[a]).max(y[a] - cell.hi[a]).max(0.0);
                    e * e
                })
                .sum();
            if e2 <= r2 * (1.0 + SLACK) {
                scratch.push((e2, c));
            }
        }
        scratch.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut best: Option<(u32, f64)> = None;
        for &(e2, c) in scratch.iter() {
            let bound = best.map_or(r2, |(_, d2)| d2);
            if e2 > bound * (1.0 + SLACK) {
                break;
            }
            let cell = &self.cells[c as usize];
            for &j in &self.members[cell.start as usize..cell.end as usize] {
                let d2 = (Vector(*y) - Vector(points[j as usize])).norm_squared();
                let better = match best {
                    None => d2 <= r2,
                    Some((i, b)) => d2 < b || (d2 == b && j < i),
                };
                if better {
                    best = Some((j, d2));
                }
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::{Cells, CELLS_PER_CUT};

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    /// A wavy sheet of `n` points 2 units across (times `scale`), moved by `offset`.
    fn sheet(n: usize, offset: f64, scale: f64, seed: &mut u64) -> Vec<[f64; 3]> {
        (0..n)
            .map(|_| {
                let (u, v) = (lcg(seed), lcg(seed));
                [u, v, 0.2 * (3.0 * u).sin() * v].map(|x| offset + scale * x)
            })
            .collect()
    }

    /// `clear` never claims a query is far where a target point is within the cut (checked
    /// against every point), on a surface-like set at several offsets and scales, and it
    /// does prove the far queries clear; a grid that would be as large as the set is refused.
    #[test]
    fn cells_prove_only_true_misses() {
        let mut seed = 3;
        for (offset, scale) in [(0.0, 1.0), (1e6, 1.0), (-3.0, 1e-9), (0.0, 1e12)] {
            let points = sheet(20_000, offset, scale, &mut seed);
            let cut = 0.4 * scale;
            let cells = Cells::<3>::new(&points, cut).expect("a coarse grid");
            let mut far = 0;
            for _ in 0..4000 {
                let y = [lcg(&mut seed), lcg(&mut seed), 1.5 * lcg(&mut seed)]
                    .map(|x| offset + scale * x);
                let d2 = points
                    .iter()
                    .map(|p| (0..3).map(|a| (p[a] - y[a]).powi(2)).sum::<f64>())
                    .fold(f64::INFINITY, f64::min);
                let clear = cells.clear(&y, cut * cut);
                assert!(
                    !clear || d2 > cut * cut,
                    "offset {offset} scale {scale}: {y:?}"
                );
                // Beyond the cut plus two cells (more than a cell's reach), always proven.
                let beyond = d2.sqrt() > cut * (1.0 + 2.0 / CELLS_PER_CUT);
                assert!(clear || !beyond, "offset {offset} scale {scale}: {y:?}");
                far += usize::from(beyond);
            }
            assert!(far > 100, "offset {offset}: only {far} far queries");
        }
        let sparse: Vec<[f64; 3]> = (0..100).map(|i| [i as f64, 0.0, 0.0]).collect();
        assert!(Cells::<3>::new(&sparse, 0.5).is_none());
        // Spans past f64's range (cells beyond i64, distances that overflow): no grid.
        let wide: Vec<[f64; 3]> = (0..400)
            .map(|i| {
                [
                    if i % 2 == 0 { -1e308 } else { 1e308 },
                    (i % 3) as f64 * 1e-3,
                    0.0,
                ]
            })
            .collect();
        assert!(Cells::<3>::new(&wide, 1.0).is_none());
    }

    /// The search through the cells finds what a scan of every point finds: the nearest
    /// within the bound, the lower index among equally near ones (every point is there
    /// twice), or none; on a sheet at several offsets and scales, from queries near and far.
    #[test]
    fn cells_find_the_nearest() {
        let mut seed = 11;
        let mut scratch = Vec::new();
        for (offset, scale) in [(0.0, 1.0), (1e6, 1.0), (-3.0, 1e-9), (0.0, 1e12)] {
            let once = sheet(5_000, offset, scale, &mut seed);
            let points: Vec<[f64; 3]> = once.iter().chain(&once).copied().collect();
            let cut = 0.4 * scale;
            let cells = Cells::<3>::new(&points, cut).expect("a coarse grid");
            let (mut found, mut missed) = (0, 0);
            for q in 0..3000 {
                let y = [lcg(&mut seed), lcg(&mut seed), 0.8 * lcg(&mut seed)]
                    .map(|x| offset + scale * x);
                // Bounds from a tenth of the cut to all of it.
                let r2 = (cut * (0.1 + 0.9 * (q % 10) as f64 / 9.0)).powi(2);
                let mut want: Option<(u32, f64)> = None;
                for (j, p) in points.iter().enumerate() {
                    let d2: f64 = (0..3).map(|a| (p[a] - y[a]).powi(2)).sum();
                    if d2 <= r2 && want.is_none_or(|(_, b)| d2 < b) {
                        want = Some((j as u32, d2));
                    }
                }
                let got = cells.nearest_within(&points, &y, r2, &mut scratch);
                assert_eq!(
                    got, want,
                    "offset {offset} scale {scale}: {y:?} within {r2}"
                );
                if got.is_some() {
                    found += 1;
                } else {
                    missed += 1;
                }
            }
            assert!(
                found > 300 && missed > 300,
                "offset {offset}: {found} found, {missed} not"
            );
        }
    }
}
