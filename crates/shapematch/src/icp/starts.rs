//! The starting poses of a registration (see [`super::Starts`]).

use super::{invalid, Pose, Starts};
use crate::decomp::Decompose;
use crate::error::Error;
use crate::mat::{Mat, Vector};

/// The centroid and the RMS distance of the points from it.
pub(crate) fn centre<const D: usize>(points: &[[f64; D]]) -> (Vector<f64, D>, f64) {
    let n = points.len() as f64;
    // Relative to the first point, so sets far from the origin keep their spread's accuracy.
    let origin = Vector(points[0]);
    let mut mean = Vector::zero();
    for p in points {
        mean = mean + (Vector(*p) - origin) / n;
    }
    let c = origin + mean;
    let var = points
        .iter()
        .map(|p| (Vector(*p) - c).norm_squared())
        .sum::<f64>()
        / n;
    (c, var.sqrt())
}

/// `Σ (x − c)(x − c)ᵀ / n`.
fn covariance<const D: usize>(points: &[[f64; D]], c: Vector<f64, D>) -> Mat<f64, D> {
    let n = points.len() as f64;
    let mut m = Mat::zero();
    for p in points {
        let x = Vector(*p) - c;
        m = m + x.outer(x) / n;
    }
    m
}

/// The permutations of `0..D` (D = 2 or 3) in lexicographic order, the identity first.
fn permutations<const D: usize>() -> Vec<[usize; D]> {
    let all: &[[usize; 3]] = if D == 2 {
        &[[0, 1, 2], [1, 0, 2]]
    } else {
        &[
            [0, 1, 2],
            [0, 2, 1],
            [1, 0, 2],
            [1, 2, 0],
            [2, 0, 1],
            [2, 1, 0],
        ]
    };
    all.iter().map(|p| core::array::from_fn(|k| p[k])).collect()
}

/// The proper rotations taking the source's principal axes onto the target's: `V_t P V_sᵀ`
/// for every signed permutation `P` that makes the determinant +1 (24 in 3D, 4 in 2D). The
/// axes' own order comes first (its sign combinations); the others follow, for shapes whose
/// variances are close enough that sampling or noise swaps the axes.
fn principal_frames<const D: usize>(
    source: &[[f64; D]],
    target: &[[f64; D]],
    cs: Vector<f64, D>,
    ct: Vector<f64, D>,
) -> Vec<Mat<f64, D>>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let vs = covariance(source, cs).eigh().vectors;
    let vt = covariance(target, ct).eigh().vectors;
    let det = |m: &Mat<f64, D>| m.det().signum();
    let parity = det(&vs) * det(&vt);
    let mut out = Vec::new();
    for perm in permutations::<D>() {
        // The sign of the permutation: its number of inversions.
        let inversions = (0..D)
            .flat_map(|i| (i + 1..D).map(move |j| (i, j)))
            .filter(|&(i, j)| perm[i] > perm[j])
            .count();
        let sign = if inversions % 2 == 0 { 1.0 } else { -1.0 };
        // The first D − 1 signs are free; the last one makes det P = det V_s det V_t.
        for bits in 0..1usize << (D - 1) {
            let mut s = [1.0; D];
            for (k, sk) in s.iter_mut().take(D - 1).enumerate() {
                if bits >> k & 1 == 1 {
                    *sk = -1.0;
                }
            }
            s[D - 1] = parity * sign * s[..D - 1].iter().product::<f64>();
            // Column j of P is s_j times the unit vector perm[j].
            let mut p = Mat::zero();
            for j in 0..D {
                p.0[perm[j]][j] = s[j];
            }
            out.push(vt * p * vs.transpose());
        }
    }
    out
}

/// SplitMix64 (Steele, Lea & Flood 2014): a small, fixed generator, so the random starts are
/// the same on every machine and run.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn uniform(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box–Muller).
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * (1.0 - u).ln()).sqrt() * (core::f64::consts::TAU * v).cos()
    }
}

/// The `k`-th seeded random rotation, uniform on SO(D): a uniform angle in 2D, the unit
/// quaternion of four normal variates in 3D.
fn random_rotation<const D: usize>(k: usize) -> Mat<f64, D> {
    let mut g = SplitMix(0x5348_4150_454D_4154 ^ k as u64);
    let m: [[f64; 3]; 3] = if D == 2 {
        let (s, c) = (core::f64::consts::TAU * g.uniform()).sin_cos();
        [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    } else {
        let mut q = [0.0; 4];
        let mut norm = 0.0;
        while norm < 1e-6 {
            q = core::array::from_fn(|_| g.normal());
            norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        }
        let [x, y, z, w] = q.map(|v| v / norm);
        [
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - z * w),
                2.0 * (x * z + y * w),
            ],
            [
                2.0 * (x * y + z * w),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - x * w),
            ],
            [
                2.0 * (x * z - y * w),
                2.0 * (y * z + x * w),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ]
    };
    Mat(core::array::from_fn(|i| core::array::from_fn(|j| m[i][j])))
}

fn finite<const D: usize>(m: &Mat<f64, D>) -> bool {
    m.0.iter().flatten().all(|x| x.is_finite())
}

/// The starting poses (see [`Starts`]); with `scale`, the scale of every start but a given
/// `init` is the ratio of the target's RMS radius to the source's.
pub(crate) fn poses<const D: usize>(
    source: &[[f64; D]],
    target: &[[f64; D]],
    init: Option<Pose<D>>,
    starts: Starts<'_, D>,
    scale: bool,
) -> Result<Vec<Pose<D>>, Error>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let ((cs, rs), (ct, rt)) = (centre(source), centre(target));
    let c = if scale && rs > 0.0 && rt > 0.0 {
        rt / rs
    } else {
        1.0
    };
    let about = |r: Mat<f64, D>| Pose {
        rotation: r,
        translation: ct - r * cs * c,
        scale: c,
    };
    if let Some(p) = init {
        let valid = p.scale.is_finite()
            && p.scale > 0.0
            && p.translation.0.iter().all(|x| x.is_finite())
            && finite(&p.rotation);
        if !valid {
            return Err(invalid("init", "must be finite with a positive scale"));
        }
    }
    match starts {
        Starts::Rotations(rs) => {
            if rs.is_empty() {
                return Err(invalid("starts", "must hold at least one rotation"));
            }
            if !rs.iter().all(finite) {
                return Err(invalid("starts", "must be finite"));
            }
            Ok(rs.iter().map(|&r| about(r)).collect())
        }
        Starts::Count(0) => Err(invalid("starts", "must be at least 1")),
        Starts::Count(k) => {
            let mut out = Vec::with_capacity(k);
            out.push(init.unwrap_or_else(|| about(Mat::identity())));
            out.extend(
                principal_frames(source, target, cs, ct)
                    .into_iter()
                    .map(about)
                    .take(k - 1),
            );
            let taken = out.len();
            out.extend((0..k - taken).map(|i| about(random_rotation(i))));
            Ok(out)
        }
    }
}
