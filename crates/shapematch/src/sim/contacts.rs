//! Particle–particle contacts between bodies: a broad phase on the bodies' boxes, a
//! spatial hash, inverse-mass weighted pushes and momentum-conserving impulses, serially in
//! particle order.

use super::error::SimError;
use super::World;
use crate::alloc::{filled, reserve, with_capacity};
use crate::decomp::Decompose;
use crate::mat::{Mat, Vector};
use std::collections::HashMap;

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
            .map_err(|_| SimError::OutOfMemory {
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

/// Two overlapping particles of different bodies.
pub(super) struct Contact<const D: usize> {
    i: usize,
    j: usize,
    normal: Vector<f64, D>,
    depth: f64,
}
