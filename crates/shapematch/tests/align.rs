//! Alignment: known transforms are recovered, degenerate inputs are defined, errors named.

mod common;

use common::rotation;
use shapematch::align::batch::{self, PointBatch};
use shapematch::{align, align_affine, AlignOptions, Error, Mat, Points, Vector};

fn lcg(seed: &mut u64) -> f64 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

fn cloud<const D: usize>(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed;
    (0..n * D).map(|_| lcg(&mut s) * 3.0).collect()
}

fn transform<const D: usize>(p: &[f64], r: &Mat<f64, D>, c: f64, t: [f64; D]) -> Vec<f64> {
    p.chunks(D)
        .flat_map(|x| {
            let y = *r * Vector(core::array::from_fn(|k| x[k])) * c + Vector(t);
            y.0
        })
        .collect()
}

fn pts(c: &[f64]) -> Points<'_, f64> {
    Points {
        coords: c,
        weights: None,
    }
}

const SIM: AlignOptions = AlignOptions {
    scale: true,
    reflection: false,
};

#[test]
fn recovers_rigid_and_similarity_3d() {
    let src = cloud::<3>(50, 1);
    let r = rotation::<3>([0.7, -1.2, 2.5]);
    let tgt = transform(&src, &r, 1.0, [10.0, -4.0, 1e3]);
    let fit = align::<f64, 3>(pts(&src), &tgt, AlignOptions::default()).unwrap();
    assert!((fit.rotation - r).max_abs() < 1e-13);
    assert!((fit.translation - Vector([10.0, -4.0, 1e3])).max_abs() < 1e-11);
    assert_eq!(fit.scale, 1.0);
    assert!(fit.rmsd < 1e-12);
    assert_eq!(fit.rank, 3);
    let tgt = transform(&src, &r, 2.5, [1.0, 2.0, 3.0]);
    let fit = align::<f64, 3>(pts(&src), &tgt, SIM).unwrap();
    assert!((fit.scale - 2.5).abs() < 1e-13);
    assert!((fit.rotation - r).max_abs() < 1e-13);
    assert!(fit.rmsd < 1e-12);
}

#[test]
fn recovers_rigid_2d_in_f32() {
    let src = cloud::<2>(30, 2);
    let r = rotation::<2>([2.0, 0.0, 0.0]);
    let tgt = transform(&src, &r, 0.5, [3.0, -1.0]);
    let s32: Vec<f32> = src.iter().map(|&x| x as f32).collect();
    let t32: Vec<f32> = tgt.iter().map(|&x| x as f32).collect();
    let fit = align::<f32, 2>(
        Points {
            coords: &s32,
            weights: None,
        },
        &t32,
        SIM,
    )
    .unwrap();
    let r32 = Mat(r.0.map(|row| row.map(|x| x as f32)));
    assert!((fit.rotation - r32).max_abs() < 1e-6);
    assert!((fit.scale - 0.5).abs() < 1e-6);
}

#[test]
fn reflection_only_when_allowed() {
    let src = cloud::<3>(20, 3);
    let mirror = Mat([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    let tgt = transform(
        &src,
        &(rotation::<3>([0.3, 0.2, 0.1]) * mirror),
        1.0,
        [0.0; 3],
    );
    let rigid = align::<f64, 3>(pts(&src), &tgt, AlignOptions::default()).unwrap();
    assert!((rigid.rotation.determinant() - 1.0).abs() < 1e-12);
    assert!(rigid.rmsd > 0.1);
    let opts = AlignOptions {
        scale: false,
        reflection: true,
    };
    let refl = align::<f64, 3>(pts(&src), &tgt, opts).unwrap();
    assert!((refl.rotation.determinant() + 1.0).abs() < 1e-12);
    assert!(refl.rmsd < 1e-12);
}

#[test]
fn identical_inputs_give_exact_zero() {
    let src = cloud::<3>(100, 4);
    let fit = align::<f64, 3>(pts(&src), &src, SIM).unwrap();
    assert_eq!(fit.rmsd, 0.0);
    assert_eq!(fit.rotation, Mat::identity());
    assert_eq!(fit.rank, 3);
}

#[test]
fn degenerate_inputs_are_defined() {
    let one = [1.0, 2.0, 3.0];
    let fit = align::<f64, 3>(pts(&one), &[4.0, 4.0, 4.0], SIM).unwrap();
    assert_eq!(
        (fit.rank, fit.scale, fit.rotation),
        (0, 1.0, Mat::identity())
    );
    assert_eq!(fit.translation.0, [3.0, 2.0, 1.0]);

    // Two points in 3D: collinear, rank 1; R takes the source direction onto the target's
    // by the shortest rotation, about their common normal.
    let two = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0];
    let tgt = [0.0, 0.0, 0.0, 0.0, 2.0, 0.0];
    let fit = align::<f64, 3>(pts(&two), &tgt, AlignOptions::default()).unwrap();
    assert_eq!(fit.rank, 1);
    let e = Mat([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]);
    assert!((fit.rotation - e).max_abs() < 1e-15, "{:?}", fit.rotation);
    // Opposite directions: a half turn, still a rotation.
    let opp = [0.0, 0.0, 0.0, -1.0, 0.0, 0.0];
    let fit = align::<f64, 3>(pts(&two), &opp, AlignOptions::default()).unwrap();
    assert!((fit.rotation.determinant() - 1.0).abs() < 1e-15);
    assert!(fit.rmsd < 1e-15);

    // Coplanar 3D points: rank 2, R unique.
    let src = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0];
    let r = rotation::<3>([0.4, 0.5, 0.6]);
    let tgt = transform(&src, &r, 1.0, [1.0, 1.0, 1.0]);
    let fit = align::<f64, 3>(pts(&src), &tgt, AlignOptions::default()).unwrap();
    assert_eq!(fit.rank, 2);
    assert!((fit.rotation - r).max_abs() < 1e-14);

    // All target points equal: rank 0, identity, scale 1.
    let tgt = [5.0; 12];
    let fit = align::<f64, 3>(pts(&src), &tgt, SIM).unwrap();
    assert_eq!(
        (fit.rank, fit.scale, fit.rotation),
        (0, 1.0, Mat::identity())
    );
    assert!(fit.rmsd.is_finite());
}

#[test]
fn weights_select_points() {
    let src = cloud::<3>(10, 5);
    let r = rotation::<3>([1.0, 2.0, 3.0]);
    let mut tgt = transform(&src, &r, 1.0, [1.0, 0.0, 0.0]);
    tgt[27..30].copy_from_slice(&[100.0, 100.0, 100.0]); // an outlier ...
    let mut w = vec![1.0; 10];
    w[9] = 0.0; // ... with zero weight
    let fit = align::<f64, 3>(
        Points {
            coords: &src,
            weights: Some(&w),
        },
        &tgt,
        AlignOptions::default(),
    )
    .unwrap();
    assert!((fit.rotation - r).max_abs() < 1e-13);
    let twos = vec![2.0; 10];
    let a = align::<f64, 3>(
        Points {
            coords: &src,
            weights: Some(&twos),
        },
        &tgt,
        SIM,
    )
    .unwrap();
    let b = align::<f64, 3>(pts(&src), &tgt, SIM).unwrap();
    assert!((a.rotation - b.rotation).max_abs() < 1e-14);
    assert!((a.rmsd - b.rmsd).abs() < 1e-13);
}

#[test]
fn affine_recovers_linear_maps() {
    let src = cloud::<3>(40, 6);
    let m = Mat([[1.0, 0.5, 0.0], [0.0, 2.0, -1.0], [0.3, 0.0, 0.7]]);
    let tgt = transform(&src, &m, 1.0, [1.0, 2.0, 3.0]);
    let fit = align_affine::<f64, 3>(pts(&src), &tgt).unwrap();
    assert!((fit.linear - m).max_abs() < 1e-12);
    assert!(fit.rmsd < 1e-12);
    assert_eq!(fit.rank, 3);
    // Collinear source: rank 1, still finite.
    let line: Vec<f64> = (0..5)
        .flat_map(|i| [i as f64, 2.0 * i as f64, 0.0])
        .collect();
    let fit = align_affine::<f64, 3>(pts(&line), &line).unwrap();
    assert_eq!(fit.rank, 1);
    assert!(fit.rmsd < 1e-12);
}

#[test]
fn errors_name_the_problem() {
    let good = [0.0, 0.0, 1.0, 1.0];
    let bad = [0.0, 0.0, f64::NAN, 1.0];
    let opts = AlignOptions::default();
    assert_eq!(
        align::<f64, 2>(pts(&good), &bad, opts),
        Err(Error::NonFinite {
            argument: "target".into(),
            item: 0,
            point: 1
        })
    );
    assert_eq!(align::<f64, 2>(pts(&[]), &[], opts), Err(Error::NoPoints));
    let neg = [1.0, -1.0];
    assert_eq!(
        align::<f64, 2>(
            Points {
                coords: &good,
                weights: Some(&neg)
            },
            &good,
            opts
        ),
        Err(Error::NegativeWeight { item: 0, point: 1 })
    );
    assert_eq!(
        align::<f64, 2>(
            Points {
                coords: &good,
                weights: Some(&[0.0, 0.0])
            },
            &good,
            opts
        ),
        Err(Error::ZeroWeights { item: 0 })
    );
    assert!(matches!(
        align::<f64, 2>(pts(&good), &good[..2], opts),
        Err(Error::BufferLength { .. })
    ));
}

#[test]
fn batch_broadcasts_and_reports_first_bad_item() {
    let reference = cloud::<3>(25, 7);
    let count = 3000;
    let mut frames = Vec::new();
    let mut rots = Vec::new();
    for i in 0..count {
        let r = rotation::<3>([i as f64 * 0.01, 0.3, -0.2]);
        frames.extend(transform(&reference, &r, 1.0, [i as f64, 0.0, 0.0]));
        rots.push(r);
    }
    let src = PointBatch {
        data: &reference,
        items: 1,
    };
    let tgt = PointBatch {
        data: &frames,
        items: count,
    };
    let fits = batch::align::<f64, 3>(src, tgt, None, AlignOptions::default()).unwrap();
    for (fit, r) in fits.iter().zip(&rots) {
        assert!((fit.rotation - *r).max_abs() < 1e-12);
    }
    let rmsd = batch::rmsd::<f64, 3>(src, tgt, None, true).unwrap();
    assert!(rmsd.iter().all(|&x| x < 1e-11)); // offsets up to 3000: inputs carry 3000·ε
    let plain = batch::rmsd::<f64, 3>(src, tgt, None, false).unwrap();
    assert!(plain[1000] > 1.0);
    frames[2500 * 75 + 4] = f64::INFINITY;
    frames[2900 * 75] = f64::NAN;
    let tgt = PointBatch {
        data: &frames,
        items: count,
    };
    let first_bad = Error::NonFinite {
        argument: "target".into(),
        item: 2500,
        point: 1,
    };
    assert_eq!(
        batch::align::<f64, 3>(src, tgt, None, AlignOptions::default()).unwrap_err(),
        first_bad
    );
    // The superposed RMSD checks coordinates in its first pass over the points, as align does.
    assert_eq!(
        batch::rmsd::<f64, 3>(src, tgt, None, true).unwrap_err(),
        first_bad
    );
    assert_eq!(
        batch::rmsd::<f64, 3>(src, tgt, None, false).unwrap_err(),
        first_bad
    );
}

/// Coordinates are checked through the centroid sums: an infinity of weight 0 still makes
/// them NaN, and huge finite coordinates whose sums overflow are not mistaken for bad input.
#[test]
fn coordinate_check_through_the_sums() {
    let good = [0.0, 0.0, 1.0, 1.0, 2.0, 0.5];
    let mut bad = good;
    bad[4] = f64::NEG_INFINITY;
    let w = [1.0, 1.0, 0.0];
    let weighted = |c| Points {
        coords: c,
        weights: Some(&w),
    };
    let opts = AlignOptions::default();
    assert_eq!(
        align::<f64, 2>(weighted(&bad), &good, opts),
        Err(Error::NonFinite {
            argument: "source".into(),
            item: 0,
            point: 2
        })
    );
    let huge = good.map(|x| x * (f64::MAX / 2.0));
    assert!(align::<f64, 2>(pts(&huge), &huge, opts).is_ok());
    let frames = PointBatch {
        data: &huge,
        items: 1,
    };
    assert!(batch::align::<f64, 2>(frames, frames, None, opts).is_ok());
}

/// The batch decomposes the `H` of eight pairs as the lanes of one SVD; every pair must get
/// exactly what `align` gives it alone, on every instruction-set level, including degenerate
/// pairs (identical, collinear, single point, reflected) mixed among ordinary ones.
#[test]
fn batch_equals_single_pair_bit_for_bit() {
    use shapematch::simd::{force_simd_level, SimdLevel};
    const N: usize = 13;
    let count = 8 * 4 + 5;
    let mut src = Vec::new();
    let mut tgt = Vec::new();
    let mut wts = Vec::new();
    for i in 0..count {
        let s = cloud::<3>(N, 100 + i as u64);
        let r = rotation::<3>([0.1 * i as f64, -0.7, 0.4]);
        let mut t = transform(&s, &r, 1.0 + 0.01 * i as f64, [i as f64, -2.0, 0.5]);
        let s = match i % 9 {
            // Identical inputs.
            3 => t.clone(),
            // All points on a line.
            5 => (0..N * 3)
                .map(|k| (k / 3) as f64 * [1.0, 2.0, -1.0][k % 3])
                .collect(),
            // All points equal.
            7 => vec![1.5; N * 3],
            _ => s,
        };
        if i % 9 == 8 {
            // A mirror image: the best proper rotation leaves a residual.
            for p in t.chunks_mut(3) {
                p[2] = -p[2];
            }
        }
        // Far out of the safe range of the sums (recomputed scaled), or collinear and
        // antiparallel (the rank-1 half-turn rotation).
        let s = match i % 9 {
            1 | 2 => {
                let f = if i % 9 == 1 { 1e-200 } else { 1e200 };
                t.iter_mut().for_each(|x| *x *= f);
                s.iter().map(|x| x * f).collect()
            }
            4 => {
                t = s
                    .iter()
                    .enumerate()
                    .map(|(k, x)| -x + 1e-9 * (k % 3) as f64)
                    .collect();
                s.iter()
                    .enumerate()
                    .map(|(k, _)| (k / 3) as f64 * [1.0, 0.0, 0.0][k % 3])
                    .collect()
            }
            _ => s,
        };
        wts.extend((0..N).map(|k| ((i + k) % 4) as f64 + 0.5));
        src.extend(s);
        tgt.extend(t);
    }
    for level in [SimdLevel::Baseline, SimdLevel::Avx2, SimdLevel::Avx512] {
        force_simd_level(Some(level));
        for weighted in [false, true] {
            for opts in [
                AlignOptions::default(),
                AlignOptions {
                    scale: true,
                    reflection: true,
                },
            ] {
                let b = |data| PointBatch { data, items: count };
                let w = weighted.then(|| b(&wts));
                let fits = batch::align::<f64, 3>(b(&src), b(&tgt), w, opts).unwrap();
                for (i, fit) in fits.iter().enumerate() {
                    let one = align::<f64, 3>(
                        Points {
                            coords: &src[i * N * 3..][..N * 3],
                            weights: weighted.then(|| &wts[i * N..][..N]),
                        },
                        &tgt[i * N * 3..][..N * 3],
                        opts,
                    )
                    .unwrap();
                    assert_eq!(*fit, one, "pair {i}, {level:?}, weighted {weighted}");
                }
            }
        }
    }
    force_simd_level(None);
}

/// At the AVX2 level and above the point sums load full 3-D blocks with register shuffles
/// (f32 widened on the way); at the baseline value by value. Every level must give the same
/// fits, bit for bit — rigid, similarity and affine, with and without weights, in f32 and
/// f64, 2-D and 3-D, for point counts with and without a partial last block of four.
#[test]
fn levels_agree_bit_for_bit() {
    use shapematch::simd::{force_simd_level, SimdLevel};
    use shapematch::{Decompose, Real};

    fn fits<T: Real, const D: usize>() -> Vec<String>
    where
        Mat<f64, D>: Decompose<f64, D>,
    {
        let mut out = Vec::new();
        for n in [1, 3, 4, 5, 8, 13, 64, 101] {
            let s64 = cloud::<D>(n, 7 + n as u64);
            let r = rotation::<D>([0.3, -0.2, 0.9]);
            let mut t64 = transform(&s64, &r, 1.3, core::array::from_fn(|k| k as f64 - 40.0));
            for (k, x) in t64.iter_mut().enumerate() {
                *x += 1e-3 * ((k * 7919) % 13) as f64;
            }
            let cast = |v: &[f64]| v.iter().map(|&x| T::splat(x)).collect::<Vec<T>>();
            let (s, t) = (cast(&s64), cast(&t64));
            let w: Vec<T> = (0..n).map(|k| T::splat((k % 5) as f64 + 0.25)).collect();
            for weights in [None, Some(&w[..])] {
                let p = Points {
                    coords: &s,
                    weights,
                };
                for opts in [AlignOptions::default(), SIM] {
                    out.push(format!("{:?}", align::<T, D>(p, &t, opts).unwrap()));
                }
                out.push(format!("{:?}", align_affine::<T, D>(p, &t).unwrap()));
            }
        }
        out
    }

    let all = |level| {
        force_simd_level(Some(level));
        (
            fits::<f64, 3>(),
            fits::<f32, 3>(),
            fits::<f64, 2>(),
            fits::<f32, 2>(),
        )
    };
    let base = all(SimdLevel::Baseline);
    for level in [SimdLevel::Avx2, SimdLevel::Avx512] {
        assert!(all(level) == base, "{level:?} differs from the baseline");
    }
    force_simd_level(None);
}
