//! The batched entry points reproduce the scalar reference item by item, in parallel chunks,
//! for every batch length around the chunk boundaries, and refuse mis-sized buffers.

use shapematch::{batch, Decompose, Error, Mat};

fn lcg(seed: &mut u64) -> f64 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

fn random_batch(count: usize, n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed;
    let mut v: Vec<f64> = (0..count * n * n).map(|_| lcg(&mut s)).collect();
    if count > 3 {
        v[n * n..2 * n * n].fill(0.0); // a zero matrix inside the batch
        v[2 * n * n] = f64::NAN; // and a NaN one
    }
    v
}

fn load3(a: &[f64]) -> Mat<f64, 3> {
    Mat([[a[0], a[1], a[2]], [a[3], a[4], a[5]], [a[6], a[7], a[8]]])
}

fn same(a: f64, b: f64) -> bool {
    a == b || (a.is_nan() && b.is_nan())
}

#[test]
fn svd3_batch_matches_scalar() {
    for count in [0, 1, 2047, 2048, 2049, 3 * 2048 + 5] {
        let a = random_batch(count, 3, count as u64);
        let (mut u, mut s, mut vt) = (vec![0.0; a.len()], vec![0.0; count * 3], vec![0.0; a.len()]);
        for rotations in [false, true] {
            batch::svd::<f64, 3>(&a, rotations, &mut u, &mut s, &mut vt).unwrap();
            for i in 0..count {
                let m = load3(&a[i * 9..]);
                let r = if rotations {
                    m.svd_rotations()
                } else {
                    m.svd()
                };
                let vtr = r.v.transpose();
                for k in 0..9 {
                    assert!(same(u[i * 9 + k], r.u.0[k / 3][k % 3]));
                    assert!(same(vt[i * 9 + k], vtr.0[k / 3][k % 3]));
                }
                for k in 0..3 {
                    assert!(same(s[i * 3 + k], r.s.0[k]));
                }
            }
        }
    }
}

#[test]
fn eigh_polar_det_batches_match_scalar() {
    let count = 5000;
    let a = random_batch(count, 3, 7);
    let (mut w, mut v) = (vec![0.0; count * 3], vec![0.0; a.len()]);
    batch::eigh::<f64, 3>(&a, &mut w, &mut v).unwrap();
    let (mut r, mut st) = (vec![0.0; a.len()], vec![0.0; a.len()]);
    batch::polar::<f64, 3>(&a, &mut r, &mut st).unwrap();
    let mut d = vec![0.0; count];
    batch::det::<f64, 3>(&a, &mut d).unwrap();
    for i in 0..count {
        let m = load3(&a[i * 9..]);
        let e = m.eigh();
        let p = m.polar();
        assert!(same(d[i], m.det()));
        for k in 0..9 {
            assert!(same(v[i * 9 + k], e.vectors.0[k / 3][k % 3]));
            assert!(same(r[i * 9 + k], p.rotation.0[k / 3][k % 3]));
            assert!(same(st[i * 9 + k], p.stretch.0[k / 3][k % 3]));
        }
    }
}

#[test]
fn inverse_batch_names_first_singular_item() {
    let count = 6000;
    let mut a = random_batch(count, 2, 3);
    a[..4 * 4].iter_mut().for_each(|x| *x = 1.0); // items 0..3 become singular (all ones)
    let mut out = vec![0.0; a.len()];
    // Item 1 is the zero matrix too; item 0 is first.
    assert_eq!(batch::inv2(&a, &mut out), Err(Error::Singular { index: 0 }));
    let mut b = random_batch(count, 2, 4);
    b[5000 * 4..5001 * 4].copy_from_slice(&[1.0, 2.0, 2.0, 4.0]);
    b[4444 * 4..4445 * 4].copy_from_slice(&[0.0; 4]);
    b[4..8].copy_from_slice(&[1.0, 0.5, 0.5, 0.25]);
    assert_eq!(batch::inv2(&b, &mut out), Err(Error::Singular { index: 1 }));
    let c: Vec<f64> = (0..count)
        .flat_map(|i| [2.0, 0.0, 0.0, 1.0 + i as f64])
        .collect();
    batch::inv2(&c, &mut out).unwrap();
    assert_eq!(out[4 * 10..4 * 11], [0.5, 0.0, 0.0, 1.0 / 11.0]);
}

#[test]
fn buffer_errors_name_the_buffer() {
    let a = vec![0.0f32; 18];
    let mut u = vec![0.0f32; 18];
    let mut s = vec![0.0f32; 5];
    let mut vt = vec![0.0f32; 18];
    let err = batch::svd::<f32, 3>(&a, false, &mut u, &mut s, &mut vt).unwrap_err();
    assert_eq!(
        err,
        Error::BufferLength {
            buffer: "s".into(),
            expected: 6,
            got: 5
        }
    );
    assert!(err.to_string().contains("`s`"));
    let err = batch::svd::<f32, 3>(&a[..10], false, &mut u, &mut s, &mut vt).unwrap_err();
    assert_eq!(
        err,
        Error::PartialItem {
            len: 10,
            item_len: 9
        }
    );
}
