//! The world's layout of goals: where each cluster's and each particle's goals lie.

use super::cluster::Cluster;
use super::error::SimError;
use super::World;
use crate::alloc::{filled, reserve, with_capacity};
use crate::mat::Vector;

/// A new body's part of the world's layout of goals (the fields of the same names in
/// `World`): a body's clusters name its own particles only, so the world's layout with the
/// body is the layout before it followed by this part, and adding a body costs its own
/// size, not the world's.
pub(super) struct Slots<const D: usize> {
    /// The end of each new cluster's goals.
    cluster_offset: Vec<usize>,
    /// The end of each new particle's slots.
    slot_start: Vec<usize>,
    slots: Vec<usize>,
    goals: usize,
}

impl<const D: usize> Slots<D> {
    /// The part for `clusters` over a new body's `n` particles (`first ..` in the world),
    /// after the world's `goals_before` goals: each particle's slots in cluster order (a
    /// counting sort, so no list per particle).
    pub(super) fn of(
        clusters: &[Cluster<D>],
        first: usize,
        n: usize,
        goals_before: usize,
    ) -> Result<Self, SimError> {
        let mut cluster_offset = with_capacity(clusters.len())?;
        let mut count = filled(0, n)?;
        let mut total = goals_before;
        for c in clusters {
            total += c.members.len();
            cluster_offset.push(total);
            for &i in &c.members {
                count[i - first] += 1;
            }
        }
        let mut slot_start = with_capacity(n)?;
        let mut next = with_capacity(n)?;
        let mut end = goals_before;
        for k in count {
            next.push(end - goals_before);
            end += k;
            slot_start.push(end);
        }
        let mut slots = filled(0, total - goals_before)?;
        let mut slot = goals_before;
        for c in clusters {
            for &i in &c.members {
                slots[next[i - first]] = slot;
                next[i - first] += 1;
                slot += 1;
            }
        }
        Ok(Slots {
            cluster_offset,
            slot_start,
            slots,
            goals: total - goals_before,
        })
    }

    /// Room in `w` for this part (the world unchanged where it cannot be had).
    pub(super) fn reserve_in(&self, w: &mut World<D>) -> Result<(), SimError> {
        reserve(&mut w.cluster_offset, self.cluster_offset.len())?;
        reserve(&mut w.misfits, self.cluster_offset.len())?;
        reserve(&mut w.slot_start, self.slot_start.len())?;
        reserve(&mut w.slots, self.slots.len())?;
        reserve(&mut w.goals, self.goals)?;
        Ok(())
    }

    /// This part appended to `w`'s layout, in the room [`Self::reserve_in`] made.
    pub(super) fn append_to(self, w: &mut World<D>) {
        w.misfits
            .resize(w.misfits.len() + self.cluster_offset.len(), [0.0; 2]);
        w.goals.resize(w.goals.len() + self.goals, Vector::zero());
        w.cluster_offset.extend(self.cluster_offset);
        w.slot_start.extend(self.slot_start);
        w.slots.extend(self.slots);
    }
}

#[cfg(test)]
mod tests {
    use super::super::{BodyDesc, World, WorldParams};

    /// Bodies added one by one leave the layout that all their clusters give at once: each
    /// particle's slots are the places, in the world's order of cluster memberships, where it
    /// is a member, and each cluster's goals end where its memberships do.
    #[test]
    fn added_bodies_leave_the_layout_of_all_their_clusters() {
        let mut w = World::<2>::new(WorldParams::default()).unwrap();
        let shapes: [(usize, Vec<Vec<usize>>); 4] = [
            (3, vec![]),
            (
                5,
                vec![vec![0, 1, 2], vec![2, 3, 4], vec![4, 0], vec![1, 3]],
            ),
            (1, vec![vec![0], vec![0]]),
            (4, vec![vec![3, 2, 1, 0], vec![0, 2], vec![1, 3], vec![3]]),
        ];
        let mut members = Vec::new();
        for (n, clusters) in shapes {
            let first = w.len();
            let mut body = BodyDesc::new((0..n).map(|i| [i as f64, (i * i) as f64]).collect());
            body.clusters.clone_from(&clusters);
            w.add_body(body).unwrap();
            let all = if clusters.is_empty() {
                vec![(0..n).collect()]
            } else {
                clusters
            };
            members.extend(
                all.into_iter()
                    .map(|c| c.iter().map(|i| first + i).collect::<Vec<_>>()),
            );
        }
        let order: Vec<usize> = members.iter().flatten().copied().collect();
        for i in 0..w.len() {
            let want: Vec<usize> = (0..order.len()).filter(|&k| order[k] == i).collect();
            assert_eq!(
                w.slots[w.slot_start[i]..w.slot_start[i + 1]],
                want[..],
                "particle {i}"
            );
        }
        let ends: Vec<usize> = members
            .iter()
            .scan(0, |end, c| {
                *end += c.len();
                Some(*end)
            })
            .collect();
        assert_eq!(w.cluster_offset, [&[0][..], &ends].concat());
        assert_eq!(
            (w.goals.len(), w.misfits.len()),
            (order.len(), members.len())
        );
        assert_eq!(w.slot_start.len(), w.len() + 1);
    }
}
