//! Accuracy contract of the decompositions on every adversarial class, both precisions,
//! both sizes, at unit scale and at the extremes of the exponent range.

mod common;

use common::*;
use proptest::prelude::*;
use shapematch::{DMat2, DMat3, Decompose, Mat, Mat2, Real, Vector};

fn scales<T: Real>() -> [f64; 3] {
    if eps::<T>() > 1e-10 {
        [1.0, 1e-30, 1e30]
    } else {
        [1.0, 1e-300, 1e300]
    }
}

fn all_classes<T: Real, const N: usize>()
where
    Mat<T, N>: Decompose<T, N>,
    Mat<f64, N>: Decompose<f64, N>,
{
    for scale in scales::<T>() {
        for (name, a, known) in adversarial::<N>(eps::<T>()) {
            let a: Mat<T, N> = from_f64(&(a * scale));
            let known = known.map(|k| k.map(|x| x * scale));
            // Shown with the failure message: which class broke.
            eprintln!("class {name} at scale {scale:e}");
            check_svd(&a, known);
            check_polar(&a);
            check_eigh(&a.symmetric_part(), None);
        }
    }
}

#[test]
fn adversarial_2x2_f32() {
    all_classes::<f32, 2>();
}
#[test]
fn adversarial_2x2_f64() {
    all_classes::<f64, 2>();
}
#[test]
fn adversarial_3x3_f32() {
    all_classes::<f32, 3>();
}
#[test]
fn adversarial_3x3_f64() {
    all_classes::<f64, 3>();
}

/// Symmetric matrices of known spectrum, with repeated and clustered eigenvalues.
fn eigh_known<T: Real, const N: usize>()
where
    Mat<T, N>: Decompose<T, N>,
{
    let e = eps::<T>();
    let spectra = [
        [0.0, 0.0, 0.0],
        [1.0, 1.0, 1.0],
        [-2.0, 1.0, 1.0],
        [3.0, 3.0, -1.0],
        [1.0, 1.0 + 4.0 * e, 2.0],
        [-1.0, 0.0, 1e-6],
        [5.0, -5.0, 0.0],
    ];
    for scale in scales::<T>() {
        for s in spectra {
            let w: [f64; N] = core::array::from_fn(|i| s[i] * scale);
            let q = rotation::<N>([0.4, -0.9, 2.2]);
            let a = q * Mat::from_diagonal(Vector(w)) * q.transpose();
            check_eigh(&from_f64::<T, N>(&a.symmetric_part()), Some(w));
        }
    }
}

#[test]
fn eigh_known_spectra() {
    eigh_known::<f32, 2>();
    eigh_known::<f32, 3>();
    eigh_known::<f64, 2>();
    eigh_known::<f64, 3>();
}

fn non_finite<T: Real, const N: usize>()
where
    Mat<T, N>: Decompose<T, N>,
{
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut a = Mat::<T, N>::identity();
        a.0[N - 1][0] = T::splat(bad);
        let all_nan = |m: &Mat<T, N>| m.0.iter().flatten().all(|x| x.to_f64().is_nan());
        let svd = a.svd();
        assert!(all_nan(&svd.u) && all_nan(&svd.v) && svd.s.0.iter().all(|x| x.to_f64().is_nan()));
        let r = a.svd_rotations();
        assert!(all_nan(&r.u) && all_nan(&r.v));
        let e = a.eigh();
        assert!(all_nan(&e.vectors) && e.values.0.iter().all(|x| x.to_f64().is_nan()));
        let p = a.polar();
        assert!(all_nan(&p.rotation) && all_nan(&p.stretch));
    }
}

#[test]
fn nan_and_inf_give_nan_outputs() {
    non_finite::<f32, 2>();
    non_finite::<f32, 3>();
    non_finite::<f64, 2>();
    non_finite::<f64, 3>();
}

#[test]
fn non_finite_inverse_is_nan() {
    let a = Mat([[1.0f32, f32::NAN], [0.0, 1.0]]);
    assert!(a
        .try_inverse()
        .unwrap()
        .0
        .iter()
        .flatten()
        .all(|x| x.is_nan()));
    let b = Mat([
        [1.0f64, 0.0, 0.0],
        [0.0, f64::INFINITY, 0.0],
        [0.0, 0.0, 1.0],
    ]);
    assert!(b
        .try_inverse()
        .unwrap()
        .0
        .iter()
        .flatten()
        .all(|x| x.is_nan()));
}

// The seed's 2x2 SVD (Listing 7.1) fails these; each is a named regression.

#[test]
fn seed_unsorted_singular_values() {
    // The seed's diagonal branch returns s = (1, 3) for diag(1, 3).
    let a = Mat([[1.0f64, 0.0], [0.0, 3.0]]);
    let svd = a.svd();
    assert_eq!(svd.s.0, [3.0, 1.0]);
    check_svd(&a, Some([3.0, 1.0]));
}

#[test]
fn seed_zero_column_divides_by_zero() {
    // Orthogonal columns with j = 0: the seed divides by s2 = 0 and returns NaN in U.
    let a = Mat([[1.0f64, 0.0], [2.0, 0.0]]);
    let svd = a.svd();
    assert!(svd.u.0.iter().flatten().all(|x| x.is_finite()));
    check_svd(&a, Some([5f64.sqrt(), 0.0]));
}

#[test]
fn seed_reflection_is_not_a_rotation() {
    // The seed's diagonal branch returns u = diag(1, -1): R = V Uᵀ is then a reflection.
    let a = Mat([[1.0f64, 0.0], [0.0, -1.0]]);
    let r = a.svd_rotations();
    assert!((r.u.determinant() - 1.0).abs() < 1e-15);
    assert!((r.v.determinant() - 1.0).abs() < 1e-15);
    assert_eq!(r.s.0, [1.0, -1.0]);
    let p = a.polar();
    assert!((p.rotation.determinant() - 1.0).abs() < 1e-15);
}

#[test]
fn subnormal_columns_keep_singular_values_non_negative() {
    // Found by hypothesis: a unit entry beside subnormal ones gave s₁ = −2.2e-313.
    let t = -2.225_073_86e-313;
    let a = Mat([[1.0f64, t, t], [t, t, t], [t, t, t]]);
    for svd in [a.svd(), a.svd_rotations()] {
        assert!(svd.s[0] >= 0.0 && svd.s[1] >= 0.0, "{:?}", svd.s);
    }
    assert!(a.svd().s.0.iter().all(|&x| x >= 0.0));
}

/// Scaling by a power of two `c` is exact, and so is the decompositions' own prescaling: the
/// factors of `c·A` are those of `A` bit for bit and its values are `c` times its values,
/// rounded once — down to subnormal matrices (entries a few bits wide, so `c·A` is exact).
fn power_of_two_scaling<T: Real, const N: usize>()
where
    Mat<T, N>: Decompose<T, N>,
{
    let mut seed = 5u64;
    let (low, high) = if eps::<T>() > 1e-10 {
        (-140, 100)
    } else {
        (-1060, 1000)
    };
    for _ in 0..200 {
        let entry = |seed: &mut u64| {
            *seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((*seed >> 33) % 129) as f64 / 64.0 - 1.0
        };
        let a = Mat::<f64, N>(core::array::from_fn(|_| {
            core::array::from_fn(|_| entry(&mut seed))
        }));
        let a: Mat<T, N> = from_f64(&a);
        for k in [low, -100i32, -1, 1, high] {
            // Halving or doubling step by step: exact, where `powi` underflows on the way.
            let step = if k < 0 { 0.5 } else { 2.0 };
            let c = T::splat((0..k.abs()).fold(1.0, |x, _| x * step));
            let ca = a * c;
            for (x, y) in [(a.svd(), ca.svd()), (a.svd_rotations(), ca.svd_rotations())] {
                assert_eq!((x.u, x.v), (y.u, y.v), "2^{k} · {a:?}");
                for i in 0..N {
                    assert_eq!(x.s.0[i] * c, y.s.0[i], "2^{k} · {a:?}");
                }
            }
            let (x, y) = (a.symmetric_part().eigh(), ca.symmetric_part().eigh());
            assert_eq!(x.vectors, y.vectors, "2^{k} · {a:?}");
            for i in 0..N {
                assert_eq!(x.values.0[i] * c, y.values.0[i], "2^{k} · {a:?}");
            }
        }
    }
}

#[test]
fn power_of_two_scaling_is_exact() {
    power_of_two_scaling::<f32, 2>();
    power_of_two_scaling::<f32, 3>();
    power_of_two_scaling::<f64, 2>();
    power_of_two_scaling::<f64, 3>();
}

#[test]
fn seed_near_diagonal_threshold() {
    // The seed treats |a10 - a01| < 1e-4 as "diagonal" and drops the off-diagonal entries.
    let a = Mat([[1.0f64, 5e-5], [0.0, 1.0]]);
    check_svd(&a, None);
    let rec = {
        let s = a.svd();
        s.u * Mat::from_diagonal(s.s) * s.v.transpose()
    };
    assert!((rec.0[0][1] - 5e-5).abs() < 1e-15);
}

fn finite_entry() -> impl Strategy<Value = f64> {
    (-1.0f64..1.0, -30i32..30).prop_map(|(m, e)| m * 10f64.powi(e / 10))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn random_3x3_f64(v in prop::array::uniform9(finite_entry())) {
        let a = Mat([[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]);
        check_svd(&a, None);
        check_polar(&a);
        check_eigh(&a, None);
    }

    #[test]
    fn random_3x3_f32(v in prop::array::uniform9(finite_entry())) {
        let a = Mat([[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]);
        let a: Mat<f32, 3> = from_f64(&a);
        check_svd(&a, None);
        check_polar(&a);
        check_eigh(&a, None);
    }

    #[test]
    fn random_2x2(v in prop::array::uniform4(finite_entry())) {
        let a = Mat([[v[0], v[1]], [v[2], v[3]]]);
        check_svd(&a, None);
        check_polar(&a);
        check_eigh(&a, None);
        let a: Mat<f32, 2> = from_f64(&a);
        check_svd(&a, None);
        check_polar(&a);
        check_eigh(&a, None);
    }

    #[test]
    fn random_low_rank_3x3(
        s in prop::array::uniform3(0.0f64..1.0),
        z in 0usize..3,
        a1 in prop::array::uniform3(-3.2f64..3.2),
        a2 in prop::array::uniform3(-3.2f64..3.2),
    ) {
        let mut s = s;
        for k in 0..z { s[k] = 0.0; }
        let a = with_singular_values(s, a1, a2);
        check_svd(&a, Some(s));
        check_svd(&from_f64::<f32, 3>(&a), Some(s));
    }
}

/// Found by hypothesis: in float32 the all-ones matrix leaves a second column of 2e-29 lying
/// along the first, whose Gram–Schmidt residual is pure rounding; `U` must still be
/// orthogonal (the fallback direction is taken).
#[test]
fn rank_one_with_rounding_level_residual_columns() {
    for rows in [[[1.0; 3]; 3], [[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [0.0; 3]]] {
        let a = Mat::<f64, 3>::from_rows(rows);
        check_svd(&from_f64::<f32, 3>(&a), None);
        check_svd(&a, None);
        check_polar(&from_f64::<f32, 3>(&a));
    }
}

/// The stretch of `diag(big, 1)` is formed in the prescaled matrix, so it is exact up to the
/// largest finite value; the determinant too, where its products would overflow; and a
/// non-finite matrix has a NaN determinant, as its other decompositions are NaN.
#[test]
fn polar_and_det_over_the_whole_range() {
    let big = DMat2::from_rows([[f64::MAX, 0.0], [0.0, 1.0]]);
    let p = big.polar();
    assert_eq!(p.stretch, big);
    assert_eq!(p.rotation, DMat2::identity());
    let big32 = Mat2::from_rows([[2e38, 0.0], [0.0, 1.0]]);
    assert_eq!(big32.polar().stretch, big32);
    let rank1 = DMat2::from_rows([[1e300, 2e300], [2e300, 4e300]]);
    assert_eq!(rank1.det(), 0.0);
    let d = DMat3::from_rows([[1e200, 0.0, 0.0], [0.0, 1e-100, 0.0], [0.0, 3.0, 1e-90]]).det();
    assert!((d / 1e10 - 1.0).abs() < 1e-15, "{d}");
    for bad in [f64::INFINITY, f64::NEG_INFINITY, f64::NAN] {
        let m = DMat3::from_rows([[bad, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
        assert!(m.det().is_nan());
        let p = m.polar();
        assert!(p
            .rotation
            .0
            .iter()
            .flatten()
            .chain(p.stretch.0.iter().flatten())
            .all(|x| x.is_nan()));
    }
}
