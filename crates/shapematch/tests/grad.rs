//! `grad::rmsd_gradient` against central differences of the RMSD after re-fitting (the
//! envelope theorem's claim, checked from the forward alone), and its shared inputs' sums
//! against the per-item gradients, bit for bit on any number of threads; the kernel at every
//! instruction-set level against the formula written point by point, bit for bit.

use shapematch::grad::{rmsd_gradient, Gradients, RmsdFits};
use shapematch::simd::{force_simd_level, SimdLevel};
use shapematch::threads::set_num_threads;
use shapematch::{align, AlignOptions, Points, Real};

fn lcg(seed: &mut u64) -> f64 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

fn rmsd(x: &[f64], y: &[f64], w: &[f64], opts: AlignOptions) -> f64 {
    let source = Points {
        coords: x,
        weights: Some(w),
    };
    align::<f64, 3>(source, y, opts).unwrap().rmsd
}

/// The forward's columns for each item of a batch (`c R`, e).
fn fits(
    x: &[f64],
    y: &[f64],
    w: &[f64],
    n: usize,
    items: usize,
    opts: AlignOptions,
) -> (Vec<f64>, Vec<f64>) {
    let (mut m, mut e) = (vec![], vec![]);
    for b in 0..items {
        let xs = &x[(b * n * 3) % x.len()..][..n * 3];
        let ys = &y[(b * n * 3) % y.len()..][..n * 3];
        let ws = &w[(b * n) % w.len()..][..n];
        let source = Points {
            coords: xs,
            weights: Some(ws),
        };
        let fit = align::<f64, 3>(source, ys, opts).unwrap();
        for a in 0..3 {
            for c in 0..3 {
                m.push(fit.scale * fit.rotation.0[a][c]);
            }
        }
        e.push(fit.rmsd);
    }
    (m, e)
}

/// The three gradients (all of the weights' too) of the fits `(c R, e)` and the loss's
/// `upstream`, each as long as its input.
fn gradients<T: Real>(
    (x, y, w): (&[T], &[T], &[T]),
    n: usize,
    (m, e): (&[T], &[T]),
    upstream: &[T],
) -> (Vec<T>, Vec<T>, Vec<T>) {
    let zeros = |len: usize| vec![T::splat(0.0); len];
    let (mut gx, mut gy, mut gw) = (zeros(x.len()), zeros(y.len()), zeros(w.len()));
    rmsd_gradient::<T, 3>(
        x,
        y,
        Some(w),
        n,
        RmsdFits {
            linear: m,
            rmsd: e,
            upstream,
            align: None,
        },
        Gradients {
            source: Some(&mut gx),
            target: Some(&mut gy),
            weights: Some(&mut gw),
        },
    )
    .unwrap();
    (gx, gy, gw)
}

#[test]
fn the_gradient_is_the_refitted_rmsds_derivative() {
    let n = 9;
    let mut s = 7;
    for opts in [
        AlignOptions::default(),
        AlignOptions {
            scale: true,
            reflection: false,
        },
        AlignOptions {
            scale: false,
            reflection: true,
        },
    ] {
        let x: Vec<f64> = (0..n * 3).map(|_| lcg(&mut s)).collect();
        let y: Vec<f64> = (0..n * 3).map(|_| 2.0 + lcg(&mut s)).collect();
        let w: Vec<f64> = (0..n).map(|_| 1.1 + lcg(&mut s)).collect();
        let (m, e) = fits(&x, &y, &w, n, 1, opts);
        let (gx, gy, gw) = gradients((&x, &y, &w), n, (&m, &e), &[1.0]);
        let h = 1e-6;
        let diff = |which: usize, k: usize| {
            let mut p = [x.clone(), y.clone(), w.clone()];
            p[which][k] += h;
            let up = rmsd(&p[0], &p[1], &p[2], opts);
            p[which][k] -= 2.0 * h;
            let down = rmsd(&p[0], &p[1], &p[2], opts);
            (up - down) / (2.0 * h)
        };
        for (which, got) in [&gx, &gy, &gw].into_iter().enumerate() {
            for (k, g) in got.iter().enumerate() {
                let fd = diff(which, k);
                assert!(
                    (g - fd).abs() < 1e-7,
                    "{opts:?} input {which}[{k}]: {g} vs {fd}"
                );
            }
        }
    }
}

/// Section 1 point by point, in the kernel's order of operations: the scalar reference
/// (each centroid `hi + lo`, the mean and for f64 inputs the mean of the points less it,
/// and a point less it `(p − hi) − lo`).
fn reference<T: Real>(
    (x, y, w): (&[T], &[T], &[T]),
    n: usize,
    (m, e): (&[T], &[T]),
    upstream: &[T],
) -> (Vec<T>, Vec<T>, Vec<T>) {
    let (mut gx, mut gy, mut gw) = (vec![], vec![], vec![]);
    for b in 0..e.len() {
        let f = |v: &[T], k: usize| v[k].to_f64();
        let total: f64 = (0..n).map(|j| f(w, b * n + j)).sum();
        // Point j summed into the j % 4-th of four sums, added pairwise.
        let mean = |v: &[T], shift: [f64; 3]| -> [f64; 3] {
            let mut sum = [[0.0; 4]; 3];
            for j in 0..n {
                for a in 0..3 {
                    sum[a][j % 4] += f(w, b * n + j) * (f(v, (b * n + j) * 3 + a) - shift[a]);
                }
            }
            sum.map(|s| ((s[0] + s[1]) + (s[2] + s[3])) / total)
        };
        let (xc, yc) = (mean(x, [0.0; 3]), mean(y, [0.0; 3]));
        // f32 inputs: the f64 mean is the centroid to well below their rounding.
        let (xl, yl) = if T::epsilon().to_f64() > 1e-10 {
            ([0.0; 3], [0.0; 3])
        } else {
            (mean(x, xc), mean(y, yc))
        };
        // ρ and e in units of a power of two near e.
        let eb = f(e, b);
        let unit = if eb > 0.0 && eb.is_finite() {
            2.0f64.powi(-(eb.log2().floor() as i32).clamp(-1000, 1000))
        } else {
            1.0
        };
        let k = if eb > 0.0 {
            f(upstream, b) / (eb * unit * total)
        } else {
            0.0
        };
        let eb = eb * unit;
        for j in 0..n {
            let p = (b * n + j) * 3;
            let kw = k * f(w, b * n + j);
            let rho: [f64; 3] = core::array::from_fn(|a| {
                let mut v = 0.0;
                for c in 0..3 {
                    v += f(m, b * 9 + a * 3 + c) * ((f(x, p + c) - xc[c]) - xl[c]);
                }
                (((f(y, p + a) - yc[a]) - yl[a]) - v) * unit
            });
            let mut norm = 0.0;
            for a in 0..3 {
                gy.push(T::splat(kw * rho[a]));
                let mut back = 0.0;
                for c in 0..3 {
                    back += f(m, b * 9 + c * 3 + a) * rho[c];
                }
                gx.push(T::splat(-kw * back));
                norm += rho[a] * rho[a];
            }
            gw.push(T::splat(0.5 * k * (norm - eb * eb) / unit));
        }
    }
    (gx, gy, gw)
}

fn every_level_is_the_reference<T: Real>(cast: impl Fn(f64) -> T) {
    // Point counts around the kernel's blocks (whole, short last block, shorter than one).
    for n in [5, 32, 37, 100] {
        let items = 4;
        let mut s = n as u64;
        let mut draw = |len: usize, shift: f64| -> Vec<T> {
            (0..len).map(|_| cast(shift + lcg(&mut s))).collect()
        };
        let (x, y, w) = (
            draw(items * n * 3, 0.0),
            draw(items * n * 3, 3.0),
            draw(items * n, 1.5),
        );
        let m = draw(items * 9, 0.0);
        let mut e = draw(items, 2.0);
        e[1] = T::splat(0.0); // an exact fit: its gradient is 0
        let up = draw(items, 0.0);
        let want = reference((&x, &y, &w), n, (&m, &e), &up);
        for level in [SimdLevel::Baseline, SimdLevel::Avx2, SimdLevel::Avx512] {
            force_simd_level(Some(level));
            let got = gradients((&x, &y, &w), n, (&m, &e), &up);
            assert!(got == want, "n = {n}, {level:?}");
        }
        force_simd_level(None);
    }
}

#[test]
fn every_simd_level_gives_the_point_by_point_formulas_bits() {
    every_level_is_the_reference::<f64>(|v| v);
    every_level_is_the_reference::<f32>(|v| v as f32);
}

#[test]
fn a_shared_input_gets_the_sum_of_the_items_gradients_on_any_thread_count() {
    // More items than one job holds, so that the sums run over several jobs.
    let (n, items) = (40, 1500);
    let mut s = 3;
    let x: Vec<f32> = (0..items * n * 3).map(|_| lcg(&mut s) as f32).collect();
    let y: Vec<f32> = (0..n * 3).map(|_| lcg(&mut s) as f32).collect();
    let w: Vec<f32> = (0..n).map(|_| 1.5 + lcg(&mut s) as f32).collect();
    let to64 = |v: &[f32]| v.iter().map(|&a| a as f64).collect::<Vec<f64>>();
    let (m, e) = fits(
        &to64(&x),
        &to64(&y),
        &to64(&w),
        n,
        items,
        AlignOptions::default(),
    );
    let to32 = |v: &[f64]| v.iter().map(|&a| a as f32).collect::<Vec<f32>>();
    let (m, e) = (to32(&m), to32(&e));
    let up: Vec<f32> = (0..items).map(|i| 1.0 + (i % 7) as f32).collect();
    let run = |threads: usize| {
        set_num_threads(threads).unwrap();
        gradients((&x, &y, &w), n, (&m, &e), &up)
    };
    let one = run(1);
    assert_eq!(one, run(2));
    assert_eq!(one, run(3));
    // The sum over the items of each item's own gradient (the target and weights repeated).
    let yy: Vec<f32> = y.iter().cycle().take(x.len()).copied().collect();
    let ww: Vec<f32> = w.iter().cycle().take(items * n).copied().collect();
    let (_, gy, gw) = gradients((&x, &yy, &ww), n, (&m, &e), &up);
    for (got, each, len) in [(&one.1, &gy, n * 3), (&one.2, &gw, n)] {
        for k in 0..len {
            let sum: f64 = (0..items).map(|b| each[b * len + k] as f64).sum();
            let scale: f64 = (0..items).map(|b| (each[b * len + k] as f64).abs()).sum();
            assert!(
                ((got[k] as f64) - sum).abs() <= 1e-6 * scale,
                "{k}: {} vs {sum}",
                got[k]
            );
        }
    }
}

#[test]
fn mis_sized_buffers_are_refused() {
    let x = [0.0f64; 12];
    let mut g = [0.0f64; 9];
    let fits = RmsdFits {
        linear: &[1.0, 0., 0., 0., 1., 0., 0., 0., 1.],
        rmsd: &[1.0],
        upstream: &[1.0],
        align: None,
    };
    let out = Gradients {
        source: Some(&mut g),
        target: None,
        weights: None,
    };
    assert!(rmsd_gradient::<f64, 3>(&x, &x, None, 4, fits, out).is_err());
}

#[test]
fn the_polar_gradient_is_the_factors_derivative() {
    use shapematch::grad::polar_gradient;
    use shapematch::{Decompose, Mat};
    let mut s = 11;
    // Random, repeated singular values (a scaled rotation), det < 0, nearly singular.
    let mut items: Vec<[[f64; 3]; 3]> = (0..4)
        .map(|_| core::array::from_fn(|_| core::array::from_fn(|_| lcg(&mut s))))
        .collect();
    items.push([[0.0, -2.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 2.0]]);
    items.push([[1.0, 0.2, 0.0], [0.1, -2.0, 0.3], [0.0, 0.4, 0.5]]);
    items.push([[1.0, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 1e-3]]);
    let a: Vec<f64> = items.iter().flatten().flatten().copied().collect();
    let g_r: Vec<f64> = (0..a.len()).map(|_| lcg(&mut s)).collect();
    let g_s: Vec<f64> = (0..a.len()).map(|_| lcg(&mut s)).collect();
    let mut out = vec![0.0; a.len()];
    polar_gradient::<f64, 3>(&a, Some(&g_r), Some(&g_s), &mut out).unwrap();
    // L = ⟨Ḡ_R, R⟩ + ⟨Ḡ_S, S⟩ by central differences of the core's polar.
    let loss = |m: &[f64], b: usize| {
        let p = Mat::<f64, 3>(core::array::from_fn(|i| {
            core::array::from_fn(|j| m[i * 3 + j])
        }))
        .polar();
        (0..9)
            .map(|k| {
                g_r[b * 9 + k] * p.rotation.0[k / 3][k % 3]
                    + g_s[b * 9 + k] * p.stretch.0[k / 3][k % 3]
            })
            .sum::<f64>()
    };
    let h = 1e-7;
    for b in 0..items.len() {
        for k in 0..9 {
            let mut m = a[b * 9..b * 9 + 9].to_vec();
            m[k] += h;
            let up = loss(&m, b);
            m[k] -= 2.0 * h;
            let fd = (up - loss(&m, b)) / (2.0 * h);
            let got = out[b * 9 + k];
            assert!(
                (got - fd).abs() < 1e-5 * (1.0 + fd.abs()),
                "item {b}[{k}]: {got} vs {fd}"
            );
        }
    }
    // NaN in, NaN out, for that matrix only.
    let mut bad = a[..18].to_vec();
    bad[9] = f64::NAN;
    let mut out = vec![0.0; 18];
    polar_gradient::<f64, 3>(&bad, Some(&g_r[..18]), None, &mut out).unwrap();
    assert!(out[..9].iter().all(|x| x.is_finite()) && out[9..].iter().all(|x| x.is_nan()));
}

#[test]
fn the_moments_are_the_centred_sums_with_shared_inputs_and_far_offsets() {
    use shapematch::grad::{moments_len, pair_moments};
    let (n, items) = (7, 3);
    let mut s = 11;
    // Far from the origin: the two-pass centroids keep H exact where one pass would not.
    let x: Vec<f64> = (0..items * n * 3).map(|_| 1e8 + lcg(&mut s)).collect();
    let y: Vec<f64> = (0..n * 3).map(|_| lcg(&mut s)).collect();
    let w: Vec<f64> = (0..n).map(|_| 1.5 + lcg(&mut s)).collect();
    let mut out = vec![0.0; items * moments_len(3)];
    pair_moments::<f64, 3>(&x, &y, Some(&w), n, &mut out).unwrap();
    for b in 0..items {
        let xs = &x[b * n * 3..][..n * 3];
        let total: f64 = w.iter().sum();
        // The reference in exact rational steps: centre on the first point (exact for these
        // magnitudes), then the plain weighted sums.
        let mean = |p: &[f64], a: usize| {
            let base = p[a];
            base + (0..n).map(|j| w[j] * (p[j * 3 + a] - base)).sum::<f64>() / total
        };
        let row = &out[b * moments_len(3)..][..moments_len(3)];
        for a in 0..3 {
            assert!((row[a] - mean(xs, a)).abs() <= 1e-7, "x̄ {b} {a}");
            assert!((row[3 + a] - mean(&y, a)).abs() <= 1e-15, "ȳ {b} {a}");
        }
        for a in 0..3 {
            for c in 0..3 {
                let (xa, yc) = (mean(xs, a), mean(&y, c));
                let h: f64 = (0..n)
                    .map(|j| w[j] * (xs[j * 3 + a] - xa) * (y[j * 3 + c] - yc))
                    .sum();
                assert!((row[6 + a * 3 + c] - h).abs() <= 1e-12, "H {b} {a}{c}");
            }
        }
        let sx: f64 = (0..n)
            .map(|j| {
                (0..3)
                    .map(|a| w[j] * (xs[j * 3 + a] - mean(xs, a)).powi(2))
                    .sum::<f64>()
            })
            .sum();
        assert!((row[15] - sx).abs() <= 1e-12 * sx, "Sx {b}");
    }
    let mut short = vec![0.0; 5];
    assert!(pair_moments::<f64, 3>(&x, &y, None, n, &mut short).is_err());
    assert!(pair_moments::<f64, 3>(&x[1..], &y, None, n, &mut out).is_err());
}

/// `L(A) = Σ σ³ + ⟨G, U Vh⟩` (gauge-invariant: the same for any choice of the factors), and its
/// analogue for eigh, `Σ λ³ + ⟨G, v vᵀ⟩` of the largest eigenvalue's vector.
fn factor_losses(a: &shapematch::Mat<f64, 3>, g: &[[f64; 3]; 3], rotations: bool) -> [f64; 2] {
    use shapematch::Decompose;
    let svd = if rotations {
        a.svd_rotations()
    } else {
        a.svd()
    };
    let polar = svd.u * svd.v.transpose();
    let eig = a.eigh();
    let top: [f64; 3] = core::array::from_fn(|i| eig.vectors.0[i][2]);
    let mut l = [0.0; 2];
    for i in 0..3 {
        l[0] += svd.s.0[i].powi(3);
        l[1] += eig.values.0[i].powi(3);
        for j in 0..3 {
            l[0] += g[i][j] * polar.0[i][j];
            l[1] += g[i][j] * top[i] * top[j];
        }
    }
    l
}

#[test]
fn the_factors_gradients_are_the_losses_derivatives() {
    use shapematch::grad::{eigh_gradient, svd_gradient, FactorGradients};
    use shapematch::{Decompose, Mat};
    let mut s = 5;
    for rotations in [false, true] {
        let entries: [[f64; 3]; 3] =
            core::array::from_fn(|_| core::array::from_fn(|_| lcg(&mut s)));
        // Symmetric in its lower triangle for eigh; the upper one is not read.
        let a = Mat(entries);
        let g: [[f64; 3]; 3] = core::array::from_fn(|_| core::array::from_fn(|_| lcg(&mut s)));
        let svd = if rotations {
            a.svd_rotations()
        } else {
            a.svd()
        };
        let flat = |m: &Mat<f64, 3>| m.0.iter().flatten().copied().collect::<Vec<f64>>();
        let (u, vh) = (flat(&svd.u), flat(&svd.v.transpose()));
        let sv = svd.s.0.to_vec();
        // ∂/∂U of ⟨G, U Vh⟩ is G Vhᵀ, ∂/∂Vh is Uᵀ G; ∂/∂σ of Σσ³ is 3σ².
        let gm = Mat(g);
        let (gu, gvh) = (flat(&(gm * svd.v)), flat(&(svd.u.transpose() * gm)));
        let gs: Vec<f64> = sv.iter().map(|x| 3.0 * x * x).collect();
        let mut out = vec![0.0; 9];
        let grads = FactorGradients {
            vectors: Some(&gu),
            values: Some(&gs),
            right: Some(&gvh),
        };
        svd_gradient::<f64, 3>((&u, &sv, &vh), grads, &mut out).unwrap();
        let eig = a.eigh();
        let (w, v) = (eig.values.0.to_vec(), flat(&eig.vectors));
        let top: [f64; 3] = core::array::from_fn(|i| eig.vectors.0[i][2]);
        // ∂/∂V of ⟨G, v vᵀ⟩ (v the last column) is (G + Gᵀ) v in that column.
        let mut gv = vec![0.0; 9];
        for i in 0..3 {
            gv[i * 3 + 2] = (0..3).map(|j| (g[i][j] + g[j][i]) * top[j]).sum();
        }
        let gw: Vec<f64> = w.iter().map(|x| 3.0 * x * x).collect();
        let mut eout = vec![0.0; 9];
        let grads = FactorGradients {
            vectors: Some(&gv),
            values: Some(&gw),
            right: None,
        };
        eigh_gradient::<f64, 3>((&w, &v), grads, &mut eout).unwrap();
        let h = 1e-6;
        for k in 0..9 {
            let (i, j) = (k / 3, k % 3);
            let mut up = a;
            up.0[i][j] += h;
            let mut down = a;
            down.0[i][j] -= h;
            let (lu, ld) = (
                factor_losses(&up, &g, rotations),
                factor_losses(&down, &g, rotations),
            );
            let fd = [(lu[0] - ld[0]) / (2.0 * h), (lu[1] - ld[1]) / (2.0 * h)];
            assert!(
                (out[k] - fd[0]).abs() < 1e-6,
                "svd {rotations} [{k}]: {} vs {}",
                out[k],
                fd[0]
            );
            assert!(
                (eout[k] - fd[1]).abs() < 1e-6,
                "eigh [{k}]: {} vs {}",
                eout[k],
                fd[1]
            );
        }
    }
}
