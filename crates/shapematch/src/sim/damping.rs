//! The damping of position-based dynamics (Müller et al. 2007, §3.5) and the rigid motion
//! of a body that it, and the energy budget, keep: velocities are moved toward their
//! mass-weighted projection on rigid motions, which has the same linear and angular
//! momentum.

use super::{cross3, embed, pinv3, BodyInfo, World};
use crate::decomp::Decompose;
use crate::mat::{Mat, Vector};

impl<const D: usize> World<D>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    /// Müller et al. 2007, §3.5: per body with damping `k`, `vᵢ += k (v_cm + ω × rᵢ − vᵢ)`
    /// with `rᵢ = xᵢ − x_cm` and `ω = I⁻¹ Σ mᵢ rᵢ × vᵢ` (pseudo-inverse for collinear
    /// bodies). The correction carries no linear momentum (`Σ mᵢ (v_cm − vᵢ) = 0`,
    /// `Σ mᵢ rᵢ = 0`) and no angular momentum (`Σ mᵢ rᵢ × (ω × rᵢ) = I ω`), and removes
    /// kinetic energy (it moves `v` toward its mass-weighted projection on rigid motions).
    /// Pinned particles are left out.
    /// `rigid` is scratch room for the rigid motion of a body (reserved by the step).
    pub(super) fn damp(&self, v: &mut [Vector<f64, D>], rigid: &mut Vec<Vector<f64, D>>) {
        for b in self.bodies.iter().filter(|b| b.damping > 0.0) {
            rigid.clear();
            rigid.resize(b.len, Vector::zero());
            self.rigid_part(b, v, rigid);
            for i in (b.first..b.first + b.len).filter(|&i| !self.pinned[i]) {
                v[i] = v[i] + (rigid[i - b.first] - v[i]) * b.damping;
            }
        }
    }

    /// [`Self::rigid_part`] of each of `bodies` (contiguous, in order) into `out`, halves in
    /// parallel: no list of the bodies' parts to allocate.
    pub(super) fn rigid_parts_in_parallel(&self, bodies: &[BodyInfo], out: &mut [Vector<f64, D>]) {
        if let [b] = bodies {
            return self.rigid_part(b, &self.v, out);
        }
        let (left, right) = bodies.split_at(bodies.len() / 2);
        let (a, b) = out.split_at_mut(left.iter().map(|b| b.len).sum());
        rayon::join(
            || self.rigid_parts_in_parallel(left, a),
            || self.rigid_parts_in_parallel(right, b),
        );
    }

    /// The rigid motion `v_cm + ω × rᵢ` of body `b`'s free particles under velocities `v`
    /// (`rᵢ = xᵢ − x_cm`, `ω = I⁻¹ Σ mᵢ rᵢ × vᵢ`, pseudo-inverse for collinear bodies): the
    /// mass-weighted projection of `v` onto rigid motions, which has the same linear and
    /// angular momentum. Written into `out` (the body's particles) at the free particles.
    pub(super) fn rigid_part(
        &self,
        b: &BodyInfo,
        v: &[Vector<f64, D>],
        out: &mut [Vector<f64, D>],
    ) {
        let free = || (b.first..b.first + b.len).filter(|&i| !self.pinned[i]);
        let mass: f64 = free().map(|i| self.m[i]).sum();
        if free().next().is_none() {
            return;
        }
        let (mut xc, mut vc) = (Vector::<f64, D>::zero(), Vector::<f64, D>::zero());
        for i in free() {
            xc = xc + self.x[i] * self.m[i];
            vc = vc + v[i] * self.m[i];
        }
        let (xc, vc) = (xc / mass, vc / mass);
        let (mut l, mut inertia) = ([0.0; 3], Mat::<f64, 3>::zero());
        for i in free() {
            let r = embed(self.x[i] - xc);
            let li = cross3(self.x[i] - xc, v[i]);
            let r2 = r.norm_squared();
            for a in 0..3 {
                l[a] += self.m[i] * li[a];
                for c in 0..3 {
                    let delta = if a == c { r2 } else { 0.0 };
                    inertia.0[a][c] += self.m[i] * (delta - r[a] * r[c]);
                }
            }
        }
        let omega = pinv3(&inertia) * Vector(l);
        for i in free() {
            let spin = cross3(Vector(omega.0), embed(self.x[i] - xc));
            out[i - b.first] = vc + Vector(core::array::from_fn(|k| spin[k]));
        }
    }
}
