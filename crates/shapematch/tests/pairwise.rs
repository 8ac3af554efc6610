//! The all-vs-all RMSD kernel (`shapematch::pairwise`): λ against closed forms, every lane
//! against the scalar reference on every level, every layout and band against the others,
//! and each value against the two-pass alignment.

use shapematch::align::qcp::lambda_max;
use shapematch::lane::{Wide, WideLane};
use shapematch::pairwise::{condensed_start, pair_fallbacks, pair_reference, rmsd_matrix, Layout};
use shapematch::simd::{force_simd_level, SimdLevel};
use shapematch::{align, AlignOptions, DMat3, Decompose, Mat, Points};
use std::sync::Mutex;

/// Tests that switch the level or count fallbacks take turns (both are process-wide).
static LEVEL: Mutex<()> = Mutex::new(());

fn rng(seed: u64) -> impl FnMut() -> f64 {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

/// A random rotation: the polar factor of a random matrix.
fn rotation(next: &mut impl FnMut() -> f64) -> DMat3 {
    let m = DMat3::from_rows(core::array::from_fn(|_| core::array::from_fn(|_| next())));
    m.polar().rotation
}

#[test]
fn lambda_is_the_signed_sum_of_singular_values() {
    // H = U diag(σ) Vᵀ with rotations U, V: max tr(R H) = σ₁ + σ₂ + σ₃ (σ₃ < 0 for det H < 0).
    let mut next = rng(1);
    for sigma in [
        [3.0, 2.0, 1.0],
        [5.0, 4.999, 0.001],
        [1.0, 1.0, 1.0],
        [2.0, 1.0, -0.5],
        [1e-3, 1e-4, 1e-5],
        [7.0, 3.0, 0.0],
    ] {
        for _ in 0..20 {
            let (u, v) = (rotation(&mut next), rotation(&mut next));
            let h = u * Mat::from_diagonal(shapematch::Vector(sigma)) * v.transpose();
            let want: f64 = sigma.iter().sum();
            let upper = sigma.iter().map(|s| s.abs()).sum::<f64>() * 1.5;
            let (got, err) = lambda_max::<f64, 3>(&h, upper);
            assert!(
                (got - want).abs() <= 1e-13 * upper,
                "{sigma:?}: {got} vs {want}"
            );
            assert!(err.is_finite() && (got - want).abs() <= err + 1e-14 * upper);
        }
    }
}

#[test]
fn a_double_root_is_not_bounded() {
    // Collinear sets: H of rank 1, λ a double root of the polynomial: no finite bound.
    let mut next = rng(2);
    let (u, v) = (rotation(&mut next), rotation(&mut next));
    let h = u * Mat::from_diagonal(shapematch::Vector([4.0, 0.0, 0.0])) * v.transpose();
    let (got, err) = lambda_max::<f64, 3>(&h, 4.0);
    assert!((got - 4.0).abs() < 1e-6);
    assert!(err.is_infinite() || err > 1e-10);
}

#[test]
fn lanes_reproduce_the_scalar_lambda() {
    let mut next = rng(3);
    let hs: Vec<DMat3> = (0..64)
        .map(|k| {
            let mut h =
                DMat3::from_rows(core::array::from_fn(|_| core::array::from_fn(|_| next())));
            if k % 7 == 0 {
                h = h * 1e-30;
            }
            h
        })
        .collect();
    for group in hs.chunks(4) {
        let hl: Mat<Wide<f64, 4>, 3> = Mat(core::array::from_fn(|a| {
            core::array::from_fn(|b| Wide::from_fn(|l| group[l].0[a][b]))
        }));
        let upper = Wide::from_fn(|l| 3.0 * group[l].frobenius_norm());
        let (lambda, err) = lambda_max::<Wide<f64, 4>, 3>(&hl, upper);
        for (l, h) in group.iter().enumerate() {
            let (want, want_err) = lambda_max::<f64, 3>(h, upper.lane(l));
            assert_eq!(lambda.lane(l).to_bits(), want.to_bits());
            assert_eq!(err.lane(l).to_bits(), want_err.to_bits());
        }
    }
}

/// `count` noisy, turned and moved copies of one shape of `n` points, in float32.
fn frames(count: usize, n: usize, d: usize, seed: u64, offset: f64, noise: f64) -> Vec<f32> {
    let mut next = rng(seed);
    let base: Vec<f64> = (0..n * d).map(|_| 3.0 * next()).collect();
    let mut out = Vec::with_capacity(count * n * d);
    for _ in 0..count {
        let r = rotation(&mut next);
        let shift: Vec<f64> = (0..d).map(|_| offset + next()).collect();
        for k in 0..n {
            let p: Vec<f64> = (0..d).map(|a| base[k * d + a] + noise * next()).collect();
            for a in 0..d {
                let v = if d == 3 {
                    (0..3).map(|c| r.0[a][c] * p[c]).sum::<f64>()
                } else {
                    p[a]
                };
                out.push((v + shift[a]) as f32);
            }
        }
    }
    out
}

fn square<const D: usize>(a: &[f32], n: usize, w: Option<&[f32]>) -> Vec<f32>
where
    Mat<f64, D>: shapematch::Decompose<f64, D>,
{
    let count = a.len() / (n * D);
    let mut m = vec![f32::NAN; count * count];
    rmsd_matrix::<D>(a, None, n, w, Layout::Square, &mut m, |_| true).unwrap();
    m
}

fn check_lanes_against_reference<const D: usize>(level: SimdLevel)
where
    Mat<f64, D>: shapematch::Decompose<f64, D>,
{
    force_simd_level(Some(level));
    let (count, n) = (41, 150);
    let mut a = frames(count, n, D, 4 + D as u64, 300.0, 0.2);
    // Identical frames, and a frame nearly identical to another (a near-perfect fit).
    let f = n * D;
    a.copy_within(3 * f..4 * f, 17 * f);
    a.copy_within(5 * f..6 * f, 29 * f);
    a[29 * f] += 1e-4;
    let mut next = rng(9);
    let w: Vec<f32> = (0..n).map(|_| (1.5 + next()) as f32).collect();
    for weights in [None, Some(&w[..])] {
        let m = square::<D>(&a, n, weights);
        for i in 0..count {
            assert_eq!(m[i * count + i], 0.0);
            for j in i + 1..count {
                let (x, y) = (&a[i * f..][..f], &a[j * f..][..f]);
                let want = pair_reference::<D>(x, y, weights);
                assert_eq!(m[i * count + j].to_bits(), want.to_bits(), "{i} {j}");
                assert_eq!(m[j * count + i].to_bits(), want.to_bits());
            }
        }
        assert_eq!(m[3 * count + 17], 0.0);
    }
    force_simd_level(None);
}

#[test]
fn every_lane_is_the_scalar_reference_on_every_level() {
    let _turn = LEVEL.lock().unwrap_or_else(|e| e.into_inner());
    for level in [SimdLevel::Baseline, SimdLevel::Avx2] {
        check_lanes_against_reference::<3>(level);
        check_lanes_against_reference::<2>(level);
    }
}

#[test]
fn within_the_bound_of_the_two_pass_alignment() {
    let _turn = LEVEL.lock().unwrap_or_else(|e| e.into_inner());
    // The guarantee of `rmsd` for float32 (100 ε₃₂ ρ), against the two-pass alignment.
    for (offset, noise) in [(0.0, 1.0), (900.0, 0.3), (900.0, 1e-3), (-500.0, 3.0)] {
        let (count, n) = (12, 214);
        let a = frames(count, n, 3, 11, offset, noise);
        let m = square::<3>(&a, n, None);
        let f = n * 3;
        for i in 0..count {
            for j in i + 1..count {
                let (x, y) = (&a[i * f..][..f], &a[j * f..][..f]);
                let p = |c| Points {
                    coords: c,
                    weights: None,
                };
                let fit = align::<f32, 3>(p(y), x, AlignOptions::default()).unwrap();
                let rms = |c: &[f32]| {
                    let mean: Vec<f64> = (0..3)
                        .map(|k| {
                            c.iter()
                                .skip(k)
                                .step_by(3)
                                .map(|&v| f64::from(v))
                                .sum::<f64>()
                                / n as f64
                        })
                        .collect();
                    (c.iter()
                        .enumerate()
                        .map(|(v, &x)| (f64::from(x) - mean[v % 3]).powi(2))
                        .sum::<f64>()
                        / n as f64)
                        .sqrt()
                };
                let rho = rms(x).max(rms(y));
                let err = (f64::from(m[i * count + j]) - f64::from(fit.rmsd)).abs();
                assert!(
                    err <= 100.0 * f64::from(f32::EPSILON) * rho,
                    "{offset} {noise}: {err}"
                );
            }
        }
    }
}

#[test]
fn layouts_agree_bit_for_bit_and_progress_counts_every_pair() {
    let _turn = LEVEL.lock().unwrap_or_else(|e| e.into_inner());
    // More frames than one band (256 rows): several bands, tiles cut at odd places.
    let (count, n) = (300, 7);
    let a = frames(count, n, 3, 21, 50.0, 0.5);
    let m = square::<3>(&a, n, None);
    let mut c = vec![f32::NAN; count * (count - 1) / 2];
    let mut steps = Vec::new();
    let progress = |p| {
        steps.push(p);
        true
    };
    rmsd_matrix::<3>(&a, None, n, None, Layout::Condensed, &mut c, progress).unwrap();
    assert_eq!(steps.iter().sum::<usize>(), c.len());
    assert_eq!(steps.len(), 2);
    for i in 0..count {
        assert_eq!(m[i * count + i], 0.0);
        for j in i + 1..count {
            let v = m[i * count + j];
            assert_eq!(v.to_bits(), m[j * count + i].to_bits());
            assert_eq!(
                c[condensed_start(i, count) + j - i - 1].to_bits(),
                v.to_bits()
            );
        }
    }
    // A block of two sets: the same pairs, the same bits.
    let f = n * 3;
    let (rows, cols) = (&a[..100 * f], &a[100 * f..]);
    let mut block = vec![f32::NAN; 100 * 200];
    rmsd_matrix::<3>(rows, Some(cols), n, None, Layout::Block, &mut block, |_| {
        true
    })
    .unwrap();
    for i in 0..100 {
        for j in 0..200 {
            assert_eq!(
                block[i * 200 + j].to_bits(),
                m[i * count + 100 + j].to_bits()
            );
        }
    }
    // A callback that says stop stops after the first band.
    let mut calls = 0;
    let stop = |_| {
        calls += 1;
        false
    };
    let e = rmsd_matrix::<3>(&a, None, n, None, Layout::Condensed, &mut c, stop).unwrap_err();
    assert_eq!((e, calls), (shapematch::Error::Interrupted, 1));
}

#[test]
fn errors_name_the_problem() {
    let _turn = LEVEL.lock().unwrap_or_else(|e| e.into_inner());
    let (count, n) = (6, 5);
    let mut a = frames(count, n, 3, 31, 0.0, 0.5);
    let mut out = vec![0.0f32; count * count];
    a[4 * n * 3 + 7] = f32::NAN;
    let e = rmsd_matrix::<3>(&a, None, n, None, Layout::Square, &mut out, |_| true).unwrap_err();
    assert_eq!(
        e,
        shapematch::Error::NonFinite {
            argument: "a".into(),
            item: 4,
            point: 2
        }
    );
    a[4 * n * 3 + 7] = 0.0;
    let mut short = vec![0.0f32; 3];
    assert!(matches!(
        rmsd_matrix::<3>(&a, None, n, None, Layout::Square, &mut short, |_| true),
        Err(shapematch::Error::BufferLength { .. })
    ));
    let w = vec![0.0f32; n];
    assert!(matches!(
        rmsd_matrix::<3>(&a, Some(&a), n, None, Layout::Square, &mut out, |_| true),
        Err(shapematch::Error::InvalidParameter { .. })
    ));
    assert!(matches!(
        rmsd_matrix::<3>(&a, None, n, Some(&w), Layout::Square, &mut out, |_| true),
        Err(shapematch::Error::ZeroWeights { .. })
    ));
}

#[test]
fn collinear_frames_take_the_two_pass_way() {
    // Points on a line: H has rank 1 and λ is a double root, where the one-pass value has
    // no bound; those pairs are aligned the two-pass way, and agree with it.
    let _turn = LEVEL.lock().unwrap_or_else(|e| e.into_inner());
    let (count, n) = (5, 30);
    let mut next = rng(41);
    let mut a = Vec::new();
    for _ in 0..count {
        let dir: [f64; 3] = core::array::from_fn(|_| next());
        for k in 0..n {
            let t = k as f64 - 14.5;
            a.extend(dir.iter().map(|&d| (100.0 + t * d) as f32));
        }
    }
    let before = pair_fallbacks();
    let m = square::<3>(&a, n, None);
    assert!(pair_fallbacks() - before >= count * (count - 1) / 2);
    let f = n * 3;
    for i in 0..count {
        for j in i + 1..count {
            let p = Points {
                coords: &a[j * f..][..f],
                weights: None,
            };
            let fit = align::<f32, 3>(p, &a[i * f..][..f], AlignOptions::default()).unwrap();
            assert_eq!(m[i * count + j], fit.rmsd);
        }
    }
}

#[test]
fn ordinary_frames_take_the_one_pass_way() {
    let _turn = LEVEL.lock().unwrap_or_else(|e| e.into_inner());
    let (count, n) = (40, 214);
    let a = frames(count, n, 3, 51, 400.0, 0.5);
    let before = pair_fallbacks();
    square::<3>(&a, n, None);
    assert_eq!(pair_fallbacks(), before);
}
