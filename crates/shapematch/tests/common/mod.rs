//! Shared checks: every decomposition is verified against its defining identities in f64,
//! and against closed-form singular values where the test knows them.
#![allow(dead_code)]

use shapematch::{Decompose, Mat, Real, Vector};

pub fn to_f64<T: Real, const N: usize>(a: &Mat<T, N>) -> Mat<f64, N> {
    Mat(a.0.map(|r| r.map(|x| x.to_f64())))
}

pub fn from_f64<T: Real, const N: usize>(a: &Mat<f64, N>) -> Mat<T, N> {
    Mat(a.0.map(|r| r.map(|x| T::splat(x))))
}

pub fn vec_f64<T: Real, const N: usize>(v: &Vector<T, N>) -> [f64; N] {
    v.0.map(|x| x.to_f64())
}

pub fn eps<T: Real>() -> f64 {
    T::epsilon().to_f64()
}

fn max_abs_dev_from_identity<const N: usize>(q: &Mat<f64, N>) -> f64 {
    let g = q.transpose() * *q - Mat::identity();
    g.max_abs()
}

fn det_f64<const N: usize>(a: &Mat<f64, N>) -> f64
where
    Mat<f64, N>: Decompose<f64, N>,
{
    a.det()
}

/// det(A/‖A‖_F): its sign without underflow at extreme scales.
fn unit_det<const N: usize>(a: &Mat<f64, N>) -> f64
where
    Mat<f64, N>: Decompose<f64, N>,
{
    let n = a.frobenius_norm();
    if n == 0.0 {
        0.0
    } else {
        det_f64(&(*a / n))
    }
}

/// The accuracy contract of the SVD, both conventions, for one matrix.
pub fn check_svd<T: Real, const N: usize>(a: &Mat<T, N>, known_s: Option<[f64; N]>)
where
    Mat<T, N>: Decompose<T, N>,
    Mat<f64, N>: Decompose<f64, N>,
{
    let e = eps::<T>();
    let af = to_f64(a);
    let norm = af.frobenius_norm();
    for rotations in [false, true] {
        let r = if rotations {
            a.svd_rotations()
        } else {
            a.svd()
        };
        let (u, v) = (to_f64(&r.u), to_f64(&r.v));
        let s = vec_f64(&r.s);
        let rec = u * Mat::from_diagonal(Vector(s)) * v.transpose();
        let err = (rec - af).frobenius_norm();
        let ctx = format!("a={:?} rotations={rotations} u={u:?} s={s:?} v={v:?}", af.0);
        assert!(
            err <= 100.0 * e * norm,
            "reconstruction {err:e} > 100ε‖A‖ ({norm:e}); {ctx}"
        );
        assert!(
            max_abs_dev_from_identity(&u) <= 100.0 * e,
            "U not orthogonal; {ctx}"
        );
        assert!(
            max_abs_dev_from_identity(&v) <= 100.0 * e,
            "V not orthogonal; {ctx}"
        );
        for i in 0..N - 1 {
            assert!(s[i] >= s[i + 1].abs(), "not sorted by magnitude; {ctx}");
        }
        if rotations {
            for i in 0..N - 1 {
                assert!(s[i] >= 0.0, "negative s[{i}]; {ctx}");
            }
            assert!((det_f64(&u) - 1.0).abs() <= 100.0 * e, "det U != 1; {ctx}");
            assert!((det_f64(&v) - 1.0).abs() <= 100.0 * e, "det V != 1; {ctx}");
            let d = unit_det(&af);
            // The sign of det A is only meaningful when it is well above rounding.
            if d.abs() > 1e3 * e {
                assert_eq!(
                    s[N - 1] < 0.0,
                    d < 0.0,
                    "last s must carry sign det A; {ctx}"
                );
            }
        } else {
            assert!(
                s.iter().all(|&x| x >= 0.0),
                "negative singular value; {ctx}"
            );
        }
        if let Some(k) = known_s {
            let mut k = k.map(f64::abs);
            k.sort_by(|x, y| y.partial_cmp(x).unwrap());
            for i in 0..N {
                assert!(
                    (s[i].abs() - k[i]).abs() <= 100.0 * e * k[0],
                    "s[{i}] = {} but expected {}; {ctx}",
                    s[i],
                    k[i]
                );
            }
        }
    }
}

/// Residual, orthogonality, order and (where known) eigenvalues of `eigh`.
pub fn check_eigh<T: Real, const N: usize>(a: &Mat<T, N>, known: Option<[f64; N]>)
where
    Mat<T, N>: Decompose<T, N>,
{
    let e = eps::<T>();
    let mut sym = to_f64(a);
    for i in 0..N {
        for j in i + 1..N {
            sym.0[i][j] = sym.0[j][i];
        }
    }
    let norm = sym.frobenius_norm();
    let r = a.eigh();
    let v = to_f64(&r.vectors);
    let w = vec_f64(&r.values);
    let ctx = format!("a={:?} w={w:?} v={v:?}", sym.0);
    let res = (sym * v - v * Mat::from_diagonal(Vector(w))).frobenius_norm();
    assert!(res <= 100.0 * e * norm, "eigh residual {res:e}; {ctx}");
    assert!(
        max_abs_dev_from_identity(&v) <= 100.0 * e,
        "V not orthogonal; {ctx}"
    );
    for i in 0..N - 1 {
        assert!(w[i] <= w[i + 1], "eigenvalues not ascending; {ctx}");
    }
    if let Some(mut k) = known {
        k.sort_by(|x, y| x.partial_cmp(y).unwrap());
        for i in 0..N {
            assert!(
                (w[i] - k[i]).abs() <= 100.0 * e * norm,
                "eigenvalue {i}; {ctx}"
            );
        }
    }
}

/// `A = R S`, `R` a rotation, `S` symmetric and PSD when `det A ≥ 0`.
pub fn check_polar<T: Real, const N: usize>(a: &Mat<T, N>)
where
    Mat<T, N>: Decompose<T, N>,
    Mat<f64, N>: Decompose<f64, N>,
{
    let e = eps::<T>();
    let af = to_f64(a);
    let norm = af.frobenius_norm();
    let p = a.polar();
    let (r, s) = (to_f64(&p.rotation), to_f64(&p.stretch));
    let ctx = format!("a={:?} r={r:?} s={s:?}", af.0);
    assert!(
        (r * s - af).frobenius_norm() <= 100.0 * e * norm,
        "RS != A; {ctx}"
    );
    assert!(
        (s - s.transpose()).frobenius_norm() <= 100.0 * e * norm,
        "S asymmetric; {ctx}"
    );
    assert!(
        max_abs_dev_from_identity(&r) <= 100.0 * e,
        "R not orthogonal; {ctx}"
    );
    assert!((det_f64(&r) - 1.0).abs() <= 100.0 * e, "det R != 1; {ctx}");
    if unit_det(&af) >= 0.0 {
        let min_eig = s.eigh().values.0[0];
        assert!(
            min_eig >= -100.0 * e * norm,
            "S not PSD ({min_eig:e}); {ctx}"
        );
    }
}

/// A rotation in N dimensions from N·(N−1)/2 angles (or a quaternion-like triple).
pub fn rotation<const N: usize>(angles: [f64; 3]) -> Mat<f64, N> {
    let mut m = Mat::<f64, N>::identity();
    let planes: &[(usize, usize)] = if N == 2 {
        &[(0, 1)]
    } else {
        &[(0, 1), (0, 2), (1, 2)]
    };
    for (k, &(p, q)) in planes.iter().enumerate() {
        let (s, c) = angles[k].sin_cos();
        let mut g = Mat::<f64, N>::identity();
        g.0[p][p] = c;
        g.0[q][q] = c;
        g.0[p][q] = -s;
        g.0[q][p] = s;
        m = m * g;
    }
    m
}

/// `Q₁ diag(σ) Q₂ᵀ` with rotations from the given angles: a matrix of known singular values.
pub fn with_singular_values<const N: usize>(
    s: [f64; N],
    a1: [f64; 3],
    a2: [f64; 3],
) -> Mat<f64, N> {
    rotation::<N>(a1) * Mat::from_diagonal(Vector(s)) * rotation::<N>(a2).transpose()
}

/// The adversarial classes of the accuracy contract, for dimension N in precision ε, each with
/// its singular values where they are known exactly (up to the rounding of the entries).
pub fn adversarial<const N: usize>(e: f64) -> Vec<(String, Mat<f64, N>, Option<[f64; N]>)> {
    let mut out: Vec<(String, Mat<f64, N>, Option<[f64; N]>)> = Vec::new();
    let se = e.sqrt();
    let angles = [[0.3, -1.1, 2.0], [1.0, 0.5, -0.7], [2.9, 0.01, 1.3]];
    let spectra: Vec<(&str, Vec<f64>)> = vec![
        ("rank0", vec![0.0, 0.0, 0.0]),
        ("rank1", vec![1.0, 0.0, 0.0]),
        ("rank2", vec![2.0, 1.0, 0.0]),
        ("repeated", vec![1.0, 1.0, 1.0]),
        ("repeated_top", vec![2.0, 2.0, 1.0]),
        ("repeated_bottom", vec![2.0, 1.0, 1.0]),
        ("nearly_repeated", vec![1.0, 1.0 - 4.0 * e, 1.0 - 8.0 * e]),
        ("sqrt_eps_zero", vec![1.0, se, 0.0]),
        ("sqrt_eps_eps", vec![1.0, se, e]),
        ("graded", vec![1.0, 1e-3, 1e-6]),
        ("reflection", vec![1.0, 1.0, -1.0]),
        ("scaled_reflection", vec![3.0, 2.0, -0.5]),
    ];
    for (name, s) in &spectra {
        let s: [f64; N] = core::array::from_fn(|i| s[i]);
        for (k, a) in angles.iter().enumerate() {
            let b = angles[(k + 1) % 3];
            out.push((
                format!("{name}/{k}"),
                with_singular_values(s, *a, b),
                Some(s),
            ));
        }
        out.push((
            format!("{name}/diagonal"),
            Mat::from_diagonal(Vector(s)),
            Some(s),
        ));
    }
    // Scaled rotations and reflections.
    for (k, a) in angles.iter().enumerate() {
        let r = rotation::<N>(*a);
        out.push((format!("rotation/{k}"), r * 2.5, Some([2.5; N])));
        let mut refl = r;
        for i in 0..N {
            refl.0[i][0] = -refl.0[i][0];
        }
        out.push((
            format!("reflection_of_rotation/{k}"),
            refl * 0.25,
            Some([0.25; N]),
        ));
    }
    // Signed permutations.
    let mut perm = Mat::<f64, N>::zero();
    for i in 0..N {
        perm.0[i][(i + 1) % N] = if i % 2 == 0 { -1.0 } else { 1.0 };
    }
    out.push(("signed_permutation".into(), perm, Some([1.0; N])));
    // Symmetric, zero row, zero column, general.
    let g: Mat<f64, N> = Mat(core::array::from_fn(|i| {
        core::array::from_fn(|j| {
            ((i * 7 + j * 3) as f64 * 0.37).sin() + if i == j { 0.5 } else { 0.0 }
        })
    }));
    out.push(("symmetric".into(), g.symmetric_part(), None));
    let mut zr = g;
    zr.0[N - 1] = [0.0; N];
    out.push(("zero_row".into(), zr, None));
    let mut zc = g;
    for i in 0..N {
        zc.0[i][0] = 0.0;
    }
    out.push(("zero_column".into(), zc, None));
    out.push(("general".into(), g, None));
    out
}
