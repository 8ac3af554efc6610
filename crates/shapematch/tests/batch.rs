//! The batched entry points reproduce the scalar reference lane by lane, for every batch
//! length around the lane and chunk boundaries, and refuse mis-sized buffers.

mod common;

use common::{adversarial, eps};
use shapematch::decomp::batch;
use shapematch::lane::WideLane;
use shapematch::simd::{force_simd_level, simd_level, SimdLevel};
use shapematch::{Decompose, Error, Mat, Real};

fn lcg(seed: &mut u64) -> f64 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

fn random_batch(count: usize, n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed;
    (0..count * n * n).map(|_| lcg(&mut s)).collect()
}

fn same<T: Real>(a: T, b: T) -> bool {
    a == b || (a.to_f64().is_nan() && b.to_f64().is_nan())
}

fn load<T: Real, const N: usize>(a: &[T]) -> Mat<T, N> {
    Mat(core::array::from_fn(|i| {
        core::array::from_fn(|j| a[i * N + j])
    }))
}

fn assert_mat<T: Real, const N: usize>(out: &[T], m: &Mat<T, N>, what: &str, item: usize) {
    for k in 0..N * N {
        let x = m.0[k / N][k % N];
        assert!(
            same(out[k], x),
            "{what} of item {item}, entry {k}: {:?} vs scalar {x:?}",
            out[k]
        );
    }
}

/// Edge cases first (identity, rank 0/1, repeated σ, reflections, ±0, 1e±30, NaN, Inf), then
/// seeded random matrices: `count` items in all.
fn lane_inputs<T: Real, const N: usize>(count: usize, seed: u64) -> Vec<T> {
    let mut items: Vec<Mat<f64, N>> = Vec::new();
    // The last scale makes every entry subnormal in both precisions.
    for scale in [1.0, 1e-30, 1e30, T::min_positive().to_f64() / 1024.0] {
        items.extend(
            adversarial::<N>(eps::<T>())
                .into_iter()
                .map(|(_, a, _)| a * scale),
        );
    }
    let mut special = Mat::<f64, N>::identity();
    special.0[0][0] = -0.0;
    items.push(special);
    for bad in [f64::NAN, f64::INFINITY] {
        let mut m = Mat::<f64, N>::identity();
        m.0[N - 1][0] = bad;
        items.push(m);
    }
    let mut s = seed;
    let mut out = Vec::with_capacity(count * N * N);
    for i in 0..count {
        let m = items.get(i).copied().unwrap_or_else(|| {
            Mat(core::array::from_fn(|_| {
                core::array::from_fn(|_| lcg(&mut s))
            }))
        });
        out.extend(m.0.iter().flatten().map(|&x| T::splat(x)));
    }
    out
}

/// Tests that switch the instruction-set level take turns (the level is process-wide).
static LEVEL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Every batched kernel, lane by lane, against the scalar reference, on the baseline build
/// and on the AVX2 and AVX-512 builds (where the CPU has them; a level it lacks runs the best
/// one it has).
fn lanes_match_scalar<T: Real, const N: usize>()
where
    Mat<T, N>: Decompose<T, N>,
    Mat<T::Wide, N>: Decompose<T::Wide, N>,
    Mat<T::Wide512, N>: Decompose<T::Wide512, N>,
{
    let _turn = LEVEL.lock().unwrap_or_else(|e| e.into_inner());
    for level in [SimdLevel::Baseline, SimdLevel::Avx2, SimdLevel::Avx512] {
        force_simd_level(Some(level));
        if level == SimdLevel::Baseline {
            assert_eq!(simd_level(), SimdLevel::Baseline);
        }
        lanes_match_scalar_now::<T, N>();
    }
    force_simd_level(None);
}

fn lanes_match_scalar_now<T: Real, const N: usize>()
where
    Mat<T, N>: Decompose<T, N>,
    Mat<T::Wide, N>: Decompose<T::Wide, N>,
    Mat<T::Wide512, N>: Decompose<T::Wide512, N>,
{
    let l = match simd_level() {
        SimdLevel::Avx512 => <T::Wide512 as WideLane>::LANES,
        _ => <T::Wide as WideLane>::LANES,
    };
    let nn = N * N;
    for count in [0, 1, l - 1, l, l + 1, 3 * l + 5, 200, 2049, 3 * 2048 + 5] {
        let a = lane_inputs::<T, N>(count, count as u64);
        let zeros = || vec![T::default(); a.len()];
        let (mut u, mut vt, mut s) = (zeros(), zeros(), vec![T::default(); count * N]);
        let (mut w, mut vec) = (vec![T::default(); count * N], zeros());
        let (mut r, mut st, mut d) = (zeros(), zeros(), vec![T::default(); count]);
        batch::eigh::<T, N>(&a, &mut w, &mut vec).unwrap();
        batch::polar::<T, N>(&a, &mut r, &mut st).unwrap();
        batch::det::<T, N>(&a, &mut d).unwrap();
        for rotations in [false, true] {
            batch::svd::<T, N>(&a, rotations, &mut u, &mut s, &mut vt).unwrap();
            for i in 0..count {
                let m = load::<T, N>(&a[i * nn..]);
                let x = if rotations {
                    m.svd_rotations()
                } else {
                    m.svd()
                };
                assert_mat(&u[i * nn..], &x.u, "U", i);
                assert_mat(&vt[i * nn..], &x.v.transpose(), "Vt", i);
                for k in 0..N {
                    assert!(same(s[i * N + k], x.s.0[k]), "s of item {i}");
                }
            }
        }
        for i in 0..count {
            let m = load::<T, N>(&a[i * nn..]);
            let (e, p) = (m.eigh(), m.polar());
            assert_mat(&vec[i * nn..], &e.vectors, "eigenvectors", i);
            assert_mat(&r[i * nn..], &p.rotation, "rotation", i);
            assert_mat(&st[i * nn..], &p.stretch, "stretch", i);
            for k in 0..N {
                assert!(same(w[i * N + k], e.values.0[k]), "eigenvalue of item {i}");
            }
            assert!(same(d[i], m.det()), "det of item {i}");
        }
    }
}

#[test]
fn lanes_match_scalar_f32_2x2() {
    lanes_match_scalar::<f32, 2>();
}
#[test]
fn lanes_match_scalar_f32_3x3() {
    lanes_match_scalar::<f32, 3>();
}
#[test]
fn lanes_match_scalar_f64_2x2() {
    lanes_match_scalar::<f64, 2>();
}
#[test]
fn lanes_match_scalar_f64_3x3() {
    lanes_match_scalar::<f64, 3>();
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
fn thread_count_is_settable() {
    let before = shapematch::threads::num_threads();
    assert!(before >= 1);
    shapematch::threads::set_num_threads(1).unwrap();
    assert_eq!(shapematch::threads::num_threads(), 1);
    let a = random_batch(5000, 3, 9);
    let (mut u, mut s, mut vt) = (vec![0.0; a.len()], vec![0.0; 15000], vec![0.0; a.len()]);
    batch::svd::<f64, 3>(&a, false, &mut u, &mut s, &mut vt).unwrap();
    let one_thread = s.clone();
    shapematch::threads::set_num_threads(2).unwrap();
    batch::svd::<f64, 3>(&a, false, &mut u, &mut s, &mut vt).unwrap();
    assert_eq!(s, one_thread);
    assert_eq!(
        shapematch::threads::set_num_threads(0),
        Err(Error::InvalidThreadCount {
            max: shapematch::threads::MAX_THREADS
        })
    );
    shapematch::threads::set_num_threads(before).unwrap();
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
