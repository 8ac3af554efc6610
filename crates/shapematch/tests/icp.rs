//! Registration without correspondences: known motions recovered, correspondences equal to a
//! brute-force nearest-neighbour search, an objective that never increases, starts that
//! reach a half turn, the statuses, the same bits on any thread count and at any scale, a
//! bounded schedule for a tiny cut, and progress that can stop the work.

use shapematch::icp::{
    icp, icp_with_progress, IcpOptions, Kernel, Method, Pose, Registration, Starts, Status,
};
use shapematch::{threads, Error, Mat, Target, Vector};

fn lcg(seed: &mut u64) -> f64 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (*seed >> 11) as f64 / (1u64 << 53) as f64
}

/// `n` points on a bumpy egg: no rotation maps it onto itself.
fn egg(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed;
    let mut out = Vec::with_capacity(3 * n);
    for _ in 0..n {
        let u = lcg(&mut s) * core::f64::consts::TAU;
        let z = lcg(&mut s) * 2.0 - 1.0;
        let rho = (1.0 - z * z).sqrt();
        let (x, y) = (rho * u.cos(), rho * u.sin());
        let r = 1.0 + 0.15 * (3.0 * u).sin() * z + 0.1 * x;
        out.extend([1.6 * r * x * (1.0 + 0.25 * x), r * y, 0.6 * r * z]);
    }
    out
}

/// `n` points on an asymmetric closed curve in the plane.
fn curve(n: usize) -> Vec<f64> {
    (0..n)
        .flat_map(|k| {
            let t = k as f64 / n as f64 * core::f64::consts::TAU;
            let r = 1.0 + 0.3 * (2.0 * t).cos() + 0.15 * (3.0 * t).sin();
            [1.5 * r * t.cos(), r * t.sin()]
        })
        .collect()
}

fn rotation3(axis: [f64; 3], degrees: f64) -> Mat<f64, 3> {
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let k = axis.map(|a| a / n);
    let (s, c) = degrees.to_radians().sin_cos();
    Mat(core::array::from_fn(|i| {
        core::array::from_fn(|j| {
            let cross = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
            let id = if i == j { 1.0 } else { 0.0 };
            c * id + s * cross[i][j] + (1.0 - c) * k[i] * k[j]
        })
    }))
}

fn rotation2(degrees: f64) -> Mat<f64, 2> {
    let (s, c) = degrees.to_radians().sin_cos();
    Mat([[c, -s], [s, c]])
}

fn moved<const D: usize>(p: &[f64], pose: &Pose<D>) -> Vec<f64> {
    p.chunks_exact(D)
        .flat_map(|x| {
            let v = Vector(core::array::from_fn(|a| x[a]));
            (pose.rotation * v * pose.scale + pose.translation).0
        })
        .collect()
}

/// `‖A − B‖_F = 2√2 sin(θ/2)` for rotations `θ` apart, in 2D and 3D.
fn degrees_apart<const D: usize>(a: &Mat<f64, D>, b: &Mat<f64, D>) -> f64 {
    let half = ((*a - *b).frobenius_norm() / (2.0 * 2f64.sqrt())).min(1.0);
    2.0 * half.asin().to_degrees()
}

fn pose3(degrees: f64, scale: f64) -> Pose<3> {
    Pose {
        rotation: rotation3([0.3, -1.0, 0.5], degrees),
        translation: Vector([0.4, -0.2, 1.1]),
        scale,
    }
}

fn run<const D: usize>(
    source: &[f64],
    target: &Target<D>,
    starts: Starts<'_, D>,
    opts: IcpOptions,
) -> Registration<f64, D>
where
    shapematch::icp::Tree<D>: shapematch::icp::Search<D>,
    Mat<f64, D>: shapematch::Decompose<f64, D>,
{
    icp::<f64, D>(source, target, None, starts, &opts).expect("registration runs")
}

#[test]
fn recovers_a_rigid_motion_in_3d() {
    let src = egg(2000, 1);
    for degrees in [10.0, 30.0] {
        let truth = pose3(degrees, 1.0);
        let target = Target::<3>::new(&moved(&src, &truth)).unwrap();
        // A cut beyond the start's displacements: the default (3× the spacing) creeps.
        let opts = IcpOptions {
            max_distance: Some(0.3),
            ..IcpOptions::default()
        };
        let fit = run(&src, &target, Starts::Count(1), opts);
        assert_eq!(fit.status, Status::Converged, "{degrees}°");
        assert!(degrees_apart(&fit.rotation, &truth.rotation) < 1e-6);
        assert!(fit.inlier_rmse < 1e-9 && fit.fitness == 1.0);
        assert!(fit
            .correspondences
            .iter()
            .enumerate()
            .all(|(i, &j)| j == i as i64));
    }
}

#[test]
fn recovers_a_rigid_motion_in_2d() {
    let src = curve(500);
    let truth = Pose {
        rotation: rotation2(25.0),
        translation: Vector([0.3, -0.5]),
        scale: 1.0,
    };
    let target = Target::<2>::new(&moved(&src, &truth)).unwrap();
    for method in [Method::Point, Method::Plane] {
        let mut target = Target::<2>::new(&moved(&src, &truth)).unwrap();
        target.estimate_normals().unwrap();
        let opts = IcpOptions {
            method,
            max_distance: Some(0.5),
            max_iterations: 100,
            ..IcpOptions::default()
        };
        let fit = run(&src, &target, Starts::Count(1), opts);
        assert!(fit.converged, "{method:?}");
        // Point-to-point pairs a dense curve's points with their neighbours along it, and
        // can stop where those pairs are stable, a fraction of a degree short (the search
        // along its last updates finds the way on for some samplings, not all);
        // point-to-plane slides along the curve to the exact pose.
        let limit = if method == Method::Point { 1.0 } else { 1e-6 };
        assert!(
            degrees_apart(&fit.rotation, &truth.rotation) < limit,
            "{method:?}"
        );
    }
    assert_eq!(target.len(), 500);
}

/// On 200 points of this curve, point-to-point stops at 0.17 of a 0.2 rad turn, where each
/// point's nearest partner no longer changes; the search along its last updates carries it
/// on to the exact pose, from a given start and from a guessed one.
#[test]
fn point_to_point_goes_on_past_where_its_partners_stop_changing() {
    let src: Vec<f64> = (0..200)
        .flat_map(|k| {
            let t = k as f64 / 200.0 * core::f64::consts::TAU;
            [1.5 * t.cos() * (1.0 + 0.3 * (2.0 * t).cos()), t.sin()]
        })
        .collect();
    let truth = Pose {
        rotation: rotation2(0.2f64.to_degrees()),
        translation: Vector([0.1, 0.0]),
        scale: 1.0,
    };
    let target = Target::<2>::new(&moved(&src, &truth)).unwrap();
    let opts = IcpOptions {
        max_distance: Some(0.3),
        ..IcpOptions::default()
    };
    for init in [Some(Pose::identity()), None] {
        let fit = icp::<f64, 2>(&src, &target, init, Starts::Count(1), &opts).unwrap();
        assert_eq!(fit.status, Status::Converged, "{init:?}");
        assert!(
            degrees_apart(&fit.rotation, &truth.rotation) < 1e-6,
            "{init:?}"
        );
    }
}

#[test]
fn correspondences_are_the_nearest_points_within_the_cut() {
    let src = egg(800, 2);
    let mut s = 7;
    let noisy: Vec<f64> = moved(&src, &pose3(20.0, 1.0))
        .iter()
        .map(|x| x + 0.02 * (lcg(&mut s) - 0.5))
        .collect();
    let target = Target::<3>::new(&noisy).unwrap();
    let md = 0.05;
    let opts = IcpOptions {
        max_distance: Some(md),
        max_iterations: 2,
        ..IcpOptions::default()
    };
    let fit = run(&src, &target, Starts::Count(1), opts);
    let pose = Pose {
        rotation: fit.rotation,
        translation: fit.translation,
        scale: fit.scale,
    };
    let y = moved(&src, &pose);
    let (mut pairs, mut sum) = (0, 0.0);
    for (i, &j) in fit.correspondences.iter().enumerate() {
        let d2 = |k: usize| {
            (0..3)
                .map(|a| (y[3 * i + a] - noisy[3 * k + a]).powi(2))
                .sum()
        };
        let best: f64 = (0..noisy.len() / 3).map(d2).fold(f64::INFINITY, f64::min);
        if best > md * md {
            assert_eq!(j, -1, "point {i}");
        } else {
            assert!(
                j >= 0 && d2(j as usize) <= best * (1.0 + 1e-12),
                "point {i}"
            );
            pairs += 1;
            sum += best;
        }
    }
    assert_eq!(fit.fitness, pairs as f64 / 800.0);
    assert!((fit.inlier_rmse - (sum / pairs as f64).sqrt()).abs() < 1e-12);
    // Without a kernel the objective is the mean of the squared distances cut at md.
    let objective = (sum + (800 - pairs) as f64 * md * md) / 800.0;
    assert!((fit.objective - objective).abs() <= 1e-12 * objective);
}

#[test]
fn the_objective_never_increases() {
    let src = egg(600, 3);
    let mut s = 11;
    let mut tgt = moved(&src, &pose3(35.0, 1.0));
    for x in tgt.iter_mut() {
        *x += 0.03 * (lcg(&mut s) - 0.5);
    }
    // Outliers.
    tgt.extend((0..180).map(|_| 4.0 * lcg(&mut s) - 2.0));
    let target = Target::<3>::new(&tgt).unwrap();
    for (kernel, scale) in [
        (None, false),
        (Some(Kernel::Huber), false),
        (Some(Kernel::Tukey), false),
        (None, true),
    ] {
        let mut last = f64::INFINITY;
        for k in 0..12 {
            let opts = IcpOptions {
                kernel,
                scale,
                max_distance: Some(0.3),
                max_iterations: k,
                tolerance: 0.0,
                ..IcpOptions::default()
            };
            let fit = run(&src, &target, Starts::Count(1), opts);
            assert!(
                fit.objective <= last * (1.0 + 1e-12),
                "{kernel:?} scale {scale}: {} after {} steps, {last} before",
                fit.objective,
                fit.iterations
            );
            last = fit.objective;
        }
    }
}

#[test]
fn starts_reach_a_half_turn() {
    let src = egg(1500, 4);
    let truth = pose3(179.0, 1.0);
    let target = Target::<3>::new(&moved(&src, &truth)).unwrap();
    let one = run(&src, &target, Starts::Count(1), IcpOptions::default());
    assert!(degrees_apart(&one.rotation, &truth.rotation) > 1.0);
    let opts = IcpOptions {
        max_iterations: 60,
        ..IcpOptions::default()
    };
    let many = run(&src, &target, Starts::Count(12), opts);
    assert!(degrees_apart(&many.rotation, &truth.rotation) < 1e-6);
    assert!(many.start > 0 && many.objective < 1e-18);
    assert_eq!(many.status, Status::Converged);
}

#[test]
fn given_rotations_are_the_starts() {
    let src = egg(1000, 5);
    let truth = pose3(150.0, 1.0);
    let target = Target::<3>::new(&moved(&src, &truth)).unwrap();
    let rotations = [Mat::identity(), rotation3([0.3, -1.0, 0.5], 140.0)];
    let fit = run(
        &src,
        &target,
        Starts::Rotations(&rotations),
        IcpOptions::default(),
    );
    assert_eq!(fit.start, 1);
    assert!(degrees_apart(&fit.rotation, &truth.rotation) < 1e-6);
}

/// A box of points with three different sides maps onto itself under a half turn about each
/// axis: the principal-axes starts find all four poses, equally good.
#[test]
fn a_symmetric_shape_is_ambiguous() {
    let mut src = Vec::new();
    for i in 0..9 {
        for j in 0..6 {
            for k in 0..3 {
                src.extend([i as f64 * 0.5, j as f64 * 0.5, k as f64 * 0.5]);
            }
        }
    }
    let target = Target::<3>::new(&moved(&src, &pose3(10.0, 1.0))).unwrap();
    let fit = run(&src, &target, Starts::Count(5), IcpOptions::default());
    assert_eq!(fit.status, Status::Ambiguous);
    assert!(fit.converged && fit.objective < 1e-20);
}

#[test]
fn disjoint_sets_have_no_overlap() {
    let src = egg(300, 6);
    let far = moved(
        &src,
        &Pose {
            translation: Vector([50.0, 0.0, 0.0]),
            ..Pose::identity()
        },
    );
    let target = Target::<3>::new(&far).unwrap();
    let opts = IcpOptions {
        max_distance: Some(0.5),
        ..IcpOptions::default()
    };
    let fit = icp::<f64, 3>(
        &src,
        &target,
        Some(Pose::identity()),
        Starts::Count(1),
        &opts,
    )
    .unwrap();
    assert_eq!(fit.status, Status::NoOverlap);
    assert!(!fit.converged && fit.iterations == 0 && fit.fitness == 0.0);
    assert!(fit.rmsd.is_nan() && fit.inlier_rmse.is_nan());
    assert!(fit.correspondences.iter().all(|&j| j == -1));
}

#[test]
fn scale_from_a_fifth_to_five_times() {
    let src = egg(1500, 7);
    for c in [0.2, 5.0] {
        let truth = pose3(10.0, c);
        let target = Target::<3>::new(&moved(&src, &truth)).unwrap();
        let opts = IcpOptions {
            scale: true,
            max_iterations: 60,
            ..IcpOptions::default()
        };
        let fit = run(&src, &target, Starts::Count(1), opts);
        assert!((fit.scale / c - 1.0).abs() < 1e-9, "{c}: {}", fit.scale);
        assert!(degrees_apart(&fit.rotation, &truth.rotation) < 1e-6);
    }
}

#[test]
fn point_to_plane_recovers_a_rigid_motion() {
    let src = egg(3000, 8);
    let truth = pose3(20.0, 1.0);
    // A different sampling of the same surface: point-to-plane's home ground.
    let mut target = Target::<3>::new(&moved(&egg(6000, 9), &truth)).unwrap();
    target.estimate_normals().unwrap();
    let fit = |method| {
        let opts = IcpOptions {
            method,
            max_distance: Some(0.3),
            max_iterations: 100,
            ..IcpOptions::default()
        };
        run(&src, &target, Starts::Count(1), opts)
    };
    let (plane, point) = (fit(Method::Plane), fit(Method::Point));
    assert!(plane.converged && plane.iterations < point.iterations);
    let error = |f: &Registration<f64, 3>| degrees_apart(&f.rotation, &truth.rotation);
    assert!(error(&plane) < 0.05 && error(&plane) < error(&point));
}

#[test]
fn normals_of_a_sphere_are_radial() {
    let n = 3000;
    let golden = core::f64::consts::PI * (3.0 - 5f64.sqrt());
    let pts: Vec<f64> = (0..n)
        .flat_map(|k| {
            let z = 1.0 - 2.0 * (k as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let t = golden * k as f64;
            [r * t.cos(), r * t.sin(), z]
        })
        .collect();
    let mut target = Target::<3>::new(&pts).unwrap();
    target.estimate_normals().unwrap();
    // Through the plane method: a sphere's tangent planes make every pure rotation free, so
    // a rotated start stays where it is, while a translation is corrected.
    let opts = IcpOptions {
        method: Method::Plane,
        max_distance: Some(0.5),
        max_iterations: 100,
        ..IcpOptions::default()
    };
    let shift = Pose {
        translation: Vector([0.05, -0.03, 0.02]),
        ..Pose::identity()
    };
    let fit = icp::<f64, 3>(&pts, &target, Some(shift), Starts::Count(1), &opts).unwrap();
    assert!(fit.translation.norm() < 2e-3, "{:?}", fit.translation);
}

#[test]
fn median_spacing_of_a_grid_is_its_step() {
    let pts: Vec<f64> = (0..400)
        .flat_map(|k| [(k % 20) as f64 * 0.25, (k / 20) as f64 * 0.25])
        .collect();
    let target = Target::<2>::new(&pts).unwrap();
    assert_eq!(target.median_spacing(), Some(0.25));
    let fit = run(&pts, &target, Starts::Count(1), IcpOptions::default());
    assert_eq!(fit.max_distance, 0.75);
}

#[test]
fn same_bits_on_any_thread_count() {
    let src = egg(5000, 10);
    let mut target = Target::<3>::new(&moved(&egg(4000, 11), &pose3(60.0, 1.0))).unwrap();
    target.estimate_normals().unwrap();
    let fits = |threads: usize| {
        threads::set_num_threads(threads).unwrap();
        [Method::Point, Method::Plane].map(|method| {
            let opts = IcpOptions {
                method,
                kernel: Some(Kernel::Huber),
                ..IcpOptions::default()
            };
            run(&src, &target, Starts::Count(6), opts)
        })
    };
    let one = fits(1);
    for t in [2, 3] {
        assert_eq!(fits(t), one, "{t} threads");
    }
}

#[test]
fn float32_input_gives_float32_results() {
    let src = egg(1000, 12);
    let truth = pose3(15.0, 1.0);
    let tgt32: Vec<f32> = moved(&src, &truth).iter().map(|&x| x as f32).collect();
    let src32: Vec<f32> = src.iter().map(|&x| x as f32).collect();
    let target = Target::<3>::new(&tgt32).unwrap();
    let fit = icp::<f32, 3>(
        &src32,
        &target,
        None,
        Starts::Count(1),
        &IcpOptions::default(),
    )
    .unwrap();
    let r = Mat(fit.rotation.0.map(|row| row.map(f64::from)));
    assert!(degrees_apart(&r, &truth.rotation) < 1e-3);
}

#[test]
fn refuses_bad_inputs() {
    let src = egg(50, 13);
    let target = Target::<3>::new(&src).unwrap();
    let go = |s: &[f64], opts: IcpOptions, starts: Starts<'_, 3>| {
        icp::<f64, 3>(s, &target, None, starts, &opts).unwrap_err()
    };
    let d = IcpOptions::default();
    assert_eq!(go(&[], d, Starts::Count(1)), Error::NoPoints);
    let mut bad = src.clone();
    bad[7] = f64::NAN;
    assert!(matches!(
        go(&bad, d, Starts::Count(1)),
        Error::NonFinite { point: 2, .. }
    ));
    let name = |e: Error| match e {
        Error::InvalidParameter { name, .. } => name,
        other => panic!("{other:?}"),
    };
    let plane = IcpOptions {
        method: Method::Plane,
        ..d
    };
    assert_eq!(name(go(&src, plane, Starts::Count(1))), "normals");
    let scaled = IcpOptions {
        scale: true,
        ..plane
    };
    assert_eq!(name(go(&src, scaled, Starts::Count(1))), "scale");
    let md = IcpOptions {
        max_distance: Some(0.0),
        ..d
    };
    assert_eq!(name(go(&src, md, Starts::Count(1))), "max_distance");
    assert_eq!(name(go(&src, d, Starts::Count(0))), "starts");
    assert_eq!(name(go(&src, d, Starts::Rotations(&[]))), "starts");
    assert!(Target::<3>::new(&[1.0, 2.0]).is_err());
    let same = Target::<3>::new(&[1.0; 30]).unwrap();
    let e = icp::<f64, 3>(&src, &same, None, Starts::Count(1), &d).unwrap_err();
    assert_eq!(name(e), "max_distance");
}

/// The points times a power of two register to the same rotation bit for bit, with the
/// translation, the cut and the residuals times that power (and the objective its square),
/// from far below to far above the range where squared distances fit in f64.
#[test]
fn same_bits_at_any_scale() {
    let src = egg(1500, 31);
    let tgt = moved(&egg(1500, 32), &pose3(20.0, 1.0));
    let opts = IcpOptions {
        method: Method::Plane,
        ..IcpOptions::default()
    };
    let fit = |k: i32| {
        let f = 2f64.powi(k);
        let scaled = |p: &[f64]| p.iter().map(|x| x * f).collect::<Vec<_>>();
        let mut target = Target::<3>::new(&scaled(&tgt)).unwrap();
        target.estimate_normals().unwrap();
        (f, run(&scaled(&src), &target, Starts::Count(3), opts))
    };
    let (_, base) = fit(0);
    assert!(base.fitness > 0.9, "{base:?}");
    for k in [-1000, -560, -300, 300, 560, 1000] {
        let (f, got) = fit(k);
        assert_eq!(got.rotation, base.rotation, "2^{k}");
        assert_eq!(got.translation, base.translation * f, "2^{k}");
        assert_eq!(got.max_distance, base.max_distance * f, "2^{k}");
        assert_eq!(got.rmsd, base.rmsd * f, "2^{k}");
        assert_eq!(got.objective, base.objective * f * f, "2^{k}");
        assert_eq!(
            (
                got.iterations,
                got.coarse_iterations,
                got.status,
                got.correspondences
            ),
            (
                base.iterations,
                base.coarse_iterations,
                base.status,
                base.correspondences.clone()
            )
        );
    }
}

/// A cut whose square underflows: only coincident points pair, and the coarse schedule
/// from a guessed start stays bounded (24 cuts of at most 10 updates).
#[test]
fn a_tiny_cut_ends() {
    let src = egg(1000, 33);
    let target = Target::<3>::new(&moved(&src, &pose3(0.0, 1.0))).unwrap();
    for md in [1e-150, 1e-170, f64::MIN_POSITIVE] {
        let opts = IcpOptions {
            max_distance: Some(md),
            ..IcpOptions::default()
        };
        let fit = run(&src, &target, Starts::Count(4), opts);
        assert!(
            fit.coarse_iterations <= 240,
            "{md}: {}",
            fit.coarse_iterations
        );
        assert!(fit.iterations <= opts.max_iterations);
        assert_eq!(fit.max_distance, md);
    }
}

/// Every start's end is reported, and `false` from the callback stops the registration.
#[test]
fn progress_reports_the_starts_and_stops_them() {
    let src = egg(400, 34);
    let target = Target::<3>::new(&moved(&src, &pose3(30.0, 1.0))).unwrap();
    let opts = IcpOptions::default();
    let mut ended = Vec::new();
    let fit = icp_with_progress::<f64, 3>(&src, &target, None, Starts::Count(50), &opts, |k| {
        ended.push(k);
        true
    })
    .unwrap();
    assert_eq!(ended.iter().sum::<usize>(), 50);
    assert_eq!(fit, run(&src, &target, Starts::Count(50), opts));
    let mut calls = 0;
    let stopped =
        icp_with_progress::<f64, 3>(&src, &target, None, Starts::Count(10_000), &opts, |_| {
            calls += 1;
            false
        });
    assert_eq!(stopped.unwrap_err(), Error::Interrupted);
    assert_eq!(calls, 1);
}

/// A count of starts that cannot be held is refused for want of memory, before any work.
#[test]
fn starts_beyond_memory_are_refused() {
    let src = egg(100, 35);
    let target = Target::<3>::new(&src).unwrap();
    let got = icp::<f64, 3>(
        &src,
        &target,
        None,
        Starts::Count(usize::MAX / 2),
        &IcpOptions::default(),
    );
    assert!(matches!(got, Err(Error::OutOfMemory { .. })), "{got:?}");
}
