//! The seed's matrix algebra against closed forms.

use shapematch::{DMat2, DMat3, DVec2, DVec3, Mat2, Mat3, Vector};

#[test]
fn arithmetic_2x2() {
    let a = DMat2::from_rows([[1.0, 2.0], [3.0, 4.0]]);
    let b = DMat2::from_rows([[5.0, 6.0], [7.0, 8.0]]);
    assert_eq!((a + b).0, [[6.0, 8.0], [10.0, 12.0]]);
    assert_eq!((a - b).0, [[-4.0, -4.0], [-4.0, -4.0]]);
    assert_eq!((a * b).0, [[19.0, 22.0], [43.0, 50.0]]);
    assert_eq!((b * a).0, [[23.0, 34.0], [31.0, 46.0]]);
    assert_eq!((a * 2.0).0, [[2.0, 4.0], [6.0, 8.0]]);
    assert_eq!((a * Vector([1.0, -1.0])).0, [-1.0, -1.0]);
    assert_eq!(a.transpose().0, [[1.0, 3.0], [2.0, 4.0]]);
    assert_eq!(a.determinant(), -2.0);
    assert_eq!(a.trace(), 5.0);
    assert_eq!(a.frobenius_norm(), 30f64.sqrt());
    assert_eq!(
        DVec2::from(Vector([1.0, 2.0])).outer(Vector([3.0, 4.0])).0,
        [[3.0, 4.0], [6.0, 8.0]]
    );
    assert_eq!(a.try_inverse().unwrap().0, [[-2.0, 1.0], [1.5, -0.5]]);
    assert_eq!((a * a.try_inverse().unwrap()).0, DMat2::identity().0);
}

#[test]
fn arithmetic_3x3() {
    let a = DMat3::from_rows([[2.0, 0.0, 1.0], [1.0, 3.0, 0.0], [0.0, 1.0, 4.0]]);
    assert_eq!(a.determinant(), 25.0);
    let inv = a.try_inverse().unwrap();
    let err = (a * inv - DMat3::identity()).max_abs();
    assert!(err < 1e-15);
    assert_eq!((a * a.adjugate()).0, (DMat3::identity() * 25.0).0);
    let x = DVec3::from(Vector([1.0, 0.0, 0.0]));
    let y = Vector([0.0, 1.0, 0.0]);
    assert_eq!(x.cross(y).0, [0.0, 0.0, 1.0]);
    assert_eq!(DMat3::from_cols([x, y, x.cross(y)]).0, DMat3::identity().0);
    assert_eq!(a.col(2).0, [1.0, 0.0, 4.0]);
    assert_eq!(a.row(2).0, [0.0, 1.0, 4.0]);
}

#[test]
fn singular_inverse_is_explicit() {
    let s = Mat2::from_rows([[1.0, 2.0], [2.0, 4.0]]);
    assert!(s.try_inverse().is_none());
    assert_eq!(s.inverse_or_zero().0, [[0.0; 2]; 2]);
    assert!(Mat3::zero().try_inverse().is_none());
    let rank2 = Mat3::from_rows([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [8.0, 1.0, 0.0]]);
    assert!(rank2.try_inverse().is_none());
}

#[test]
fn tiny_and_huge_matrices_invert() {
    // det(1e-30·I) underflows in f32, but the matrix is perfectly conditioned.
    let tiny = Mat3::identity() * 1e-30;
    let inv = tiny.try_inverse().expect("well-conditioned");
    assert!((inv.0[0][0] / 1e30 - 1.0).abs() < 1e-6);
    let huge = Mat2::identity() * 1e30;
    let inv = huge.try_inverse().expect("well-conditioned");
    assert!((inv.0[1][1] * 1e30 - 1.0).abs() < 1e-6);
}

#[test]
fn norms_do_not_overflow() {
    let big = DMat3::identity() * 1e300;
    assert!((big.frobenius_norm() / (3f64.sqrt() * 1e300) - 1.0).abs() < 1e-15);
    let v = Vector([3e-200f64, 4e-200]);
    assert!((v.norm() / 5e-200 - 1.0).abs() < 1e-15);
}
