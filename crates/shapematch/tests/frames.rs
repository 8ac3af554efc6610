//! Float32 frames against one reference (the one-pass sums of `align::frames`): each frame
//! agrees with the two-pass alignment of its float64 copy within the documented bounds, the
//! levels agree bit for bit, and the frames the one-pass sums cannot promise (identical,
//! near-perfect far from the origin, degenerate) are right too.

mod common;

use common::rotation;
use shapematch::align::batch::{self, PointBatch};
use shapematch::align::qcp;
use shapematch::lane::{Lane, Wide, WideLane};
use shapematch::simd::{force_simd_level, SimdLevel};
use shapematch::{AlignOptions, Alignment, Mat, Vector};
use std::sync::Mutex;

/// Tests that switch the level, count fallbacks or make them take turns (both are
/// process-wide).
static LEVEL: Mutex<()> = Mutex::new(());

fn lcg(seed: &mut u64) -> f64 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

const N: usize = 37;

/// A reference 10 units across at `offset` from the origin, and frames of it: turned and
/// moved with noise of `noise`, plus the frames the one-pass sums must hand on (the reference
/// itself, all points equal, all on a line, a mirror image, one 1e-6 of a unit from it).
fn frames(offset: f64, noise: f64, count: usize) -> (Vec<f32>, Vec<f32>) {
    let mut seed = 7;
    let reference: Vec<f32> = (0..N * 3)
        .map(|_| (offset + 5.0 * lcg(&mut seed)) as f32)
        .collect();
    let mut out = Vec::new();
    for i in 0..count {
        let r: Mat<f64, 3> = rotation([0.3 * i as f64, -0.5, 0.2 + 0.1 * i as f64]);
        let frame: Vec<f32> = match i % 7 {
            1 => reference.clone(),
            2 => vec![offset as f32; N * 3],
            3 => (0..N * 3)
                .map(|k| (offset + (k / 3) as f64 * [1.0, 2.0, -1.0][k % 3]) as f32)
                .collect(),
            4 => reference
                .iter()
                .enumerate()
                .map(|(k, &x)| if k % 3 == 2 { -x } else { x })
                .collect(),
            5 => reference
                .iter()
                .map(|&x| (x as f64 + 1e-6 * lcg(&mut seed)) as f32)
                .collect(),
            _ => reference
                .chunks(3)
                .flat_map(|p| {
                    let c = Vector([p[0] as f64, p[1] as f64, p[2] as f64]) - Vector([offset; 3]);
                    let m = r * c;
                    (0..3)
                        .map(|a| (m[a] + offset + 2.0 + noise * lcg(&mut seed)) as f32)
                        .collect::<Vec<_>>()
                })
                .collect(),
        };
        out.extend(frame);
    }
    (reference, out)
}

fn widen(x: &[f32]) -> Vec<f64> {
    x.iter().map(|&v| v as f64).collect()
}

fn run(
    frames: &[f32],
    reference: &[f32],
    w: Option<&[f32]>,
    opts: AlignOptions,
    frame_is_source: bool,
) -> Vec<Alignment<f32, 3>> {
    let count = frames.len() / (N * 3);
    let f = PointBatch {
        data: frames,
        items: count,
    };
    let r = PointBatch {
        data: reference,
        items: 1,
    };
    let w = w.map(|data| PointBatch { data, items: 1 });
    let (s, t) = if frame_is_source { (f, r) } else { (r, f) };
    batch::align::<f32, 3>(s, t, w, opts).unwrap()
}

// One test, so that the count of fallbacks it reads is its own.
#[test]
fn frames_one_pass_and_fallbacks() {
    let _turn = LEVEL.lock().unwrap();
    agree_with_the_two_pass_alignment_and_across_levels();
    near_perfect_fits_fall_back_far_from_the_origin_only();
    the_rmsd_alone_lane_by_lane_and_within_the_bound();
}

/// The RMSD alone (`batch::rmsd`, QCP's λ instead of the SVD): every lane equals the scalar
/// reference `batch::frame_rmsd_reference` bit for bit on every level, each value is within
/// the documented bound of the float64 two-pass alignment, identical frames give exactly 0, and
/// the near-perfect fits far from the origin fall back.
fn the_rmsd_alone_lane_by_lane_and_within_the_bound() {
    let eps = f32::EPSILON as f64;
    let count = 8 * 3 + 5;
    let mut seed = 5;
    let weights: Vec<f32> = (0..N).map(|_| (1.5 + lcg(&mut seed)) as f32).collect();
    for offset in [0.0, 1000.0, 3e5] {
        let (reference, fr) = frames(offset, 0.5, count);
        for w in [None, Some(&weights[..])] {
            for frame_is_source in [true, false] {
                let f = PointBatch {
                    data: &fr[..],
                    items: count,
                };
                let r = PointBatch {
                    data: &reference[..],
                    items: 1,
                };
                let (s, t) = if frame_is_source { (f, r) } else { (r, f) };
                let wb = w.map(|data| PointBatch { data, items: 1 });
                let mut by_level = Vec::new();
                for level in [SimdLevel::Baseline, SimdLevel::Avx2, SimdLevel::Avx512] {
                    force_simd_level(Some(level));
                    by_level.push(batch::rmsd::<f32, 3>(s, t, wb, true).unwrap());
                }
                force_simd_level(None);
                assert!(by_level.windows(2).all(|p| p[0] == p[1]), "levels differ");
                let wide = w.map(widen);
                for (i, &got) in by_level[0].iter().enumerate() {
                    let x = &fr[i * N * 3..][..N * 3];
                    let label = format!("offset {offset} frame {i} w {}", w.is_some());
                    let one =
                        batch::frame_rmsd_reference::<f32, 3>(x, &reference, w, frame_is_source);
                    assert_eq!(got.to_bits(), one.unwrap().to_bits(), "{label}: lane");
                    let (frame, r) = (widen(x), widen(&reference));
                    let p = |coords| shapematch::Points {
                        coords,
                        weights: wide.as_deref(),
                    };
                    let want = shapematch::align::<f64, 3>(p(&frame), &r, AlignOptions::default());
                    let err = (got as f64 - want.unwrap().rmsd).abs();
                    assert!(err <= 100.0 * eps * 10.0, "{label}: rmsd error {err}");
                    if i % 7 == 1 {
                        assert_eq!(got, 0.0, "{label}: identical inputs");
                    }
                }
            }
        }
    }
    for (offset, expect) in [(0.0, 0), (1000.0, 9)] {
        let mut seed = 11;
        let reference: Vec<f32> = (0..N * 3)
            .map(|_| (offset + 5.0 * lcg(&mut seed)) as f32)
            .collect();
        let fr: Vec<f32> = (0..9 * N * 3)
            .map(|k| (reference[k % (N * 3)] as f64 + 1e-3 * lcg(&mut seed)) as f32)
            .collect();
        let batch_of = |data, items| PointBatch { data, items };
        let before = batch::frame_fallbacks();
        let got =
            batch::rmsd::<f32, 3>(batch_of(&fr, 9), batch_of(&reference, 1), None, true).unwrap();
        assert_eq!(batch::frame_fallbacks() - before, expect, "offset {offset}");
        for (i, &g) in got.iter().enumerate() {
            let p = |coords| shapematch::Points {
                coords,
                weights: None,
            };
            let frame = widen(&fr[i * N * 3..][..N * 3]);
            let want =
                shapematch::align::<f64, 3>(p(&frame), &widen(&reference), AlignOptions::default());
            let err = (g as f64 - want.unwrap().rmsd).abs();
            assert!(
                err <= 100.0 * f32::EPSILON as f64 * 5.0,
                "offset {offset}: {err}"
            );
        }
    }
}

fn agree_with_the_two_pass_alignment_and_across_levels() {
    let eps = f32::EPSILON as f64;
    let count = 8 * 3 + 5;
    let mut seed = 3;
    let weights: Vec<f32> = (0..N).map(|_| (1.5 + lcg(&mut seed)) as f32).collect();
    for offset in [0.0, 1000.0, 3e5] {
        let (reference, fr) = frames(offset, 0.5, count);
        for w in [None, Some(&weights[..])] {
            for opts in [
                AlignOptions::default(),
                AlignOptions {
                    scale: true,
                    reflection: true,
                },
            ] {
                for frame_is_source in [true, false] {
                    let mut by_level = Vec::new();
                    for level in [SimdLevel::Baseline, SimdLevel::Avx2, SimdLevel::Avx512] {
                        force_simd_level(Some(level));
                        by_level.push(run(&fr, &reference, w, opts, frame_is_source));
                    }
                    force_simd_level(None);
                    assert!(by_level.windows(2).all(|p| p[0] == p[1]), "levels differ");
                    let wide = w.map(widen);
                    for (i, got) in by_level[0].iter().enumerate() {
                        let x = &fr[i * N * 3..][..N * 3];
                        let one = batch::frame_align_reference::<f32, 3>(
                            x,
                            &reference,
                            w,
                            opts,
                            frame_is_source,
                        );
                        assert_eq!(*got, one.unwrap(), "frame {i}: lane against the scalar");
                        let frame = widen(x);
                        let r = widen(&reference);
                        let (s, t) = if frame_is_source {
                            (&frame, &r)
                        } else {
                            (&r, &frame)
                        };
                        let p = |coords| shapematch::Points {
                            coords,
                            weights: wide.as_deref(),
                        };
                        let want = shapematch::align::<f64, 3>(p(s), t, opts).unwrap();
                        // ρ, the RMS size of the centred sets, bounds the RMSD's error.
                        let rho = 5.0 * (c_or_one(&want) + 1.0);
                        let label = format!("offset {offset} frame {i} {opts:?} w {}", w.is_some());
                        let err = (got.rmsd as f64 - want.rmsd).abs();
                        assert!(err <= 100.0 * eps * rho, "{label}: rmsd error {err}");
                        if i % 7 == 1 {
                            assert_eq!(got.rmsd, 0.0, "{label}: identical inputs");
                        }
                        if want.rank == 3 && i % 7 != 4 {
                            for a in 0..3 {
                                for b in 0..3 {
                                    let e =
                                        (got.rotation.0[a][b] as f64 - want.rotation.0[a][b]).abs();
                                    assert!(e <= 1e-4, "{label}: R error {e}");
                                }
                            }
                            let c = (got.scale as f64 - want.scale).abs() / want.scale;
                            assert!(c <= 1e-4, "{label}: scale error {c}");
                        }
                    }
                }
            }
        }
    }
}

fn c_or_one(a: &Alignment<f64, 3>) -> f64 {
    a.scale.max(1.0)
}

/// Frames 1e-3 from the reference: near the origin the one-pass sums are accurate enough,
/// at 1000 units from it they are not (their rounding, 2(n + 16)ε₆₄ of ‖x‖², is then above
/// the float32 bound on the RMSD), and those frames must take the two-pass way.
fn near_perfect_fits_fall_back_far_from_the_origin_only() {
    for (offset, expect) in [(0.0, 0), (1000.0, 9)] {
        let mut seed = 11;
        let reference: Vec<f32> = (0..N * 3)
            .map(|_| (offset + 5.0 * lcg(&mut seed)) as f32)
            .collect();
        let fr: Vec<f32> = (0..9)
            .flat_map(|_| {
                let noisy: Vec<f32> = reference
                    .iter()
                    .map(|&x| (x as f64 + 1e-3 * lcg(&mut seed)) as f32)
                    .collect();
                noisy
            })
            .collect();
        let before = batch::frame_fallbacks();
        let got = run(&fr, &reference, None, AlignOptions::default(), true);
        assert_eq!(batch::frame_fallbacks() - before, expect, "offset {offset}");
        for (i, g) in got.iter().enumerate() {
            let frame = widen(&fr[i * N * 3..][..N * 3]);
            let p = |coords| shapematch::Points {
                coords,
                weights: None,
            };
            let want =
                shapematch::align::<f64, 3>(p(&frame), &widen(&reference), AlignOptions::default())
                    .unwrap();
            let err = (g.rmsd as f64 - want.rmsd).abs();
            assert!(
                err <= 100.0 * f32::EPSILON as f64 * 5.0,
                "offset {offset}: rmsd error {err}"
            );
        }
    }
}

/// `batch::transform` moves every point by its item's `M x + t` (or the one shared), in place
/// or from a source, as the same arithmetic in f64 point by point does, and refuses buffers
/// that do not match.
#[test]
fn transform_moves_every_point_by_its_item() {
    let (items, n) = (9, 37);
    let mut seed = 5;
    let src: Vec<f32> = (0..items * n * 3)
        .map(|_| (100.0 * lcg(&mut seed)) as f32)
        .collect();
    let linear: Vec<f32> = (0..items * 9).map(|_| lcg(&mut seed) as f32).collect();
    let translation: Vec<f32> = (0..items * 3).map(|_| lcg(&mut seed) as f32).collect();
    let expect = |shared: bool| -> Vec<f32> {
        let mut out = vec![0.0; src.len()];
        for i in 0..items {
            let k = if shared { 0 } else { i };
            for p in 0..n {
                for a in 0..3 {
                    let mut y = translation[k * 3 + a] as f64;
                    for c in 0..3 {
                        y += linear[(k * 3 + a) * 3 + c] as f64 * src[(i * n + p) * 3 + c] as f64;
                    }
                    out[(i * n + p) * 3 + a] = y as f32;
                }
            }
        }
        out
    };
    // Every level (four points to a register at AVX2, point by point at the baseline) gives
    // the order of the sum point by point, to the bit.
    let _turn = LEVEL.lock().unwrap();
    for level in [SimdLevel::Baseline, SimdLevel::Avx2, SimdLevel::Avx512] {
        force_simd_level(Some(level));
        let mut dst = vec![0.0f32; src.len()];
        batch::transform::<f32, 3>(Some(&src), &mut dst, n, &linear, &translation).unwrap();
        assert_eq!(dst, expect(false), "{level:?}");
        let mut moved = src.clone();
        batch::transform::<f32, 3>(None, &mut moved, n, &linear[..9], &translation[..3]).unwrap();
        assert_eq!(moved, expect(true), "{level:?}");
        let wide: Vec<f64> = src.iter().map(|&x| x as f64).collect();
        let mut dst = vec![0.0f64; src.len()];
        let (l64, t64) = (widen(&linear), widen(&translation));
        batch::transform::<f64, 3>(Some(&wide), &mut dst, n, &l64, &t64).unwrap();
        let want: Vec<f64> = (0..src.len())
            .map(|k| {
                let (i, p, a) = (k / (n * 3), k / 3 % n, k % 3);
                let mut y = t64[i * 3 + a];
                for c in 0..3 {
                    y += l64[(i * 3 + a) * 3 + c] * wide[(i * n + p) * 3 + c];
                }
                y
            })
            .collect();
        assert_eq!(dst, want, "{level:?} float64");
        // 2D points: the same order of the sum, the first 2×2 of each linear part.
        let flat: Vec<f32> = src[..items * n * 2].to_vec();
        let lin2: Vec<f32> = (0..items)
            .flat_map(|i| [0, 1, 3, 4].map(|k| linear[i * 9 + k]))
            .collect();
        let t2: Vec<f32> = (0..items)
            .flat_map(|i| [0, 1].map(|a| translation[i * 3 + a]))
            .collect();
        let mut dst = vec![0.0f32; flat.len()];
        batch::transform::<f32, 2>(Some(&flat), &mut dst, n, &lin2, &t2).unwrap();
        let want: Vec<f32> = (0..flat.len())
            .map(|k| {
                let (i, p, a) = (k / (n * 2), k / 2 % n, k % 2);
                let mut y = t2[i * 2 + a] as f64;
                for c in 0..2 {
                    y += lin2[(i * 2 + a) * 2 + c] as f64 * flat[(i * n + p) * 2 + c] as f64;
                }
                y as f32
            })
            .collect();
        assert_eq!(dst, want, "{level:?} 2D");
    }
    force_simd_level(None);
    let mut moved = src.clone();
    let err = batch::transform::<f32, 3>(None, &mut moved, n, &linear[..18], &translation);
    assert!(matches!(err, Err(shapematch::Error::BufferLength { .. })));
}

/// The exact rotation of `H = Q₁ diag(s) Q₂ᵀ` (closed form: `Q₂ Q₁ᵀ`, proper, with
/// the sign of det H on the smallest value) against [`qcp::rotation_max`]: within the bound
/// it states wherever that is finite, at most 1e-9 wherever R is well determined (κ ≤ 10;
/// the frames path takes it below 8ε of float32), and every lane of a group equal to the scalar result bit for bit.
fn rotation_max_case<const D: usize>(s: [f64; D], a1: [f64; 3], a2: [f64; 3]) -> (f64, f64) {
    let h = common::with_singular_values::<D>(s, a1, a2);
    let exact = common::rotation::<D>(a2) * common::rotation::<D>(a1).transpose();
    let frob2: f64 = s.iter().map(|x| x * x).sum();
    let upper = frob2.sqrt() * D as f64;
    let (lambda, err) = qcp::lambda_max::<f64, D>(&h, upper);
    let (r, bound) = qcp::rotation_max::<f64, D>(&h, lambda, err);
    let got = (0..D)
        .flat_map(|i| (0..D).map(move |j| (i, j)))
        .map(|(i, j)| (r.0[i][j] - exact.0[i][j]).abs())
        .fold(0.0, f64::max);
    (got, bound)
}

#[test]
fn rotation_max_within_its_bound_and_lane_by_lane() {
    let angles = [
        [0.3, -1.1, 2.0],
        [1.0, 0.5, -0.7],
        [2.9, 0.01, 1.3],
        [0.0; 3],
    ];
    let e = f64::EPSILON;
    // (singular values, κ = σ₁ / (σ₂ + σ₃))
    let spectra3: [([f64; 3], f64); 9] = [
        ([3.0, 2.0, 1.0], 1.0),
        ([1.0, 1.0, 1.0], 0.5),
        ([5.0, 4.0, -0.5], 5.0 / 3.5),
        ([2.0, 1.0, 0.0], 2.0),
        ([1.0, 1e-3, 1e-6], 1e3),
        ([1.0, 1.0, -1.0], f64::INFINITY),
        ([1.0, 1e-9, -1e-9 * (1.0 - 1e-3)], 1e12),
        ([1.0, 0.0, 0.0], f64::INFINITY),
        ([1e30, 3e29, 1e29], 2.5),
    ];
    // The rounding of H itself moves the exact R by about εκ: allowed on top of the bound.
    let slack = |kappa: f64| 64.0 * e * kappa.min(1e300);
    for (s, kappa) in spectra3 {
        for (k, a1) in angles.iter().enumerate() {
            let a2 = angles[(k + 1) % angles.len()];
            let (got, bound) = rotation_max_case::<3>(s, *a1, a2);
            let label = format!("s {s:?} angles {k}: error {got:e}, bound {bound:e}");
            assert!(got <= bound + slack(kappa), "{label}");
            if kappa <= 10.0 {
                assert!(
                    bound <= 1e-9,
                    "{label}: too loose for the frames path to take it"
                );
            }
        }
    }
    let spectra2: [([f64; 2], f64); 5] = [
        ([3.0, 1.0], 0.75),
        ([1.0, -0.5], 2.0),
        ([1.0, 0.0], 1.0),
        ([1.0, -1.0], f64::INFINITY),
        ([1e-30, 1e-31], 0.9),
    ];
    for (s, kappa) in spectra2 {
        for a1 in &angles {
            let (got, bound) = rotation_max_case::<2>(s, *a1, [0.4, 0.0, 0.0]);
            let label = format!("s {s:?}: error {got:e}, bound {bound:e}");
            assert!(got <= bound + slack(kappa), "{label}");
            if kappa <= 10.0 {
                assert!(
                    bound <= 1e-9,
                    "{label}: too loose for the frames path to take it"
                );
            }
        }
    }
    // Lanes: a group of eight H, each lane the scalar result to the bit.
    let hs: Vec<Mat<f64, 3>> = spectra3
        .iter()
        .take(8)
        .enumerate()
        .map(|(k, (s, _))| {
            common::with_singular_values::<3>(*s, angles[k % 4], angles[(k + 2) % 4])
        })
        .collect();
    let mut hl = Mat::<Wide<f64, 8>, 3>::zero();
    let mut upper = Wide::<f64, 8>::splat(0.0);
    for (l, h) in hs.iter().enumerate() {
        for i in 0..3 {
            for j in 0..3 {
                hl.0[i][j].set_lane(l, h.0[i][j]);
            }
        }
        upper.set_lane(
            l,
            10.0 * hs[l].0.iter().flatten().map(|x| x.abs()).sum::<f64>(),
        );
    }
    let (lambda, err) = qcp::lambda_max::<Wide<f64, 8>, 3>(&hl, upper);
    let (r, bound) = qcp::rotation_max::<Wide<f64, 8>, 3>(&hl, lambda, err);
    for (l, h) in hs.iter().enumerate() {
        let (lam1, err1) = qcp::lambda_max::<f64, 3>(h, upper.lane(l));
        let (r1, bound1) = qcp::rotation_max::<f64, 3>(h, lam1, err1);
        assert_eq!(bound.lane(l).to_bits(), bound1.to_bits(), "lane {l}: bound");
        for i in 0..3 {
            for j in 0..3 {
                assert_eq!(
                    r.0[i][j].lane(l).to_bits(),
                    r1.0[i][j].to_bits(),
                    "lane {l}"
                );
            }
        }
    }
}

/// Columns for `count` alignments in 3D, owned, and the check that they hold `want`.
struct Columns<T> {
    r: Vec<T>,
    tr: Vec<T>,
    c: Vec<T>,
    e: Vec<T>,
    k: Vec<i64>,
}

impl<T: shapematch::Real> Columns<T> {
    fn new(count: usize) -> Self {
        let zero = T::splat(0.0);
        let v = |len| vec![zero; len];
        Columns {
            r: v(count * 9),
            tr: v(count * 3),
            c: v(count),
            e: v(count),
            k: vec![0; count],
        }
    }

    fn cols(&mut self) -> batch::AlignmentColumns<'_, T> {
        batch::AlignmentColumns {
            rotation: &mut self.r,
            translation: &mut self.tr,
            scale: &mut self.c,
            rmsd: &mut self.e,
            rank: &mut self.k,
        }
    }

    fn hold(&self, want: &[Alignment<T, 3>]) {
        for (i, a) in want.iter().enumerate() {
            assert_eq!(
                &self.r[i * 9..][..9],
                a.rotation.0.as_flattened(),
                "item {i}"
            );
            assert_eq!(&self.tr[i * 3..][..3], &a.translation.0, "item {i}");
            let got = (self.c[i], self.e[i], self.k[i]);
            assert_eq!(got, (a.scale, a.rmsd, i64::from(a.rank)), "item {i}");
        }
    }
}

/// `batch::align_into` writes into its columns exactly what `batch::align` returns, for
/// frames against one reference and for pairs alike, in one job and in many, and refuses a
/// column of the wrong length.
#[test]
fn align_into_writes_what_align_returns() {
    // Its frames take the two-pass way too, which another test counts.
    let _turn = LEVEL.lock().unwrap();
    fn check<T: shapematch::Real>(s: PointBatch<'_, T>, t: PointBatch<'_, T>, count: usize) {
        let want = batch::align::<T, 3>(s, t, None, AlignOptions::default()).unwrap();
        let mut out = Columns::<T>::new(count);
        batch::align_into::<T, 3>(s, t, None, AlignOptions::default(), out.cols()).unwrap();
        out.hold(&want);
        let mut short = vec![T::splat(0.0); count - 1];
        let cols = batch::AlignmentColumns {
            scale: &mut short,
            ..out.cols()
        };
        let err = batch::align_into::<T, 3>(s, t, None, AlignOptions::default(), cols);
        assert!(matches!(err, Err(shapematch::Error::BufferLength { .. })));
    }
    // Enough frames for several parallel jobs (16,384 points each).
    let count = 8 * 60 + 5;
    let (reference, fr) = frames(100.0, 0.5, count);
    fn batch_of<T>(data: &[T], items: usize) -> PointBatch<'_, T> {
        PointBatch { data, items }
    }
    check::<f32>(batch_of(&fr, count), batch_of(&reference, 1), count);
    let (wide, wide_ref) = (widen(&fr), widen(&reference));
    check::<f64>(batch_of(&wide_ref, 1), batch_of(&wide, count), count);
}

/// `batch::superpose_into` writes the fits `batch::align` returns and every point moved by
/// its frame's `c R` (rounded to the input's precision, as `Alignment::apply` takes it) and
/// `t`, in f64 and rounded once: float32 frames fitted and moved group by group (from a
/// source), in place (all fitted first), and float64 (aligned, then moved); a non-finite
/// frame moved in place is an error that leaves every frame as it was.
#[test]
fn superpose_into_moves_each_frame_by_its_fit() {
    // Its frames take the two-pass way too, which another test counts.
    let _turn = LEVEL.lock().unwrap();
    fn moved<T: shapematch::Real>(a: &Alignment<T, 3>, x: &[T]) -> Vec<T> {
        let m = |i: usize, j: usize| (a.rotation.0[i][j] * a.scale).to_f64();
        (x.chunks(3))
            .flat_map(|p| {
                let p: [f64; 3] = core::array::from_fn(|c| p[c].to_f64());
                (0..3).map(move |i| {
                    let y = a.translation.0[i].to_f64() + m(i, 0) * p[0];
                    T::splat(y + m(i, 1) * p[1] + m(i, 2) * p[2])
                })
            })
            .collect()
    }
    fn check<T: shapematch::Real>(fr: &[T], reference: &[T], w: Option<&[T]>, opts: AlignOptions) {
        let count = fr.len() / reference.len();
        let batch_of = |data, items| PointBatch { data, items };
        let weights = w.map(|w| batch_of(w, 1));
        let (s, t) = (batch_of(fr, count), batch_of(reference, 1));
        let want = batch::align::<T, 3>(s, t, weights, opts).unwrap();
        for in_place in [false, true] {
            let mut out = Columns::<T>::new(count);
            let cols = out.cols();
            let mut dst = if in_place {
                fr.to_vec()
            } else {
                vec![T::splat(0.0); fr.len()]
            };
            let src = (!in_place).then_some(fr);
            batch::superpose_into::<T, 3>(src, &mut dst, reference, weights, opts, cols).unwrap();
            out.hold(&want);
            for (i, a) in want.iter().enumerate() {
                let per = reference.len();
                let x = &fr[i * per..][..per];
                assert_eq!(
                    &dst[i * per..][..per],
                    &moved(a, x)[..],
                    "item {i} {in_place}"
                );
            }
        }
    }
    // Enough frames for several parallel jobs (16,384 points each), and a partial group.
    let count = 8 * 60 + 5;
    let (reference, fr) = frames(100.0, 0.5, count);
    let w: Vec<f32> = (0..N).map(|i| 0.5 + (i % 5) as f32).collect();
    let similarity = AlignOptions {
        scale: true,
        reflection: false,
    };
    check::<f32>(&fr, &reference, None, AlignOptions::default());
    check::<f32>(&fr, &reference, Some(&w), similarity);
    check::<f64>(&widen(&fr), &widen(&reference), None, similarity);

    let mut bad = fr.clone();
    *bad.last_mut().unwrap() = f32::NAN;
    let before = bad.clone();
    let mut out = Columns::<f32>::new(count);
    let cols = out.cols();
    let opts = AlignOptions::default();
    let err = batch::superpose_into::<f32, 3>(None, &mut bad, &reference, None, opts, cols);
    assert!(matches!(err, Err(shapematch::Error::NonFinite { item, .. }) if item == count - 1));
    assert!(bad
        .iter()
        .zip(&before)
        .all(|(a, b)| a.to_bits() == b.to_bits()));
}

/// Frames of many thousand points (many runs of blocks, a short last run, three points past
/// the last block), a group and a short one of them: each frame's RMSD is its own pass's,
/// bit for bit, at every level, and within the bound of its float64 two-pass fit.
#[test]
fn long_frames_in_groups_are_each_frames_own_pass() {
    let _turn = LEVEL.lock().unwrap();
    let (n, count) = (2 * 2048 + 3 * 256 + 5 * 4 + 3, 8 + 3);
    let mut seed = 13;
    let reference: Vec<f32> = (0..n * 3)
        .map(|_| (50.0 + 5.0 * lcg(&mut seed)) as f32)
        .collect();
    let weights: Vec<f32> = (0..n).map(|_| (1.5 + lcg(&mut seed)) as f32).collect();
    let mut fr = Vec::new();
    for i in 0..count {
        let r: Mat<f64, 3> = rotation([0.3 * i as f64, -0.5, 0.2]);
        for p in reference.chunks(3) {
            let m = r * Vector([p[0] as f64, p[1] as f64, p[2] as f64]);
            fr.extend((0..3).map(|a| (m[a] + 2.0 + 0.5 * lcg(&mut seed)) as f32));
        }
    }
    let batch_of = |data, items| PointBatch { data, items };
    for w in [None, Some(&weights[..])] {
        let mut by_level = Vec::new();
        for level in [SimdLevel::Baseline, SimdLevel::Avx2, SimdLevel::Avx512] {
            force_simd_level(Some(level));
            let wb = w.map(|data| batch_of(data, 1));
            let e = batch::rmsd::<f32, 3>(batch_of(&fr, count), batch_of(&reference, 1), wb, true);
            by_level.push(e.unwrap());
        }
        force_simd_level(None);
        assert!(by_level.windows(2).all(|p| p[0] == p[1]), "levels differ");
        let wide = w.map(widen);
        for (i, &got) in by_level[0].iter().enumerate() {
            let x = &fr[i * n * 3..][..n * 3];
            let one = batch::frame_rmsd_reference::<f32, 3>(x, &reference, w, true).unwrap();
            assert_eq!(got.to_bits(), one.to_bits(), "frame {i}: its own pass");
            let p = |coords| shapematch::Points {
                coords,
                weights: wide.as_deref(),
            };
            let want = shapematch::align::<f64, 3>(
                p(&widen(x)),
                &widen(&reference),
                AlignOptions::default(),
            );
            let err = (got as f64 - want.unwrap().rmsd).abs();
            assert!(
                err <= 100.0 * f32::EPSILON as f64 * 10.0,
                "frame {i}: rmsd error {err}"
            );
        }
    }
}
