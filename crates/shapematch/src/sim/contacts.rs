//! Particle–particle contacts between bodies: a broad phase on the bodies' boxes (sorted and
//! swept), a grid of cells (counting-sorted, laid out densely over the candidates' box, or
//! hashed where that box is mostly empty) searched in jobs joined in order, inverse-mass
//! weighted pushes and momentum-conserving impulses, serially in particle order.

use super::error::SimError;
use super::World;
use crate::alloc::{filled, reserve, with_capacity};
use crate::decomp::Decompose;
use crate::mat::{Mat, Vector};

use rayon::prelude::*;
use std::collections::HashMap;
use std::ops::Range;

/// Candidates from which the narrow phase runs in parallel jobs (below, the jobs' hand-off
/// cost what they saved: no gain measured at the teaser scene's 25,000).
const PARALLEL_CANDIDATES: usize = 100_000;

/// Candidates per parallel job of the narrow phase.
const CANDIDATES_PER_JOB: usize = 8192;

impl<const D: usize> World<D>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    /// Overlapping pairs of particles of different bodies at positions `x`, with the unit
    /// normal from the first to the second and the overlap. A broad phase on the bodies'
    /// bounding boxes leaves out every body that touches no other, so separated bodies cost
    /// only their boxes.
    pub(super) fn contact_pairs(
        &self,
        x: &[Vector<f64, D>],
        r: f64,
    ) -> Result<Vec<Contact<D>>, SimError> {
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
        // Sort and sweep along the first axis: each box meets only those that start before
        // it ends (plus the reach), so the broad phase costs the bodies' count and their
        // touching pairs, not the count squared. Which bodies touch does not depend on the
        // order.
        let mut order = with_capacity(boxes.len())?;
        order.extend(0..boxes.len());
        order.sort_unstable_by(|&a: &usize, &b: &usize| boxes[a].0[0].total_cmp(&boxes[b].0[0]));
        let mut touching = filled(false, self.bodies.len())?;
        for (at, &a) in order.iter().enumerate() {
            for &b in &order[at + 1..] {
                if boxes[b].0[0] > boxes[a].1[0] + reach {
                    break;
                }
                let overlap = (1..D).all(|k| {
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
        if candidates.is_empty() {
            return Ok(Vec::new());
        }
        let cells = Cells::of(candidates.iter().map(|&i| cell_of(&x[i], reach)))?;
        let near = |slots: Range<usize>| self.pairs_near(&cells, &candidates, slots, x, reach);
        let count = candidates.len();
        if count < PARALLEL_CANDIDATES {
            return near(0..count);
        }
        // Jobs of consecutive candidates, joined in their order: the same pairs in the same
        // order for any number of threads.
        let jobs: Vec<Result<Vec<Contact<D>>, SimError>> = crate::threads::install(|| {
            (0..count.div_ceil(CANDIDATES_PER_JOB))
                .into_par_iter()
                .map(|j| near(j * CANDIDATES_PER_JOB..count.min((j + 1) * CANDIDATES_PER_JOB)))
                .collect()
        });
        let mut total = 0;
        for job in &jobs {
            total += job.as_ref().map_err(Clone::clone)?.len();
        }
        let mut pairs = with_capacity(total)?;
        for job in jobs {
            pairs.extend(job?);
        }
        Ok(pairs)
    }

    /// The pairs of the candidates in `slots` with the later candidates near them, in the
    /// order of the candidates, then of their cell's neighbourhood, then of each cell's
    /// members.
    fn pairs_near(
        &self,
        cells: &Cells<D>,
        candidates: &[usize],
        slots: Range<usize>,
        x: &[Vector<f64, D>],
        reach: f64,
    ) -> Result<Vec<Contact<D>>, SimError> {
        let mut pairs = Vec::new();
        for slot in slots {
            let i = candidates[slot];
            cells.for_each_near(cells.key[slot], |near| {
                for &j in near {
                    let j = candidates[j];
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
                Ok(())
            })?;
        }
        Ok(pairs)
    }

    /// Inverse mass, 0 for a pinned particle.
    pub(super) fn inverse_mass(&self, i: usize) -> f64 {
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
    pub(super) fn contact_pushes(
        &self,
        pairs: &[Contact<D>],
    ) -> Result<Vec<Vector<f64, D>>, SimError> {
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
    pub(super) fn contact_impulses(&self, pairs: &[Contact<D>], v: &mut [Vector<f64, D>]) {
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
}

/// The cell of a particle at `p`: a cube of side `reach` (`floor(p / reach)`, saturating far
/// out, where the cells' neighbourhoods lose their meaning but the narrow phase's distance
/// test does not).
fn cell_of<const D: usize>(p: &Vector<f64, D>, reach: f64) -> [i64; D] {
    core::array::from_fn(|k| (p[k] / reach).floor() as i64)
}

/// The `off`-th of the 3^D cells around `base` (its own included), in a fixed order; none
/// past the end of the keys' range (where the cells saturate, which would visit one twice).
fn neighbour<const D: usize>(base: [i64; D], mut off: usize) -> Option<[i64; D]> {
    let mut k = base;
    for c in &mut k {
        *c = c.checked_add((off % 3) as i64 - 1)?;
        off /= 3;
    }
    Some(k)
}

/// Grid cells per candidate beyond which the cells are hashed instead of laid out densely
/// over the candidates' bounding box (bodies far apart, or a few particles far out).
const DENSE_CELLS_PER_CANDIDATE: usize = 8;

/// How a cell's key becomes its index: over the bounding box of the occupied cells, or a
/// hash map of the occupied ones.
enum Index<const D: usize> {
    Dense { lo: [i64; D], dims: [usize; D] },
    Hashed(HashMap<[i64; D], usize>),
}

/// The candidates of a step grouped by cell, by a counting sort (each cell's members in
/// candidate order), so that a particle's neighbours are the members of the 3^D cells
/// around its own, found by index: visiting them in a fixed order of the cells gives the
/// same pairs in the same order however the cells are indexed.
struct Cells<const D: usize> {
    /// Each candidate's cell.
    key: Vec<[i64; D]>,
    index: Index<D>,
    /// The candidates (their indices in the list given), cell by cell.
    members: Vec<usize>,
    /// Where each cell's members start in `members`, and the end.
    starts: Vec<usize>,
}

impl<const D: usize> Cells<D> {
    fn of(keys: impl ExactSizeIterator<Item = [i64; D]>) -> Result<Self, SimError> {
        let n = keys.len();
        let mut key = with_capacity(n)?;
        key.extend(keys);
        let (mut lo, mut hi) = ([i64::MAX; D], [i64::MIN; D]);
        for k in &key {
            for d in 0..D {
                lo[d] = lo[d].min(k[d]);
                hi[d] = hi[d].max(k[d]);
            }
        }
        let dims: [usize; D] = core::array::from_fn(|d| {
            usize::try_from(hi[d].abs_diff(lo[d])).map_or(usize::MAX, |e| e.saturating_add(1))
        });
        let dense = dims
            .iter()
            .try_fold(1usize, |acc, &e| acc.checked_mul(e))
            .filter(|&cells| cells <= DENSE_CELLS_PER_CANDIDATE.saturating_mul(n).max(1 << 16));
        let (index, cells) = match dense {
            Some(cells) => (Index::Dense { lo, dims }, cells),
            None => {
                let mut ids = HashMap::new();
                ids.try_reserve(n).map_err(|_| SimError::OutOfMemory {
                    bytes: n.saturating_mul(size_of::<([i64; D], u32)>()),
                })?;
                for k in &key {
                    let next = ids.len();
                    ids.entry(*k).or_insert(next);
                }
                let cells = ids.len();
                (Index::Hashed(ids), cells)
            }
        };
        let mut cells = Cells {
            key,
            index,
            members: filled(0usize, n)?,
            starts: filled(0usize, cells + 1)?,
        };
        // Counting sort: each candidate's cell (every candidate's is indexed), the members per
        // cell and their starts, then each candidate in its place.
        let mut cell_of = with_capacity(n)?;
        cell_of.extend(cells.key.iter().map(|&k| cells.find(k).unwrap_or_default()));
        for &c in &cell_of {
            cells.starts[c + 1] += 1;
        }
        for c in 1..cells.starts.len() {
            cells.starts[c] += cells.starts[c - 1];
        }
        let mut fill = with_capacity(cells.starts.len())?;
        fill.extend_from_slice(&cells.starts);
        for (slot, &c) in cell_of.iter().enumerate() {
            cells.members[fill[c]] = slot;
            fill[c] += 1;
        }
        Ok(cells)
    }

    /// The index of the cell `k`, if any candidate can be in it.
    fn find(&self, k: [i64; D]) -> Option<usize> {
        match &self.index {
            Index::Dense { lo, dims } => {
                let mut c = 0usize;
                for d in (0..D).rev() {
                    let e = usize::try_from(k[d].checked_sub(lo[d])?).ok()?;
                    if e >= dims[d] {
                        return None;
                    }
                    c = c * dims[d] + e;
                }
                Some(c)
            }
            Index::Hashed(ids) => ids.get(&k).copied(),
        }
    }

    /// `f` on the members of the 3^D cells around `base` (a candidate's cell), in the order
    /// of [`neighbour`]'s offsets and, within a cell, of the candidates. Laid out densely,
    /// the three cells of a row along the first axis hold consecutive members: one slice.
    fn for_each_near(
        &self,
        base: [i64; D],
        mut f: impl FnMut(&[usize]) -> Result<(), SimError>,
    ) -> Result<(), SimError> {
        let Index::Dense { lo, dims } = &self.index else {
            for off in 0..3usize.pow(D as u32) {
                if let Some(c) = neighbour(base, off).and_then(|k| self.find(k)) {
                    f(&self.members[self.starts[c]..self.starts[c + 1]])?;
                }
            }
            return Ok(());
        };
        // Every coordinate of `base` is inside the box (it is a candidate's own cell).
        let at: [usize; D] = core::array::from_fn(|d| base[d].abs_diff(lo[d]) as usize);
        let (first, last) = (at[0].saturating_sub(1), (at[0] + 1).min(dims[0] - 1));
        'rows: for row in 0..3usize.pow(D as u32 - 1) {
            let (mut row_of, mut cell, mut stride) = (row, 0, dims[0]);
            for d in 1..D {
                let e = (at[d] + row_of % 3).checked_sub(1);
                row_of /= 3;
                match e {
                    Some(e) if e < dims[d] => cell += e * stride,
                    _ => continue 'rows,
                }
                stride *= dims[d];
            }
            f(&self.members[self.starts[cell + first]..self.starts[cell + last + 1]])?;
        }
        Ok(())
    }
}

/// Two overlapping particles of different bodies.
pub(super) struct Contact<const D: usize> {
    i: usize,
    j: usize,
    normal: Vector<f64, D>,
    depth: f64,
}

#[cfg(test)]
mod tests {
    use super::super::{BodyDesc, World, WorldParams};
    use super::*;

    /// A world of `bodies` jittered 4×4×4 blocks (spacing 0.1) packed so that neighbours
    /// overlap, the first `pinned` particles pinned.
    fn world(bodies: usize, far: Option<f64>, pinned: usize) -> World<3> {
        let mut seed = 7u64;
        let mut jitter = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.06
        };
        let mut w = World::new(WorldParams::default()).unwrap();
        let mut add = |w: &mut World<3>, origin: [f64; 3]| {
            let mut points = Vec::new();
            for a in 0..4 {
                for b in 0..4 {
                    for c in 0..4 {
                        let q = [a, b, c].map(|k| k as f64 * 0.1);
                        points.push(core::array::from_fn(|k| origin[k] + q[k] + jitter()));
                    }
                }
            }
            w.add_body(BodyDesc::new(points)).unwrap();
        };
        for k in 0..bodies {
            let origin = [
                0.33 * (k % 9) as f64,
                0.33 * ((k / 9) % 9) as f64,
                0.33 * (k / 81) as f64,
            ];
            add(&mut w, origin);
        }
        if let Some(far) = far {
            // Two more touching bodies far away: the candidates' box is then mostly empty.
            add(&mut w, [far, 0.0, 0.0]);
            add(&mut w, [far + 0.33, 0.0, 0.0]);
        }
        for i in 0..pinned {
            w.set_pinned(i, true);
        }
        w
    }

    fn key(c: &Contact<3>) -> (usize, usize, u64, [u64; 3]) {
        (c.i, c.j, c.depth.to_bits(), c.normal.0.map(f64::to_bits))
    }

    /// Every pair of particles of different bodies closer than `reach`, by brute force.
    fn brute_force(w: &World<3>, reach: f64) -> Vec<(usize, usize, u64, [u64; 3])> {
        let x = w.positions();
        let mut out = Vec::new();
        for i in 0..x.len() {
            for j in i + 1..x.len() {
                let d = x[j] - x[i];
                let dist = d.norm();
                let apart = w.body_of[i] != w.body_of[j] && !(w.pinned[i] && w.pinned[j]);
                if apart && dist < reach && dist > 0.0 {
                    let c = Contact {
                        i,
                        j,
                        normal: d / dist,
                        depth: reach - dist,
                    };
                    out.push(key(&c));
                }
            }
        }
        out
    }

    #[test]
    fn pairs_are_every_close_pair_of_different_bodies_in_particle_order() {
        // 90 bodies of 64 particles.
        let w = world(90, None, 10);
        let r = 0.04;
        let pairs = w.contact_pairs(w.positions(), r).unwrap();
        assert!(pairs.len() > 1000, "{}", pairs.len());
        assert!(pairs.windows(2).all(|p| p[0].i <= p[1].i));
        let mut got: Vec<_> = pairs.iter().map(key).collect();
        got.sort_unstable();
        let mut want = brute_force(&w, 2.0 * r);
        want.sort_unstable();
        assert_eq!(got, want);
    }

    #[test]
    fn hashed_cells_give_the_same_pairs_in_the_same_order() {
        let r = 0.04;
        let near = world(90, None, 0);
        let dense = near.contact_pairs(near.positions(), r).unwrap();
        for far in [1e4, 1e12, -1e300] {
            let w = world(90, Some(far), 0);
            let all = w.contact_pairs(w.positions(), r).unwrap();
            let n = near.len();
            let first: Vec<_> = all.iter().filter(|c| c.i < n).map(key).collect();
            assert_eq!(
                first,
                dense.iter().map(key).collect::<Vec<_>>(),
                "far = {far}"
            );
            // The far pair of bodies touch each other too (also where 1e300 / reach
            // saturates the cells: the distance test still decides).
            assert!(all.iter().any(|c| c.i >= n), "far = {far}");
            let mut keys: Vec<_> = all.iter().map(key).collect();
            keys.sort_unstable();
            keys.dedup();
            assert_eq!(keys.len(), all.len(), "a pair twice, far = {far}");
        }
    }

    /// The sweep of the broad phase against brute force where bodies lie at random (many
    /// apart, some meeting along one axis only, in no order along the sweep's axis).
    #[test]
    fn scattered_bodies_give_every_close_pair() {
        let mut seed = 3u64;
        let mut uniform = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut w = World::<3>::new(WorldParams::default()).unwrap();
        for _ in 0..70 {
            let origin: [f64; 3] = core::array::from_fn(|_| 2.0 * uniform());
            let points = (0..27)
                .map(|p| {
                    core::array::from_fn(|k| {
                        origin[k] + 0.1 * ((p / 3usize.pow(k as u32)) % 3) as f64
                    })
                })
                .collect();
            w.add_body(BodyDesc::new(points)).unwrap();
        }
        let r = 0.04;
        let mut got: Vec<_> = w
            .contact_pairs(w.positions(), r)
            .unwrap()
            .iter()
            .map(key)
            .collect();
        got.sort_unstable();
        let mut want = brute_force(&w, 2.0 * r);
        want.sort_unstable();
        assert!(want.len() > 20, "{}", want.len());
        assert_eq!(got, want);
    }

    /// Past [`PARALLEL_CANDIDATES`], the jobs joined in order give the serial search's pairs
    /// in its order.
    #[test]
    fn parallel_jobs_give_the_serial_pairs_in_order() {
        let w = world(1700, None, 0);
        let (x, r) = (w.positions(), 0.04);
        let all: Vec<usize> = (0..w.len()).collect();
        assert!(all.len() >= PARALLEL_CANDIDATES + CANDIDATES_PER_JOB / 2);
        let cells = Cells::of(all.iter().map(|&i| cell_of(&x[i], 2.0 * r))).unwrap();
        let serial = w
            .pairs_near(&cells, &all, 0..all.len(), x, 2.0 * r)
            .unwrap();
        let got = w.contact_pairs(x, r).unwrap();
        assert!(serial.len() > 10_000, "{}", serial.len());
        assert_eq!(
            got.iter().map(key).collect::<Vec<_>>(),
            serial.iter().map(key).collect::<Vec<_>>()
        );
    }
}
