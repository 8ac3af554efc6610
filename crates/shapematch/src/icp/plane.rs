//! The point-to-plane step (Chen & Medioni 1992), linearised as in Low 2004.
//!
//! With `yᵢ` the moved source points, `qᵢ` their partners and `nᵢ` the partners' unit
//! normals, the step minimises `Σ wᵢ ((R yᵢ + τ − qᵢ) · nᵢ)²` with `R ≈ I + [ω]×` about the
//! centre `c` of the moved source: each pair gives the row `aᵢ = [(yᵢ − c) × nᵢ, nᵢ]` and
//! the residual `rᵢ = (yᵢ − qᵢ) · nᵢ`, and `(Σ wᵢ aᵢaᵢᵀ) x = −Σ wᵢ aᵢ rᵢ` gives `x = (ω, τ)`
//! (in 2D, `ω` is one angle and the cross product a scalar: 3 unknowns instead of 6). Lengths
//! are divided by the source's RMS radius first, so rotation and translation unknowns are of
//! one size and the system is well conditioned. The update applies the exact rotation by
//! `|ω|` about `ω` (Rodrigues), not the linearisation, so every pose stays a rotation.
//!
//! The linearised step can overshoot (and then cycle between two poses), so a step that
//! raises the objective is halved, up to four times, until it does not; should none descend
//! the full step is taken, and the best pose seen is the result ([`super::Problem::run`]).

use super::{Loss, Match, Pose, Problem, Search, Tree};
use crate::decomp::Decompose;
use crate::mat::{Mat, Vector};
use rayon::prelude::*;

use super::target::CHUNK;

/// Unknowns at most (3D: 3 rotation, 3 translation).
const M: usize = 6;

/// The normal equations `A x = b` (upper triangle of `A`).
#[derive(Clone, Copy)]
struct Normal {
    a: [[f64; M]; M],
    b: [f64; M],
}

impl Normal {
    fn zero() -> Self {
        Normal {
            a: [[0.0; M]; M],
            b: [0.0; M],
        }
    }

    fn add(mut self, o: &Normal) -> Self {
        for i in 0..M {
            self.b[i] += o.b[i];
            for j in i..M {
                self.a[i][j] += o.a[i][j];
            }
        }
        self
    }
}

/// `aᵢ` for the centred, scaled point `y` and normal `n`.
#[inline(always)]
fn row<const D: usize>(y: &Vector<f64, D>, n: &Vector<f64, D>) -> [f64; M] {
    let mut a = [0.0; M];
    if D == 2 {
        a[0] = y[0] * n[1] - y[1] * n[0];
        a[1] = n[0];
        a[2] = n[1];
    } else {
        a[0] = y[1] * n[2] - y[2] * n[1];
        a[1] = y[2] * n[0] - y[0] * n[2];
        a[2] = y[0] * n[1] - y[1] * n[0];
        a[3] = n[0];
        a[4] = n[1];
        a[5] = n[2];
    }
    a
}

/// Solve the `m`×`m` system by Cholesky, with a ridge of `1e-12` of the largest diagonal
/// entry so that directions the pairs do not constrain (a plane sliding in itself) get no
/// step rather than an arbitrary one; `None` when nothing constrains the pose.
fn solve(e: &Normal, m: usize) -> Option<[f64; M]> {
    let big = (0..m).map(|i| e.a[i][i]).fold(0.0, f64::max);
    if !(big > 0.0 && big.is_finite()) {
        return None;
    }
    let ridge = 1e-12 * big;
    let mut l = [[0.0; M]; M];
    for i in 0..m {
        for j in 0..=i {
            let mut s = e.a[j][i] + if i == j { ridge } else { 0.0 };
            for k in 0..j {
                s -= l[i][k] * l[j][k];
            }
            l[i][j] = if i == j {
                s.max(ridge).sqrt()
            } else {
                s / l[j][j]
            };
        }
    }
    let mut x = [0.0; M];
    for i in 0..m {
        let s = (0..i).fold(-e.b[i], |s, k| s - l[i][k] * x[k]);
        x[i] = s / l[i][i];
    }
    for i in (0..m).rev() {
        let s = (i + 1..m).fold(x[i], |s, k| s - l[k][i] * x[k]);
        x[i] = s / l[i][i];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// The rotation by the angle `w[0]` (2D), or by `|w|` about `w` (3D, Rodrigues).
pub(super) fn rotation<const D: usize>(w: &[f64]) -> Mat<f64, D> {
    let m: [[f64; 3]; 3] = if D == 2 {
        let (s, c) = w[0].sin_cos();
        [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    } else {
        let theta = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        if theta == 0.0 {
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        } else {
            let k = [w[0] / theta, w[1] / theta, w[2] / theta];
            let s = theta.sin();
            // 1 − cos θ without cancellation.
            let h = 2.0 * (theta / 2.0).sin().powi(2);
            let mut m = [[0.0; 3]; 3];
            let cross = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
            for i in 0..3 {
                for j in 0..3 {
                    let kk = k[i] * k[j] - if i == j { 1.0 } else { 0.0 };
                    m[i][j] = if i == j { 1.0 } else { 0.0 } + s * cross[i][j] + h * kk;
                }
            }
            m
        }
    };
    Mat(core::array::from_fn(|i| core::array::from_fn(|j| m[i][j])))
}

/// A point-to-plane step: the unknowns `x = (ω, τ)` about the centre `c`, lengths in units
/// of `unit`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Step<const D: usize> {
    x: [f64; M],
    c: Vector<f64, D>,
    unit: f64,
}

impl<const D: usize> Step<D> {
    /// `pose` followed by the fraction `t` of the step.
    pub(super) fn apply(&self, pose: &Pose<D>, t: f64) -> Pose<D> {
        let nrot = if D == 2 { 1 } else { 3 };
        let w: [f64; 3] = core::array::from_fn(|a| if a < nrot { t * self.x[a] } else { 0.0 });
        let r = rotation::<D>(&w);
        let tau = Vector(core::array::from_fn(|a| t * self.x[nrot + a] * self.unit));
        Pose {
            rotation: r * pose.rotation,
            translation: r * (pose.translation - self.c) + self.c + tau,
            scale: pose.scale,
        }
    }
}

/// The point-to-plane step from `pose` with the pairs `matches`; `None` when the pairs
/// constrain nothing.
pub(super) fn step<const D: usize>(
    p: &Problem<'_, D>,
    loss: &Loss,
    pose: &Pose<D>,
    matches: &[Match],
) -> Option<Step<D>>
where
    Tree<D>: Search<D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    let normals = p.target.normals.as_deref()?;
    let (cs, rs) = p.centre;
    let c = pose.apply(&cs.0);
    let unit = if rs > 0.0 { pose.scale * rs } else { 1.0 };
    let m = if D == 2 { 3 } else { 6 };
    let partial = |(k, chunk): (usize, &[Match])| {
        let mut e = Normal::zero();
        for (l, mt) in chunk.iter().enumerate() {
            if mt.d2 > loss.cut2 {
                continue;
            }
            let w = loss.weight(mt.r2);
            let j = mt.j as usize;
            let y = pose.apply(&p.source[k * CHUNK + l]);
            let n = normals[j];
            let r = (y - Vector(p.target.points[j])).dot(n) / unit;
            let a = row::<D>(&((y - c) / unit), &n);
            for i in 0..m {
                e.b[i] += w * a[i] * r;
                for jj in i..m {
                    e.a[i][jj] += w * a[i] * a[jj];
                }
            }
        }
        e
    };
    // Partial sums per fixed chunk, added in chunk order: the same bits on any thread count.
    let parts: Vec<Normal> = if matches.len() <= CHUNK {
        matches.chunks(CHUNK).enumerate().map(partial).collect()
    } else {
        crate::threads::install(|| matches.par_chunks(CHUNK).enumerate().map(partial).collect())
    };
    let e = parts.iter().fold(Normal::zero(), |acc, x| acc.add(x));
    Some(Step {
        x: solve(&e, m)?,
        c,
        unit,
    })
}
