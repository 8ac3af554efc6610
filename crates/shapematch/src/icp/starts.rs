//! The starting poses of a registration (see [`super::Starts`]).

use super::target::CHUNK;
use super::{invalid, plane, Pose, Search, Starts, Target, Tree};
use crate::decomp::Decompose;
use crate::error::Error;
use crate::mat::{Mat, Vector};
use core::num::NonZeroUsize;
use rayon::prelude::*;

/// The neighbour (counting the point itself as the first) whose distance says how crowded a
/// point is, and the multiple of the median such distance beyond which a point counts as
/// isolated: an outlier for the starts' centroids and axes.
const CROWD: usize = 6;
const ISOLATED: f64 = 3.0;
/// Variances within this fraction of each other leave the axes between them undetermined.
const DEGENERATE: f64 = 0.1;
/// Turns about the distinct axis of a shape with two equal variances: `π·j/SPINS`.
const SPINS: usize = 16;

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

/// The points that sit among others: those whose [`CROWD`]-th nearest point (itself the
/// first) is within [`ISOLATED`]× the median such distance. Outliers scattered about a
/// surface are isolated; its own points are not. All points where there are too few to tell
/// or the median is zero.
pub(crate) fn crowded<const D: usize>(points: &[[f64; D]], tree: &Tree<D>) -> Vec<[f64; D]>
where
    Tree<D>: Search<D>,
{
    let Some(k) = NonZeroUsize::new(CROWD).filter(|_| points.len() > 2 * CROWD) else {
        return points.to_vec();
    };
    let reach: Vec<f64> = crate::threads::install(|| {
        points
            .par_iter()
            .with_min_len(CHUNK)
            .map(|p| tree.nearest_k(p, k).last().map_or(0.0, |&(_, d2)| d2))
            .collect()
    });
    let mut sorted = reach.clone();
    let mid = sorted.len() / 2;
    let median = *sorted.select_nth_unstable_by(mid, f64::total_cmp).1;
    if median <= 0.0 {
        return points.to_vec();
    }
    let cut = ISOLATED * ISOLATED * median;
    points
        .iter()
        .zip(&reach)
        .filter(|&(_, &r)| r <= cut)
        .map(|(p, _)| *p)
        .collect()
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
/// axes' own order comes first (its sign combinations). Where two of the target's variances
/// are within [`DEGENERATE`] of each other (a shape round about one axis, or any shape in
/// 2D), the axes between them are arbitrary: each of those frames is then also turned about
/// the distinct axis by `π·j/SPINS`, `j` in bit-reversed order (90°, 45°, 135°, 22.5°, …) so
/// that any count spreads evenly. The other orders follow, for shapes whose variances are
/// close enough that sampling or noise swaps the axes.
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
    let et = covariance(target, ct).eigh();
    let vt = et.vectors;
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
    if let Some(axis) = distinct_axis(&et.values.0, &vt) {
        let signs = 1usize << (D - 1);
        let bits = SPINS.trailing_zeros();
        let spun: Vec<Mat<f64, D>> = (1..SPINS)
            .flat_map(|j| {
                let angle = core::f64::consts::PI
                    * (j.reverse_bits() >> (usize::BITS - bits)) as f64
                    / SPINS as f64;
                let w: [f64; 3] = core::array::from_fn(|a| angle * axis[a]);
                let turn = plane::rotation::<D>(&w);
                out[..signs]
                    .iter()
                    .map(move |f| turn * *f)
                    .collect::<Vec<_>>()
            })
            .collect();
        out.splice(signs..signs, spun);
    }
    out
}

/// The unit vector of the rotation axis about which the target is round (3D: the axis
/// apart from the two closest variances; 2D: the plane's normal, `[1, 0, 0]` as the angle's
/// slot), or `None` when no two variances are within [`DEGENERATE`] of each other.
fn distinct_axis<const D: usize>(values: &[f64; D], vt: &Mat<f64, D>) -> Option<[f64; 3]> {
    let close = |a: f64, b: f64| (b - a).abs() <= DEGENERATE * a.abs().max(b.abs());
    if D == 2 {
        return close(values[0], values[1]).then_some([1.0, 0.0, 0.0]);
    }
    // Ascending variances: the closer pair is 0–1 (axis 2 apart) or 1–2 (axis 0 apart).
    let apart = if values[1] - values[0] <= values[2] - values[1] {
        2
    } else {
        0
    };
    let (a, b) = if apart == 2 { (0, 1) } else { (1, 2) };
    close(values[a], values[b]).then(|| core::array::from_fn(|i| vt.0[i][apart]))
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

/// The starting poses (see [`Starts`]), each with whether it is a guess (every start but a
/// given `init`: these take the coarse-to-fine schedule), and the RMS radius of the target's
/// crowded points (where the schedule begins). Centroids, axes and radii are those of each
/// set's crowded points ([`crowded`]), which outliers do not pull. With `scale`, the scale of
/// every start but a given `init` is the ratio of the target's RMS radius to the source's.
pub(crate) fn poses<const D: usize>(
    source: &[[f64; D]],
    target: &Target<D>,
    init: Option<Pose<D>>,
    starts: Starts<'_, D>,
    scale: bool,
) -> Result<(Vec<(Pose<D>, bool)>, f64), Error>
where
    Tree<D>: Search<D>,
    Mat<f64, D>: Decompose<f64, D>,
{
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
        Starts::Rotations([]) => return Err(invalid("starts", "must hold at least one rotation")),
        Starts::Rotations(rs) if !rs.iter().all(finite) => {
            return Err(invalid("starts", "must be finite"))
        }
        Starts::Count(0) => return Err(invalid("starts", "must be at least 1")),
        Starts::Count(1) if init.is_some() => {
            return Ok((init.into_iter().map(|p| (p, false)).collect(), 0.0))
        }
        _ => {}
    }
    let source_tree = crate::threads::install(|| Tree::<D>::build(source))?;
    let src = crowded(source, &source_tree);
    let tgt = crowded(&target.points, &target.tree);
    let ((cs, rs), (ct, rt)) = (centre(&src), centre(&tgt));
    let c = if scale && rs > 0.0 && rt > 0.0 {
        rt / rs
    } else {
        1.0
    };
    let about = |r: Mat<f64, D>| {
        (
            Pose {
                rotation: r,
                translation: ct - r * cs * c,
                scale: c,
            },
            true,
        )
    };
    // A huge count is refused for want of memory here, before any work.
    let mut out = crate::alloc::with_capacity(match starts {
        Starts::Rotations(rs) => rs.len(),
        Starts::Count(k) => k,
    })?;
    match starts {
        Starts::Rotations(rs) => out.extend(rs.iter().map(|&r| about(r))),
        Starts::Count(k) => {
            out.push(init.map_or_else(|| about(Mat::identity()), |p| (p, false)));
            out.extend(
                principal_frames(&src, &tgt, cs, ct)
                    .into_iter()
                    .map(about)
                    .take(k - 1),
            );
            let taken = out.len();
            out.extend((0..k - taken).map(|i| about(random_rotation(i))));
        }
    }
    Ok((out, rt))
}

#[cfg(test)]
mod tests {
    use super::{distinct_axis, principal_frames, SPINS};
    use crate::mat::{Mat, Vector};

    /// A grid box of `a × b × c` points (spacing 1), centred, turned by `r`.
    fn box_points(dims: [usize; 3], r: &Mat<f64, 3>) -> Vec<[f64; 3]> {
        let mut out = Vec::new();
        for i in 0..dims[0] {
            for j in 0..dims[1] {
                for k in 0..dims[2] {
                    let p = Vector([i, j, k].map(|v| v as f64))
                        - Vector(dims.map(|d| (d - 1) as f64 / 2.0));
                    out.push((*r * p).0);
                }
            }
        }
        out
    }

    /// The principal-axes frames from a box of `dims` onto the same box turned by `r`.
    fn frames_of(dims: [usize; 3], r: &Mat<f64, 3>) -> Vec<Mat<f64, 3>> {
        let zero = Vector([0.0; 3]);
        let (src, tgt) = (box_points(dims, &Mat::identity()), box_points(dims, r));
        principal_frames::<3>(&src, &tgt, zero, zero)
    }

    fn turn(axis: [f64; 3], deg: f64) -> Mat<f64, 3> {
        let (s, c) = deg.to_radians().sin_cos();
        let [x, y, z] = axis;
        let k = Mat([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]);
        Mat::identity() + k * s + k * k * (1.0 - c)
    }

    fn degrees(a: &Mat<f64, 3>, b: &Mat<f64, 3>) -> f64 {
        let c = (((*a * b.transpose()).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
        c.acos().to_degrees()
    }

    fn is_rotation(m: &Mat<f64, 3>) -> bool {
        let e = *m * m.transpose() - Mat::identity();
        e.0.iter().flatten().all(|x| x.abs() < 1e-12) && (m.determinant() - 1.0).abs() < 1e-12
    }

    #[test]
    fn a_box_with_distinct_sides_gets_the_24_proper_axis_frames() {
        let r = turn([0.6, 0.0, 0.8], 150.0);
        let frames = frames_of([9, 5, 3], &r);
        assert_eq!(frames.len(), 24);
        assert!(frames.iter().all(is_rotation));
        // The axes' own order first: its four sign combinations are the box's four proper
        // symmetries composed with the true turn, one of which is the turn itself.
        let best = frames[..4]
            .iter()
            .map(|f| degrees(f, &r))
            .fold(f64::MAX, f64::min);
        // (acos near 1 resolves angles down to about 1e-6°.)
        assert!(best < 1e-5, "{best}");
        for (i, a) in frames.iter().enumerate() {
            for b in &frames[..i] {
                assert!(degrees(a, b) > 1.0);
            }
        }
    }

    #[test]
    fn a_round_shape_is_also_spun_about_its_distinct_axis() {
        // A square rod: equal variances across, a long axis apart from them.
        let r = turn([0.0, 0.6, 0.8], 70.0);
        let frames = frames_of([4, 4, 12], &r);
        let signs = 4;
        assert_eq!(frames.len(), 24 + (SPINS - 1) * signs);
        assert!(frames.iter().all(is_rotation));
        // Spin j (in bit-reversed order: 90°, 45°, 135°, 22.5°, …) turns each of the first
        // frames about the target's long axis, r·z, by that angle.
        let axis = (r * Vector([0.0, 0.0, 1.0])).0;
        let want = [90.0, 45.0, 135.0, 22.5, 112.5, 67.5, 157.5, 11.25];
        for (j, &deg) in want.iter().enumerate() {
            for s in 0..signs {
                let spun = frames[signs + j * signs + s];
                let expected = turn(axis, deg) * frames[s];
                let turned = turn(axis, -deg) * frames[s];
                let off = degrees(&spun, &expected).min(degrees(&spun, &turned));
                assert!(off < 1e-6, "spin {j}, sign {s}: {off}");
            }
        }
    }

    #[test]
    fn the_distinct_axis_needs_two_close_variances() {
        let vt = Mat::identity();
        assert_eq!(
            distinct_axis::<3>(&[1.0, 1.05, 4.0], &vt),
            Some([0.0, 0.0, 1.0])
        );
        assert_eq!(
            distinct_axis::<3>(&[1.0, 4.0, 4.2], &vt),
            Some([1.0, 0.0, 0.0])
        );
        assert_eq!(distinct_axis::<3>(&[1.0, 2.0, 4.0], &vt), None);
        assert_eq!(
            distinct_axis::<2>(&[1.0, 1.05], &Mat::identity()),
            Some([1.0, 0.0, 0.0])
        );
        assert_eq!(distinct_axis::<2>(&[1.0, 2.0], &Mat::identity()), None);
    }
}
