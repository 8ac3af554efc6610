//! Voxel grids over point sets: the centroid of each occupied cell, as a scan is thinned
//! before its registration. One pass in the points' order, cells found through a hash map of
//! their exact indices: the cells come in the order of their first points and each cell's
//! points are summed in their own order, so the result does not depend on threads.

use crate::alloc::{with_capacity, OutOfMemory};
use crate::error::Error;
use crate::lane::Real;
use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hash, Hasher};

/// The occupied cells of a grid: each one's centroid and number of points, in the order of
/// each cell's first point.
#[derive(Clone, Debug, PartialEq)]
pub struct VoxelCentroids<const D: usize> {
    /// One centroid a cell.
    pub centroids: Vec<[f64; D]>,
    /// The points of each cell.
    pub counts: Vec<usize>,
}

/// A cell by the bits of its (float) indices, `-0` taken as `+0`.
#[derive(Clone, Copy, PartialEq, Eq)]
struct Cell<const D: usize>([u64; D]);

impl<const D: usize> Hash for Cell<D> {
    fn hash<H: Hasher>(&self, state: &mut H) {
        for k in self.0 {
            state.write_u64(k);
        }
    }
}

/// A multiply-rotate hash of the cells' indices, finalised: the table's keys are the grid's
/// own, not an adversary's, and SipHash would cost as much as the rest of the pass.
#[derive(Default)]
struct CellHasher(u64);

impl Hasher for CellHasher {
    fn finish(&self) -> u64 {
        // MurmurHash3's finaliser: a product's low bits depend only on its factors' low
        // bits, which are zero in the floats of small cell indices, and the map picks
        // buckets by the low bits.
        let mut h = self.0;
        h ^= h >> 33;
        h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
        h ^= h >> 33;
        h = h.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
        h ^ (h >> 33)
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }
    fn write_u64(&mut self, k: u64) {
        self.0 = (self.0.rotate_left(23) ^ k).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    }
}

/// The occupied cells of the grid of cubes of side `voxel` anchored at `origin`, for the
/// points `points` (`D` coordinates each, point after point).
///
/// A point `p` lies in the cell `⌊(p − origin) / voxel⌋`, coordinate by coordinate in f64:
/// the cell indices are kept as floats, so none overflows however far the points lie from the
/// origin (cells are told apart while their indices stay below 2⁵³). A cell's centroid is its
/// first point plus the mean of the others' offsets from it, summed in f64 in the points'
/// order: accurate to the rounding of the offsets, not of the coordinates' size. The cells
/// come in the order of their first points.
///
/// # Errors
/// [`Error::InvalidParameter`] for a `voxel` that is not a positive finite number, an
/// `origin` that is not finite, or a `voxel` so small against the points' distance from the
/// origin that a cell index is infinite; [`Error::NonFinite`] for a point with a NaN or
/// infinite coordinate; [`Error::PartialItem`] for a length that is not a multiple of `D`;
/// [`Error::NoPoints`] for no points; [`Error::OutOfMemory`].
pub fn voxel_centroids<T: Real, const D: usize>(
    points: &[T],
    voxel: f64,
    origin: [f64; D],
) -> Result<VoxelCentroids<D>, Error> {
    let invalid = |name: &str, reason: String| Error::InvalidParameter {
        name: name.into(),
        reason,
    };
    if !(voxel > 0.0 && voxel.is_finite()) {
        return Err(invalid(
            "voxel",
            format!("must be positive and finite, got {voxel}"),
        ));
    }
    if !origin.iter().all(|o| o.is_finite()) {
        return Err(invalid("origin", format!("must be finite, got {origin:?}")));
    }
    if !points.len().is_multiple_of(D) {
        return Err(Error::PartialItem {
            len: points.len(),
            item_len: D,
        });
    }
    let n = points.len() / D;
    if n == 0 {
        return Err(Error::NoPoints);
    }
    let mut slot_of: HashMap<Cell<D>, usize, BuildHasherDefault<CellHasher>> = HashMap::default();
    // A cell's first point, its points' offsets from it summed, and their count, side by
    // side: one cache line to reach a point's cell where the cells are many.
    let mut cells: Vec<([f64; D], [f64; D], usize)> = Vec::new();
    for i in 0..n {
        let p: [f64; D] = core::array::from_fn(|a| points[i * D + a].to_f64());
        if !p.iter().all(|c| c.is_finite()) {
            return Err(Error::NonFinite {
                argument: "points".into(),
                item: 0,
                point: i,
            });
        }
        let index: [f64; D] = core::array::from_fn(|a| ((p[a] - origin[a]) / voxel).floor());
        if !index.iter().all(|c| c.is_finite()) {
            return Err(invalid(
                "voxel",
                format!("is too small for the points: point {i}'s cell index is infinite"),
            ));
        }
        // `+ 0.0` makes a cell index of -0 the +0 it equals.
        let cell = Cell(index.map(|c| (c + 0.0).to_bits()));
        let room = slot_of.len() + 1;
        if slot_of.capacity() < room {
            // Fallible growth, doubling as the map would.
            slot_of.try_reserve(room).map_err(|_| OutOfMemory {
                bytes: room.saturating_mul(2 * size_of::<(Cell<D>, usize)>()),
            })?;
        }
        let slot = *slot_of.entry(cell).or_insert(cells.len());
        if slot == cells.len() {
            if cells.len() == cells.capacity() {
                let more = cells.len().max(16);
                crate::alloc::reserve(&mut cells, more)?;
            }
            cells.push((p, [0.0; D], 0));
        }
        let (first, sum, count) = &mut cells[slot];
        for a in 0..D {
            sum[a] += p[a] - first[a];
        }
        *count += 1;
    }
    let mut centroids = with_capacity(cells.len())?;
    centroids.extend(
        cells
            .iter()
            .map(|(f, s, c)| core::array::from_fn(|a| f[a] + s[a] / *c as f64)),
    );
    let mut counts = with_capacity(cells.len())?;
    counts.extend(cells.iter().map(|c| c.2));
    Ok(VoxelCentroids { centroids, counts })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    fn points<const D: usize>(n: usize, seed: u64, spread: f64, offset: f64) -> Vec<f64> {
        let mut s = seed;
        (0..n * D)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                offset + spread * ((s >> 11) as f64 / (1u64 << 53) as f64)
            })
            .collect()
    }

    /// The cells by integer keys in a map, the points summed directly: another way to the
    /// same cells, counts and (to rounding) centroids, in the order of first points.
    fn brute<const D: usize>(p: &[f64], voxel: f64, origin: [f64; D]) -> VoxelCentroids<D> {
        let mut cells: BTreeMap<[i64; D], (usize, [f64; D], usize)> = BTreeMap::new();
        for (i, q) in p.chunks(D).enumerate() {
            let key = core::array::from_fn(|a| ((q[a] - origin[a]) / voxel).floor() as i64);
            let e = cells.entry(key).or_insert((i, [0.0; D], 0));
            for a in 0..D {
                e.1[a] += q[a];
            }
            e.2 += 1;
        }
        let mut v: Vec<_> = cells.into_values().collect();
        v.sort_by_key(|c| c.0);
        VoxelCentroids {
            centroids: v.iter().map(|c| c.1.map(|s| s / c.2 as f64)).collect(),
            counts: v.iter().map(|c| c.2).collect(),
        }
    }

    fn check<const D: usize>(n: usize, voxel: f64, offset: f64) {
        let p = points::<D>(n, 7, 1.0, offset);
        let origin = [offset; D];
        let got = voxel_centroids::<f64, D>(&p, voxel, origin).unwrap();
        let want = brute(&p, voxel, origin);
        assert_eq!(got.counts, want.counts);
        assert_eq!(got.counts.iter().sum::<usize>(), n);
        for (g, w) in got.centroids.iter().zip(&want.centroids) {
            for a in 0..D {
                assert!(
                    (g[a] - w[a]).abs() <= 1e-12 * (1.0 + w[a].abs()),
                    "{g:?} {w:?}"
                );
            }
        }
    }

    #[test]
    fn cells_counts_and_centroids_against_a_map_of_the_cells() {
        check::<3>(5_000, 0.1, 0.0);
        check::<2>(5_000, 0.05, -3.0);
        // Many points, and every point its own cell or one cell for all.
        check::<3>(40_000, 0.03, 2.5);
        check::<3>(3_000, 1e-9, 0.0);
        check::<2>(3_000, 10.0, 0.0);
    }

    /// Far from the origin the centroids keep the offsets' accuracy: 10⁴ points within 3 of
    /// each other at 2⁵⁰ average to their exact mean within an ulp of 2⁵⁰, where a sum of the
    /// coordinates (about 2⁶³, rounded at each addition) is off by more.
    #[test]
    fn far_from_the_origin_the_centroid_keeps_its_digits() {
        let base = 2f64.powi(50);
        let p: Vec<f64> = (0..10_000)
            .map(|k| base + f64::from(k * 7919 % 13) * 0.25)
            .collect();
        let got = voxel_centroids::<f64, 1>(&p, 8.0, [base - 1.0]).unwrap();
        assert_eq!(got.counts, vec![10_000]);
        // The offsets from `base` are exact (Sterbenz), and so is their sum.
        let exact = base + p.iter().map(|x| x - base).sum::<f64>() / 1e4;
        assert!((got.centroids[0][0] - exact).abs() <= 2.0 * f64::EPSILON * base);
        let naive = p.iter().sum::<f64>() / 1e4;
        assert!(
            (naive - exact).abs() > 2.0 * f64::EPSILON * base,
            "the test tells them apart"
        );
    }

    #[test]
    fn cells_in_the_order_of_their_first_points() {
        let p = [5.5, 0.1, 5.7, -3.2, 0.3];
        let got = voxel_centroids::<f64, 1>(&p, 1.0, [-4.0]).unwrap();
        assert_eq!(got.counts, vec![2, 2, 1]);
        assert_eq!(got.centroids[1][0], 0.1 + (0.3 - 0.1) / 2.0);
        assert_eq!(got.centroids[2][0], -3.2);
    }

    /// `-0 − 0 = -0` gives a cell index of -0, which is the cell +0.
    #[test]
    fn minus_zero_is_in_the_cell_of_zero() {
        let got = voxel_centroids::<f64, 1>(&[-0.0, 0.0, 0.5], 1.0, [0.0]).unwrap();
        assert_eq!(got.counts, vec![3]);
    }

    #[test]
    fn the_same_bits_for_any_number_of_threads() {
        let p = points::<3>(100_000, 11, 2.0, -1.0);
        let before = crate::threads::num_threads();
        let run = |threads: usize| {
            crate::threads::set_num_threads(threads).unwrap();
            voxel_centroids::<f64, 3>(&p, 0.05, [-1.0; 3]).unwrap()
        };
        let one = run(1);
        let two = run(2);
        crate::threads::set_num_threads(before).unwrap();
        assert_eq!(one.counts, two.counts);
        let bits = |v: &VoxelCentroids<3>| -> Vec<u64> {
            v.centroids.iter().flatten().map(|x| x.to_bits()).collect()
        };
        assert_eq!(bits(&one), bits(&two));
    }

    #[test]
    fn bad_grids_and_points_are_refused() {
        let p = [0.0, 1.0, 2.0, 3.0];
        for voxel in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = voxel_centroids::<f64, 2>(&p, voxel, [0.0; 2]).unwrap_err();
            assert!(e.to_string().starts_with("voxel must be positive"), "{e}");
        }
        let e = voxel_centroids::<f64, 2>(&p, 1.0, [f64::NAN, 0.0]).unwrap_err();
        assert!(e.to_string().starts_with("origin must be finite"), "{e}");
        let e = voxel_centroids::<f64, 2>(&[0.0, 1.0, f64::NAN, 3.0], 1.0, [0.0; 2]).unwrap_err();
        assert_eq!(
            e,
            Error::NonFinite {
                argument: "points".into(),
                item: 0,
                point: 1
            }
        );
        let e = voxel_centroids::<f64, 2>(&[1e300, 0.0], 1e-300, [-1e300, 0.0]).unwrap_err();
        assert!(
            e.to_string().contains("point 0's cell index is infinite"),
            "{e}"
        );
        assert_eq!(
            voxel_centroids::<f64, 2>(&[], 1.0, [0.0; 2]),
            Err(Error::NoPoints)
        );
        assert!(matches!(
            voxel_centroids::<f64, 2>(&p[..3], 1.0, [0.0; 2]),
            Err(Error::PartialItem { .. })
        ));
    }

    #[test]
    fn float32_points_are_read_exactly() {
        let p32: Vec<f32> = points::<3>(2_000, 3, 1.0, 0.0)
            .iter()
            .map(|&x| x as f32)
            .collect();
        let p64: Vec<f64> = p32.iter().map(|&x| f64::from(x)).collect();
        let a = voxel_centroids::<f32, 3>(&p32, 0.1, [0.0; 3]).unwrap();
        let b = voxel_centroids::<f64, 3>(&p64, 0.1, [0.0; 3]).unwrap();
        assert_eq!(a, b);
    }
}
