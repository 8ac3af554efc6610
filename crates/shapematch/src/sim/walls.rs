//! The ground plane and box walls: restitution of the speed of approach, friction.

use super::World;
use crate::decomp::Decompose;
use crate::mat::{Mat, Vector};

impl<const D: usize> World<D>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    /// Particles behind a wall are put back on it; the normal velocity at which they came
    /// (`before`, their velocity at the start of the step), if toward the wall, is reversed
    /// and scaled by the restitution, any other normal velocity removed, and the tangential
    /// velocity reduced by the friction. Bouncing the velocity of the step instead would give
    /// a resting particle the bounce of one step of gravity every step, so it never settled.
    /// Returns whether any particle was behind a wall.
    pub(super) fn walls(&mut self, before: &[Vector<f64, D>]) -> bool {
        let (e, mu) = (self.params.restitution, self.params.friction);
        // (axis, position, side +1 lower / -1 upper): the ground and two walls per axis, on
        // the stack (D ≤ 3).
        let mut planes = [(0usize, 0.0, 0.0); 7];
        let mut count = 0;
        if let Some(g) = self.params.ground {
            planes[count] = (1, g, 1.0);
            count += 1;
        }
        if let Some((lo, hi)) = self.params.walls {
            for k in 0..D {
                planes[count] = (k, lo[k], 1.0);
                planes[count + 1] = (k, hi[k], -1.0);
                count += 2;
            }
        }
        let planes = &planes[..count];
        let mut acted = false;
        if planes.is_empty() {
            return acted;
        }
        for i in 0..self.x.len() {
            if self.pinned[i] {
                continue;
            }
            for &(axis, pos, side) in planes {
                if (self.x[i][axis] - pos) * side < 0.0 {
                    acted = true;
                    self.x[i][axis] = pos;
                    if self.v[i][axis] * side < 0.0 {
                        self.v[i][axis] = -e * (before[i][axis] * side).min(0.0) * side;
                    }
                    for k in 0..D {
                        if k != axis {
                            self.v[i][k] *= 1.0 - mu;
                        }
                    }
                }
            }
        }
        acted
    }
}
