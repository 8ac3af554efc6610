//! One shape-matching cluster: its rest shape, precomputed moments, and goal computation.

use super::error::SimError;
use super::{Mode, Plasticity, RotationMethod};
use crate::alloc::with_capacity;
use crate::decomp::Decompose;
use crate::mat::{Mat, Vector};

/// Largest number of quadratic coordinates: 3 linear + 3 squares + 3 cross terms (3D).
const KMAX: usize = 9;

/// Quadratic-mode data: centred `q̃` of every member and `Ã_qq⁺` (K×K, row-major, at most
/// KMAX×KMAX: on the stack, so that a plastic step allocates nothing). `q̃` is
/// built from `q / scale` (the cluster's RMS radius), so that linear and quadratic moments
/// are of the same size and a relative threshold can tell degenerate directions (a cluster
/// only two particles thick has `x²` affine in `x`) from genuine ones.
#[derive(Clone)]
struct QuadraticFit {
    k: usize,
    scale: f64,
    qt: Vec<[f64; KMAX]>,
    inv: [f64; KMAX * KMAX],
}

impl QuadraticFit {
    /// The goals of `cluster`'s members at `x` (centre `cm`, rotation `r`): `Ã_pq = Σ w p q̃ᵀ`
    /// (D×K), `Ã = Ã_pq Ã_qq⁺`, `T̃ = β Ã + (1 − β)[R 0]`, each goal `T̃ q̃ + cm`. `K` is
    /// `self.k`, the number of quadratic terms (5 in 2D, 9 in 3D).
    #[inline(always)]
    fn fill<const D: usize, const K: usize>(
        &self,
        cluster: &Cluster<D>,
        x: &[Vector<f64, D>],
        cm: Vector<f64, D>,
        r: &Mat<f64, D>,
        beta: f64,
        out: &mut [Vector<f64, D>],
    ) {
        debug_assert_eq!(self.k, K);
        let mut apq_t = [[0.0; K]; D];
        for ((&i, &w), t) in cluster.members.iter().zip(&cluster.w).zip(&self.qt) {
            let p = x[i] - cm;
            for a in 0..D {
                for b in 0..K {
                    apq_t[a][b] += w * p[a] * t[b];
                }
            }
        }
        let mut tt = [[0.0; K]; D];
        for a in 0..D {
            for b in 0..K {
                let mut s = 0.0;
                for c in 0..K {
                    s += apq_t[a][c] * self.inv[c * K + b];
                }
                // R̃ = [R 0] acts on q = scale · q̃[..D].
                let rigid = if b < D { r.0[a][b] * self.scale } else { 0.0 };
                tt[a][b] = beta * s + (1.0 - beta) * rigid;
            }
        }
        for (g, t) in out.iter_mut().zip(&self.qt) {
            let mut y = cm;
            for a in 0..D {
                for b in 0..K {
                    y[a] += tt[a][b] * t[b];
                }
            }
            *g = y;
        }
    }
}

/// Relative eigenvalue threshold of `Ã_qq⁺` (on the scaled coordinates).
const QUAD_RCOND: f64 = 1e-9;

pub(super) struct Cluster<const D: usize> {
    pub(super) members: Vec<usize>,
    w: Vec<f64>,
    total: f64,
    q0: Vec<Vector<f64, D>>,
    q: Vec<Vector<f64, D>>,
    aqq: Mat<f64, D>,
    aqq_inv: Mat<f64, D>,
    /// `‖Q‖² = Σ wᵢ ‖q⁰ᵢ‖²` of the original rest shape: the size of linear goals.
    size0: f64,
    quad: Option<QuadraticFit>,
    mode: Mode,
    method: RotationMethod,
    plasticity: Option<Plasticity>,
    rotation: Mat<f64, D>,
    pub(super) sp: Mat<f64, D>,
    /// Room for a trial rest shape `q` and its `q̃` (plastic clusters only), reserved when the
    /// cluster is made: plastic flow swaps buffers instead of allocating, so a step cannot
    /// fail for memory half-way.
    spare_q: Vec<Vector<f64, D>>,
    spare_qt: Vec<[f64; KMAX]>,
}

/// `[q, q², cross terms]` without the centring: D + D(D+1)/2 entries.
fn quadratic_terms<const D: usize>(q: &Vector<f64, D>) -> ([f64; KMAX], usize) {
    let mut t = [0.0; KMAX];
    t[..D].copy_from_slice(&q.0);
    if D == 2 {
        t[2..5].copy_from_slice(&[q[0] * q[0], q[1] * q[1], q[0] * q[1]]);
        (t, 5)
    } else {
        let (x, y, z) = (q[0], q[1], q[2]);
        t[3..9].copy_from_slice(&[x * x, y * y, z * z, x * y, y * z, z * x]);
        (t, 9)
    }
}

/// Pseudo-inverse of a symmetric positive semi-definite `k`×`k` matrix (row-major) by cyclic
/// Jacobi, dropping eigenvalues at or below `rcond·λ_max` (degenerate clusters: collinear,
/// coplanar, too few particles for the quadratic terms).
fn pinv_sym(a: &[f64; KMAX * KMAX], k: usize, rcond: f64) -> [f64; KMAX * KMAX] {
    let mut b = *a;
    let mut v = [0.0; KMAX * KMAX];
    for i in 0..k {
        v[i * k + i] = 1.0;
    }
    let norm: f64 = b[..k * k].iter().map(|x| x * x).sum::<f64>().sqrt();
    for _ in 0..30 {
        let mut off = 0.0;
        for p in 0..k {
            for q in p + 1..k {
                off += b[p * k + q] * b[p * k + q];
            }
        }
        if off.sqrt() <= f64::EPSILON * norm {
            break;
        }
        for p in 0..k {
            for q in p + 1..k {
                let apq = b[p * k + q];
                if apq == 0.0 {
                    continue;
                }
                let d = b[q * k + q] - b[p * k + p];
                let t = -(2.0 * apq) * if d < 0.0 { -1.0 } else { 1.0 }
                    / (d.abs() + (d * d + 4.0 * apq * apq).sqrt());
                let c = 1.0 / (1.0 + t * t).sqrt();
                let s = t * c;
                for r in 0..k {
                    let (xp, xq) = (b[r * k + p], b[r * k + q]);
                    b[r * k + p] = c * xp + s * xq;
                    b[r * k + q] = c * xq - s * xp;
                }
                for r in 0..k {
                    let (xp, xq) = (b[p * k + r], b[q * k + r]);
                    b[p * k + r] = c * xp + s * xq;
                    b[q * k + r] = c * xq - s * xp;
                }
                for r in 0..k {
                    let (xp, xq) = (v[r * k + p], v[r * k + q]);
                    v[r * k + p] = c * xp + s * xq;
                    v[r * k + q] = c * xq - s * xp;
                }
            }
        }
    }
    let top = (0..k).map(|i| b[i * k + i]).fold(0.0, f64::max);
    let tol = rcond * top;
    let mut out = [0.0; KMAX * KMAX];
    for e in 0..k {
        let lam = b[e * k + e];
        if lam > tol && top > 0.0 {
            for i in 0..k {
                for j in 0..k {
                    out[i * k + j] += v[i * k + e] * v[j * k + e] / lam;
                }
            }
        }
    }
    out
}

/// A cluster's centre and `A_pq` at the current positions, and the rotation of `A_pq`'s
/// polar decomposition where the caller computed it.
#[derive(Clone, Copy, Debug)]
pub(super) struct Moment<const D: usize> {
    pub(super) cm: Vector<f64, D>,
    pub(super) apq: Mat<f64, D>,
    pub(super) polar: Option<Mat<f64, D>>,
}

impl<const D: usize> Cluster<D>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    pub(super) fn new(
        members: Vec<usize>,
        w: Vec<f64>,
        rest: &[Vector<f64, D>],
        mode: Mode,
        method: RotationMethod,
        plasticity: Option<Plasticity>,
    ) -> Result<Self, SimError> {
        let n = rest.len();
        let total: f64 = w.iter().sum();
        let mut cm = Vector::zero();
        for (r, &wi) in rest.iter().zip(&w) {
            cm = cm + *r * wi;
        }
        let cm = cm / total;
        let mut q0: Vec<Vector<f64, D>> = with_capacity(n)?;
        q0.extend(rest.iter().map(|r| *r - cm));
        let size0 = q0
            .iter()
            .zip(&w)
            .map(|(q, &wi)| wi * q.norm_squared())
            .sum();
        let mut q = with_capacity(n)?;
        q.extend_from_slice(&q0);
        let quadratic = matches!(mode, Mode::Quadratic { .. });
        let room = |wanted: bool| if wanted { n } else { 0 };
        let qt = with_capacity(room(quadratic))?;
        let spare_q = with_capacity(room(plasticity.is_some()))?;
        let spare_qt = with_capacity(room(plasticity.is_some() && quadratic))?;
        let mut c = Cluster {
            members,
            w,
            total,
            q,
            q0,
            aqq: Mat::zero(),
            aqq_inv: Mat::zero(),
            size0,
            quad: None,
            mode,
            method,
            plasticity,
            rotation: Mat::identity(),
            sp: Mat::identity(),
            spare_q,
            spare_qt,
        };
        c.precompute(qt);
        Ok(c)
    }

    /// `A_qq⁺` and, in quadratic mode, the centred `q̃` (written into `qt`, which has room
    /// for every member) and `Ã_qq⁺` of the current rest shape.
    fn precompute(&mut self, mut qt: Vec<[f64; KMAX]>) {
        let mut aqq = Mat::<f64, D>::zero();
        for (q, &w) in self.q.iter().zip(&self.w) {
            aqq = aqq + q.outer(*q) * w;
        }
        let e = aqq.eigh();
        let top = e.values[D - 1];
        let mut inv = Vector::<f64, D>::zero();
        for k in 0..D {
            if e.values[k] > D as f64 * f64::EPSILON * top && top > 0.0 {
                inv[k] = 1.0 / e.values[k];
            }
        }
        self.aqq = aqq;
        self.aqq_inv = e.vectors * Mat::from_diagonal(inv) * e.vectors.transpose();
        if let Mode::Quadratic { .. } = self.mode {
            let var: f64 = self
                .q
                .iter()
                .zip(&self.w)
                .map(|(q, &w)| w * q.norm_squared())
                .sum();
            let scale = (var / self.total).sqrt().max(f64::MIN_POSITIVE);
            qt.clear();
            let mut mean = [0.0; KMAX];
            let mut k = 0;
            for (q, &w) in self.q.iter().zip(&self.w) {
                let (t, kk) = quadratic_terms(&(*q / scale));
                k = kk;
                for j in D..k {
                    mean[j] += w * t[j] / self.total;
                }
                qt.push(t);
            }
            for t in &mut qt {
                for j in D..k {
                    t[j] -= mean[j];
                }
            }
            let mut a = [0.0; KMAX * KMAX];
            for (t, &w) in qt.iter().zip(&self.w) {
                for i in 0..k {
                    for j in 0..k {
                        a[i * k + j] += w * t[i] * t[j];
                    }
                }
            }
            self.quad = Some(QuadraticFit {
                k,
                scale,
                inv: pinv_sym(&a, k, QUAD_RCOND),
                qt,
            });
        }
    }

    /// Rotation of `A_pq`: exact polar, or warm-started iterations from `start`.
    fn rotation_of(&self, apq: &Mat<f64, D>) -> Mat<f64, D> {
        match self.method {
            RotationMethod::Polar => apq.polar().rotation,
            RotationMethod::WarmStart { iterations } => {
                warm_rotation(apq, self.rotation, iterations)
            }
        }
    }

    /// The members' centre at the positions `x` and `A_pq` about it: the first pass of
    /// [`Self::goals`].
    #[inline(always)]
    pub(super) fn moment(&self, x: &[Vector<f64, D>]) -> Moment<D> {
        let mut cm = Vector::zero();
        for (&i, &w) in self.members.iter().zip(&self.w) {
            cm = cm + x[i] * w;
        }
        let cm = cm / self.total;
        Moment {
            cm,
            apq: self.apq(x, cm),
            polar: None,
        }
    }

    /// Whether the cluster's rotation is the exact polar one of `A_pq`, which the caller may
    /// then compute for several clusters at once (into [`Moment::polar`]).
    pub(super) fn exact_polar(&self) -> bool {
        matches!(self.method, RotationMethod::Polar)
    }

    /// Goal positions of the members (into `out`), from the positions `x` and their
    /// [`Self::moment`]. With `update_state`, first the plastic flow, then the warm-start
    /// rotation advance. Returns `[Σ wᵢ ‖xᵢ − gᵢ‖², Σ wᵢ vᵢ·(xᵢ − gᵢ)]` with the velocities
    /// `v` (of all particles).
    #[inline(always)]
    pub(super) fn goals(
        &mut self,
        x: &[Vector<f64, D>],
        v: &[Vector<f64, D>],
        out: &mut [Vector<f64, D>],
        h: f64,
        update_state: bool,
        m: Moment<D>,
    ) -> [f64; 2] {
        let Moment { cm, mut apq, polar } = m;
        let mut r = polar.unwrap_or_else(|| self.rotation_of(&apq));
        if update_state {
            if let Some(p) = self.plasticity {
                if self.plastic_flow(x, cm, (apq, r), out, h, p) {
                    apq = self.apq(x, cm);
                    r = self.rotation_of(&apq);
                }
            }
            self.rotation = r;
        }
        self.fill(x, cm, &apq, &r, out);
        // Both sums in one pass over the members (each in the order of its own pass).
        let mut e = [0.0; 2];
        for ((&i, &w), g) in self.members.iter().zip(&self.w).zip(&*out) {
            e[0] += w * (*g - x[i]).norm_squared();
            e[1] += w * v[i].dot(x[i] - *g);
        }
        e
    }

    /// `Σ wᵢ vᵢ·(xᵢ − gᵢ)`, for the goals `goals` of the positions `x`.
    pub(super) fn velocity_sum(
        &self,
        x: &[Vector<f64, D>],
        v: &[Vector<f64, D>],
        goals: &[Vector<f64, D>],
    ) -> f64 {
        let mut e = 0.0;
        for ((&i, &w), g) in self.members.iter().zip(&self.w).zip(goals) {
            e += w * v[i].dot(x[i] - *g);
        }
        e
    }

    /// `A_pq = Σ wᵢ (xᵢ − c) qᵢᵀ`.
    #[inline(always)]
    fn apq(&self, x: &[Vector<f64, D>], cm: Vector<f64, D>) -> Mat<f64, D> {
        let mut apq = Mat::<f64, D>::zero();
        for ((&i, &w), q) in self.members.iter().zip(&self.w).zip(&self.q) {
            apq = apq + (x[i] - cm).outer(*q) * w;
        }
        apq
    }

    /// `Σ wᵢ ‖gᵢ − xᵢ‖²`: the cluster's shape-matching energy, up to the factor `α / 2h²`.
    fn misfit(&self, x: &[Vector<f64, D>], goals: &[Vector<f64, D>]) -> f64 {
        let mut e = 0.0;
        for ((&i, &w), g) in self.members.iter().zip(&self.w).zip(goals) {
            e += w * (*g - x[i]).norm_squared();
        }
        e
    }

    /// The goals for positions `x`, centre `cm`, moment `apq` and rotation `r`.
    #[inline(always)]
    fn fill(
        &self,
        x: &[Vector<f64, D>],
        cm: Vector<f64, D>,
        apq: &Mat<f64, D>,
        r: &Mat<f64, D>,
        out: &mut [Vector<f64, D>],
    ) {
        let r = *r;
        let apq = *apq;
        match self.mode {
            Mode::Rigid => {
                for (g, q) in out.iter_mut().zip(&self.q) {
                    *g = r * *q + cm;
                }
            }
            Mode::Linear { beta } => {
                let a = apq * self.aqq_inv;
                // Inverted clusters (det A ≤ 0) too: the paper's switch to R alone there
                // makes the potential jump at det A = 0, and crossing it fed energy in.
                let t = match size_preserving(&a, &self.aqq, self.size0) {
                    Some(sized) => sized * beta + r * (1.0 - beta),
                    None => r,
                };
                for (g, q) in out.iter_mut().zip(&self.q) {
                    *g = t * *q + cm;
                }
            }
            Mode::Quadratic { beta } => {
                let quad = self.quad.as_ref().expect("quadratic data");
                // The terms' count as a constant, so that the loops below unroll (the sums
                // keep their order: the same bits).
                if D == 2 {
                    quad.fill::<D, 5>(self, x, cm, &r, beta, out);
                } else {
                    quad.fill::<D, KMAX>(self, x, cm, &r, beta, out);
                }
            }
        }
    }

    /// Müller et al. 2005 eq. 16–17 with the flow per step limited to the whole elastic
    /// stretch (`min(h c_creep, 1)`: beyond 1 the factor `I + h c_creep (S − I)` overshoots
    /// and loses definiteness), normalised to `det S_p = 1`, clamped along the geodesic
    /// `S_p^t` (see mod.rs). Plastic flow dissipates energy, so a new rest shape is kept only
    /// if it does not raise the cluster's shape-matching energy at the current positions
    /// (the normalisation and the clamp could, and a cluster held at `c_max` then pumped
    /// energy into an undamped body). `rigid` is this step's `(A_pq, R)`; `out` is scratch.
    /// Returns whether the rest shape changed.
    fn plastic_flow(
        &mut self,
        x: &[Vector<f64, D>],
        cm: Vector<f64, D>,
        rigid: (Mat<f64, D>, Mat<f64, D>),
        out: &mut [Vector<f64, D>],
        h: f64,
        p: Plasticity,
    ) -> bool {
        let eye = Mat::<f64, D>::identity();
        let s = (rigid.0 * self.aqq_inv).polar().stretch;
        if spectral_deviation(&s) <= p.yield_limit {
            return false;
        }
        let rate = (h * p.creep).min(1.0);
        let e = ((eye + (s - eye) * rate) * self.sp).symmetric_part().eigh();
        if !e.values.0.iter().all(|l| *l > 0.0 && l.is_finite()) {
            return false;
        }
        let det: f64 = e.values.0.iter().product();
        let mut values = e.values.0.map(|l| l / det.powf(1.0 / D as f64));
        let dev = values.iter().map(|l| (l - 1.0).abs()).fold(0.0, f64::max);
        if dev > p.max {
            let mut t: f64 = 1.0;
            for &l in &values {
                if l > 1.0 {
                    t = t.min((1.0 + p.max).ln() / l.ln());
                } else if l < 1.0 && p.max < 1.0 {
                    t = t.min((1.0 - p.max).ln() / l.ln());
                }
            }
            values = values.map(|l| l.powf(t));
        }
        let sp = (e.vectors * Mat::from_diagonal(Vector(values)) * e.vectors.transpose())
            .symmetric_part();
        self.fill(x, cm, &rigid.0, &rigid.1, out);
        let before = self.misfit(x, out);
        // The trial shape goes into the spare buffers; the kept one's become the spares.
        let mut q = std::mem::take(&mut self.spare_q);
        q.clear();
        q.extend(self.q0.iter().map(|q| sp * *q));
        let kept = (
            self.sp,
            std::mem::replace(&mut self.q, q),
            self.aqq,
            self.aqq_inv,
            self.quad.take(),
        );
        self.sp = sp;
        let qt = std::mem::take(&mut self.spare_qt);
        self.precompute(qt);
        let apq = self.apq(x, cm);
        self.fill(x, cm, &apq, &self.rotation_of(&apq), out);
        let accepted = self.misfit(x, out) <= before;
        let (sp, q, aqq, aqq_inv, quad) = kept;
        let (spare_q, spare_quad) = if accepted {
            (q, quad)
        } else {
            (self.sp, self.aqq, self.aqq_inv) = (sp, aqq, aqq_inv);
            (
                std::mem::replace(&mut self.q, q),
                std::mem::replace(&mut self.quad, quad),
            )
        };
        self.spare_q = spare_q;
        self.spare_qt = spare_quad.map(|d| d.qt).unwrap_or_default();
        accepted
    }
}

/// `c·A` with `c = ‖Q⁰‖ / ‖A Q‖` (mass-weighted norms, `‖A Q‖² = tr(A A_qq Aᵀ)`): the
/// fitted shape scaled back to the size `size0 = ‖Q⁰‖²` of the original rest shape (not of
/// the plastic one, whose `det S_p = 1` makes it larger, so that plastic flow would always
/// raise the energy of a squashed cluster). This replaces the paper's
/// `c = det(A)^(−1/d)` (eq. 9), which makes the simulator gain energy without bound: a goal
/// `det(A)^(−1/d) A q` is the closest point of no set of shapes, so the pull toward it is no
/// gradient of a potential, and every deformation cycle of a cluster can feed it work (a
/// linear-mode body with grid clusters accelerated to 900 m/s resting on the ground). The
/// goal `c A Q` is the closest shape to the current one among the linear images of the rest
/// shape of size `‖Q⁰‖`, so the pull is the gradient of half the squared distance to that
/// set, as for the rigid goal `R Q`: shape matching conserves energy. It also stays bounded
/// where `det A → 0` (‖c A Q‖ = ‖Q⁰‖ always),
/// which the paper's factor does not. `c` is a scalar, so `A_pq (cA)ᵀ = c A_pq A_qq⁻¹ A_pqᵀ`
/// stays symmetric and angular momentum is conserved.
fn size_preserving<const D: usize>(
    a: &Mat<f64, D>,
    aqq: &Mat<f64, D>,
    size0: f64,
) -> Option<Mat<f64, D>> {
    let fitted = (*a * *aqq * a.transpose()).trace();
    (fitted > 0.0).then(|| *a * (size0 / fitted).sqrt())
}

/// `‖S − I‖₂` for symmetric `S`: the largest `|λ − 1|`.
pub(super) fn spectral_deviation<const D: usize>(s: &Mat<f64, D>) -> f64
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let e = (*s - Mat::identity()).symmetric_part().eigh();
    e.values.0.iter().map(|l| l.abs()).fold(0.0, f64::max)
}

/// Müller, Bender, Chentanez & Macklin 2016, "A robust method to extract the rotational part
/// of deformations": rotate `r` by `ω = Σₖ rₖ × aₖ / (|Σₖ rₖ·aₖ| + 10⁻⁹)` until `|ω|` is tiny,
/// on `a = A / max |Aᵢⱼ|`: the paper's `10⁻⁹` guards the division for `A` of order 1, and on
/// the unscaled `A_pq` (mass × length²) it swamped small bodies (a 1 mm body of 1 mg
/// particles hardly turned). `A` and `A / max |Aᵢⱼ|` have the same rotation.
fn warm_rotation<const D: usize>(
    a: &Mat<f64, D>,
    mut r: Mat<f64, D>,
    iterations: u32,
) -> Mat<f64, D> {
    let norm = a.0.iter().flatten().fold(0.0, |m: f64, x| m.max(x.abs()));
    if !(norm > 0.0 && norm.is_finite()) {
        return r;
    }
    let a = *a * (1.0 / norm);
    for _ in 0..iterations {
        let (mut num, mut den) = ([0.0; 3], 0.0);
        for k in 0..D {
            let (rk, ak) = (r.col(k), a.col(k));
            let c = super::cross3(rk, ak);
            for j in 0..3 {
                num[j] += c[j];
            }
            den += rk.dot(ak);
        }
        let omega = num.map(|x| x / (den.abs() + 1e-9));
        let w = (omega[0] * omega[0] + omega[1] * omega[1] + omega[2] * omega[2]).sqrt();
        if w < 1e-9 {
            break;
        }
        r = axis_angle::<D>(omega.map(|x| x / w), w) * r;
    }
    r
}

/// Rotation by `angle` about the unit `axis` (in 2D, about z).
fn axis_angle<const D: usize>(axis: [f64; 3], angle: f64) -> Mat<f64, D> {
    let (s, c) = angle.sin_cos();
    if D == 2 {
        let s = s * axis[2].signum();
        return Mat(core::array::from_fn(|i| {
            core::array::from_fn(|j| [[c, -s], [s, c]][i][j])
        }));
    }
    let [x, y, z] = axis;
    let t = 1.0 - c;
    let m = [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ];
    Mat(core::array::from_fn(|i| core::array::from_fn(|j| m[i][j])))
}
