//! The world's layout of goals: where each cluster's and each particle's goals lie.

use super::cluster::Cluster;
use super::error::SimError;
use crate::alloc::{filled, with_capacity};
use crate::mat::Vector;

/// Where the goals of each cluster and each particle lie in `World::goals` (see the
/// fields of the same names there), made for a new set of clusters before the world takes
/// them.
pub(super) struct Slots<const D: usize> {
    pub(super) cluster_offset: Vec<usize>,
    pub(super) slot_start: Vec<usize>,
    pub(super) slots: Vec<usize>,
    pub(super) goals: Vec<Vector<f64, D>>,
    pub(super) misfits: Vec<[f64; 2]>,
}

impl<const D: usize> Slots<D> {
    /// The layout of `clusters` over `n` particles: each particle's slots in cluster order
    /// (a counting sort, so no list per particle).
    pub(super) fn of<'a>(
        clusters: impl Iterator<Item = &'a Cluster<D>> + Clone,
        n: usize,
    ) -> Result<Self, SimError> {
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
