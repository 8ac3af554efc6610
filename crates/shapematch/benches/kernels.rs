//! Criterion benchmarks of the batched kernels, per item, on the library's thread pool
//! (`SHAPEMATCH_NUM_THREADS` sets its size; `SHAPEMATCH_SIMD=baseline` the fallback path).
//!
//! `cargo bench -p shapematch --bench kernels`; the Python side-by-side table with the peers
//! is `make bench`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use shapematch::align::batch::{self as point_batch, PointBatch};
use shapematch::decomp::batch;
use shapematch::{AlignOptions, Points, Real};
use std::hint::black_box;

/// Matrices per batch: 2¹⁶, large enough for the thread pool, inputs and outputs in L3.
const ITEMS: usize = 1 << 16;

/// Uniform values in [-1, 1) from a fixed xorshift sequence, so every run sees the same data.
fn uniform<T: Real>(len: usize, seed: u64) -> Vec<T> {
    let mut x = seed | 1;
    (0..len)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            T::splat((x >> 11) as f64 / (1u64 << 52) as f64 - 1.0)
        })
        .collect()
}

fn decompositions<T: Real, const N: usize>(c: &mut Criterion, name: &str)
where
    shapematch::Mat<T::Wide, N>: shapematch::Decompose<T::Wide, N>,
    shapematch::Mat<T::Wide512, N>: shapematch::Decompose<T::Wide512, N>,
{
    let nn = N * N;
    let a = uniform::<T>(ITEMS * nn, 7);
    let (mut u, mut s, mut vt) = (
        vec![T::default(); ITEMS * nn],
        vec![T::default(); ITEMS * N],
        vec![T::default(); ITEMS * nn],
    );
    let mut g = c.benchmark_group(format!("{N}x{N} {name}"));
    g.throughput(Throughput::Elements(ITEMS as u64));
    g.bench_function("svd", |b| {
        b.iter(|| batch::svd::<T, N>(black_box(&a), false, &mut u, &mut s, &mut vt).unwrap())
    });
    g.bench_function("svd rotations", |b| {
        b.iter(|| batch::svd::<T, N>(black_box(&a), true, &mut u, &mut s, &mut vt).unwrap())
    });
    g.bench_function("polar", |b| {
        b.iter(|| batch::polar::<T, N>(black_box(&a), &mut u, &mut vt).unwrap())
    });
    g.bench_function("eigh", |b| {
        b.iter(|| batch::eigh::<T, N>(black_box(&a), &mut s, &mut u).unwrap())
    });
    g.bench_function("det", |b| {
        b.iter(|| batch::det::<T, N>(black_box(&a), &mut s[..ITEMS]).unwrap())
    });
    g.finish();
}

fn kernels(c: &mut Criterion) {
    decompositions::<f32, 3>(c, "f32");
    decompositions::<f64, 3>(c, "f64");
    decompositions::<f32, 2>(c, "f32");
    decompositions::<f64, 2>(c, "f64");
}

fn alignment(c: &mut Criterion) {
    const N: usize = 100;
    let mut g = c.benchmark_group("align 3D f64, 100 points");
    for pairs in [1usize, 10_000] {
        let s = uniform::<f64>(pairs * N * 3, 11);
        let t = uniform::<f64>(pairs * N * 3, 13);
        g.throughput(Throughput::Elements(pairs as u64));
        g.bench_with_input(BenchmarkId::new("pairs", pairs), &pairs, |b, &pairs| {
            b.iter(|| {
                if pairs == 1 {
                    let p = |coords| Points {
                        coords,
                        weights: None,
                    };
                    let opts = AlignOptions::default();
                    black_box(shapematch::align::<f64, 3>(p(black_box(&s)), &t, opts).unwrap());
                } else {
                    let p = |data| PointBatch { data, items: pairs };
                    black_box(
                        point_batch::align::<f64, 3>(
                            p(black_box(&s)),
                            p(&t),
                            None,
                            AlignOptions::default(),
                        )
                        .unwrap(),
                    );
                }
            })
        });
    }
    g.finish();
}

/// The all-vs-all RMSD matrix of 1,000 float32 frames of 214 atoms (noisy, moved copies of
/// one shape), square layout: the tiled kernel of `pairwise`.
fn rmsd_matrix(c: &mut Criterion) {
    const FRAMES: usize = 1000;
    const N: usize = 214;
    let shape = uniform::<f32>(N * 3, 17);
    let noise = uniform::<f32>(FRAMES * N * 3, 19);
    let offsets = uniform::<f32>(FRAMES * 3, 23);
    let frames: Vec<f32> = (0..FRAMES * N * 3)
        .map(|i| {
            10.0 * shape[i % (N * 3)] + 0.5 * noise[i] + 20.0 * offsets[i / (N * 3) * 3 + i % 3]
        })
        .collect();
    let mut out = vec![0f32; FRAMES * FRAMES];
    let mut g = c.benchmark_group("rmsd_matrix 3D f32, 214 atoms");
    g.sample_size(10);
    g.throughput(Throughput::Elements((FRAMES * (FRAMES - 1) / 2) as u64));
    g.bench_function(BenchmarkId::new("frames", FRAMES), |b| {
        b.iter(|| {
            use shapematch::pairwise::{rmsd_matrix, Layout};
            rmsd_matrix::<3>(
                black_box(&frames),
                None,
                N,
                None,
                Layout::Square,
                &mut out,
                |_| true,
            )
            .unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, kernels, alignment, rmsd_matrix);
criterion_main!(benches);
