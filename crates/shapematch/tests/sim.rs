//! The physics is the specification: conservation, exact goals, stability, recovery,
//! plasticity limits, exact reproduction of imposed deformations.

use shapematch::sim::{
    grid_clusters, BodyDesc, Mode, Plasticity, RotationMethod, SimError, World, WorldParams,
};
use shapematch::{Decompose, Mat, Points, Vector};

fn lcg(seed: &mut u64) -> f64 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

fn block3(n: usize, spacing: f64) -> Vec<[f64; 3]> {
    let mut p = Vec::new();
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                p.push([i as f64 * spacing, j as f64 * spacing, k as f64 * spacing]);
            }
        }
    }
    p
}

fn block2(n: usize, m: usize) -> Vec<[f64; 2]> {
    (0..n)
        .flat_map(|i| (0..m).map(move |j| [i as f64 * 0.1, j as f64 * 0.1]))
        .collect()
}

/// The best rigid fit of the rest shape onto the current positions.
fn fit_to_rest(rest: &[[f64; 3]], x: &[Vector<f64, 3>]) -> shapematch::Alignment<f64, 3> {
    let current: Vec<f64> = x.iter().flat_map(|v| v.0).collect();
    let rest = Points {
        coords: rest.as_flattened(),
        weights: None,
    };
    shapematch::align::<f64, 3>(rest, &current, Default::default()).unwrap()
}

const MODES: [Mode; 3] = [
    Mode::Rigid,
    Mode::Linear { beta: 0.5 },
    Mode::Quadratic { beta: 0.5 },
];

fn random_body<const D: usize>(
    pos: Vec<[f64; D]>,
    mode: Mode,
    clusters: bool,
    seed: u64,
) -> BodyDesc<D> {
    let mut s = seed;
    let n = pos.len();
    let mut b = BodyDesc::new(pos.clone());
    b.velocities = (0..n)
        .map(|_| core::array::from_fn(|_| lcg(&mut s)))
        .collect();
    b.masses = (0..n).map(|_| 1.0 + 0.5 * lcg(&mut s)).collect();
    b.mode = mode;
    b.stiffness = 0.7;
    if clusters {
        b.clusters = grid_clusters(&pos, 0.15).unwrap();
        assert!(b.clusters.len() > 1);
    }
    b
}

fn conservation<const D: usize>(
    pos: Vec<[f64; D]>,
    rotation: RotationMethod,
    damping: f64,
) -> (f64, f64)
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let mut worst: (f64, f64) = (0.0, 0.0);
    for mode in MODES {
        for clusters in [false, true] {
            let mut b = random_body(pos.clone(), mode, clusters, 42);
            b.rotation = rotation;
            b.damping = damping;
            let mut w = World::<D>::new(WorldParams::default()).unwrap();
            w.add_body(b).unwrap();
            let h = 1.0 / 60.0;
            let m0 = w.metrics(h).unwrap();
            let scale_p: f64 = (0..w.len())
                .map(|i| w.masses()[i] * w.velocities()[i].norm())
                .sum();
            let scale_l: f64 = (0..w.len())
                .map(|i| w.masses()[i] * w.positions()[i].norm() * w.velocities()[i].norm())
                .sum();
            for _ in 0..1000 {
                w.step(h).unwrap();
            }
            let m1 = w.metrics(h).unwrap();
            let dp = (0..D)
                .map(|k| (m1.linear_momentum[k] - m0.linear_momentum[k]).abs())
                .fold(0.0, f64::max);
            let dl = (0..3)
                .map(|k| (m1.angular_momentum[k] - m0.angular_momentum[k]).abs())
                .fold(0.0, f64::max);
            worst.0 = worst.0.max(dp / scale_p);
            worst.1 = worst.1.max(dl / scale_l);
        }
    }
    worst
}

#[test]
fn momentum_is_conserved_exactly_with_polar() {
    // Damping (Müller et al. 2007, §3.5) only removes velocity departing from rigid motion.
    for damping in [0.0, 0.1] {
        let (p3, l3) = conservation::<3>(block3(4, 0.1), RotationMethod::Polar, damping);
        let (p2, l2) = conservation::<2>(block2(5, 4), RotationMethod::Polar, damping);
        for (dp, dl) in [(p3, l3), (p2, l2)] {
            assert!(
                dp <= 1e-10,
                "linear momentum drift {dp:e} (damping {damping})"
            );
            assert!(
                dl <= 1e-10,
                "angular momentum drift {dl:e} (damping {damping})"
            );
        }
    }
}

#[test]
fn damping_brings_a_spinning_body_to_rigid_rotation() {
    // A deformed body spinning freely: damping removes the deformation's motion, not the
    // spin, so it ends turning rigidly with its angular momentum and no kinetic energy
    // beyond that of the rigid rotation, L²/(2I).
    let rest = block3(3, 0.1);
    let mut b = random_body(rest, Mode::Linear { beta: 0.5 }, true, 7);
    b.damping = 0.2;
    let mut w = World::<3>::new(WorldParams::default()).unwrap();
    w.add_body(b).unwrap();
    let l0 = w.metrics(0.01).unwrap().angular_momentum;
    for _ in 0..3000 {
        w.step(0.01).unwrap();
    }
    let m = w.metrics(0.01).unwrap();
    let n = w.len() as f64;
    let (x, v, masses) = (w.positions(), w.velocities(), w.masses());
    let total: f64 = masses.iter().sum();
    let xc = x
        .iter()
        .zip(masses)
        .fold(Vector::zero(), |a, (p, &mi)| a + *p * mi)
        / total;
    let vc = v
        .iter()
        .zip(masses)
        .fold(Vector::zero(), |a, (p, &mi)| a + *p * mi)
        / total;
    // Inertia about the centre and angular momentum about it.
    let mut inertia = Mat::<f64, 3>::zero();
    let mut l = Vector::<f64, 3>::zero();
    for i in 0..w.len() {
        let (r, u) = (x[i] - xc, v[i] - vc);
        inertia = inertia + (Mat::identity() * r.norm_squared() - r.outer(r)) * masses[i];
        l = l + Vector([
            r[1] * u[2] - r[2] * u[1],
            r[2] * u[0] - r[0] * u[2],
            r[0] * u[1] - r[1] * u[0],
        ]) * masses[i];
    }
    let omega = inertia.inverse_or_zero() * l;
    let rigid_ke = 0.5 * total * vc.norm_squared() + 0.5 * omega.dot(l);
    // What is left beyond the rigid rotation is the steady stretch of spinning.
    assert!(
        (m.kinetic - rigid_ke).abs() <= 1e-3 * rigid_ke,
        "kinetic {} against rigid {rigid_ke}",
        m.kinetic
    );
    for k in 0..3 {
        assert!((m.angular_momentum[k] - l0[k]).abs() <= 1e-10 * n);
    }
    assert!(rigid_ke > 1e-3, "the spin was damped too: {rigid_ke}");
}

#[test]
fn warm_started_rotation_drift_is_small() {
    // Iterative extraction is not exactly the polar rotation, so A_pq Rᵀ is only nearly
    // symmetric: angular momentum drifts; linear momentum stays exact.
    let (dp, dl) = conservation::<3>(
        block3(4, 0.1),
        RotationMethod::WarmStart { iterations: 10 },
        0.0,
    );
    eprintln!("warm start drift over 1000 steps: linear {dp:e}, angular {dl:e}");
    assert!(dp <= 1e-10);
    // Measured 7.5e-3 (grid clusters, rigid) with 10 iterations from the last rotation.
    assert!(dl <= 2e-2, "angular momentum drift {dl:e}");
}

#[test]
fn alpha_one_rigid_reaches_goal_in_one_step() {
    let rest = block3(3, 0.2);
    let mut w = World::<3>::new(WorldParams::default()).unwrap();
    w.add_body(BodyDesc::new(rest.clone())).unwrap();
    let mut s = 3;
    for p in w.positions_mut() {
        *p = *p + Vector(core::array::from_fn(|_| 0.05 * lcg(&mut s)));
    }
    let goals = w.goal_positions(0.01).unwrap();
    w.step(0.01).unwrap();
    for (x, g) in w.positions().iter().zip(&goals) {
        assert!((*x - *g).norm() < 1e-14);
    }
    // The goal is a rigid copy of the rest shape.
    let fit = fit_to_rest(&rest, w.positions());
    assert!(fit.rmsd < 1e-13);
}

fn energy_bounded<const D: usize>(pos: Vec<[f64; D]>, mode: Mode, h: f64)
where
    Mat<f64, D>: Decompose<f64, D>,
{
    let mut b = BodyDesc::new(pos.clone());
    b.mode = mode;
    b.stiffness = 0.8;
    if !matches!(mode, Mode::Rigid) {
        b.clusters = grid_clusters(&pos, 0.15).unwrap();
    }
    let mut w = World::<D>::new(WorldParams::default()).unwrap();
    w.add_body(b).unwrap();
    // Displacements of ±1000 against a body 0.2–0.3 across.
    let mut s = 9;
    for p in w.positions_mut() {
        *p = Vector(core::array::from_fn(|_| 1000.0 * lcg(&mut s)));
    }
    let (mut first, mut later) = (0.0f64, 0.0f64);
    for step in 0..10_000 {
        w.step(h).unwrap();
        let m = w.metrics(h).unwrap();
        let e = m.kinetic + m.potential;
        assert!(e.is_finite(), "NaN at step {step}");
        if step < 5000 {
            first = first.max(e)
        } else {
            later = later.max(e)
        }
    }
    assert!(
        later <= 1.01 * first,
        "energy grew: {later:e} > 1.01 × {first:e} (h = {h}, {mode:?})"
    );
}

#[test]
fn unconditionally_stable() {
    for h in [1.0 / 240.0, 1.0 / 30.0, 1.0] {
        for mode in MODES {
            energy_bounded::<2>(block2(4, 4), mode, h);
            energy_bounded::<3>(block3(3, 0.1), mode, h);
        }
    }
}

#[test]
fn inverted_bodies_recover() {
    for mode in [Mode::Rigid, Mode::Linear { beta: 0.3 }] {
        let rest = block3(3, 0.1);
        let mut b = BodyDesc::new(rest.clone());
        b.mode = mode;
        b.stiffness = 0.5;
        let mut w = World::<3>::new(WorldParams::default()).unwrap();
        w.add_body(b).unwrap();
        // Mirror through the x = 0.1 plane: the body is inside out.
        for p in w.positions_mut() {
            p[0] = 0.2 - p[0];
        }
        for _ in 0..1000 {
            w.step(0.01).unwrap();
            for v in w.velocities_mut() {
                *v = *v * 0.98; // damping, so that it settles
            }
        }
        let fit = fit_to_rest(&rest, w.positions());
        assert!(
            fit.rmsd < 1e-3,
            "{mode:?}: rmsd to the rest shape {}",
            fit.rmsd
        );
        assert!(fit.rotation.determinant() > 0.0);
    }
    // Flattened onto a plane (rank-deficient A_pq) also recovers.
    let rest = block3(3, 0.1);
    let mut w = World::<3>::new(WorldParams::default()).unwrap();
    let mut b = BodyDesc::new(rest.clone());
    b.stiffness = 0.5;
    w.add_body(b).unwrap();
    for p in w.positions_mut() {
        p[2] = 0.0;
    }
    for _ in 0..400 {
        w.step(0.01).unwrap();
        for v in w.velocities_mut() {
            *v = *v * 0.98;
        }
    }
    let fit = fit_to_rest(&rest, w.positions());
    assert!(fit.rmsd < 1e-3, "flattened: {}", fit.rmsd);
}

#[test]
fn plasticity_persists_within_limits() {
    let rest = block3(3, 0.1);
    let plastic = Plasticity {
        yield_limit: 0.05,
        creep: 20.0,
        max: 0.3,
    };
    let mut b = BodyDesc::new(rest.clone());
    b.mode = Mode::Linear { beta: 0.8 };
    b.stiffness = 0.3;
    b.plasticity = Some(plastic);
    let mut w = World::<3>::new(WorldParams::default()).unwrap();
    w.add_body(b).unwrap();
    let check = |w: &World<3>| {
        for sp in w.plastic_deformations().unwrap() {
            assert!(
                (sp.determinant() - 1.0).abs() < 1e-9,
                "det S_p = {}",
                sp.determinant()
            );
            let e = (sp - Mat::identity()).symmetric_part().eigh();
            let dev = e.values.0.iter().map(|l| l.abs()).fold(0.0, f64::max);
            assert!(dev <= plastic.max + 1e-9, "‖S_p − I‖ = {dev}");
        }
    };
    // Hold the body squashed to 70 % of its height for a while, then release it.
    let squashed: Vec<Vector<f64, 3>> = rest
        .iter()
        .map(|p| Vector([p[0], 0.7 * p[1], p[2]]))
        .collect();
    for _ in 0..100 {
        w.positions_mut().copy_from_slice(&squashed);
        w.velocities_mut()
            .iter_mut()
            .for_each(|v| *v = Vector::zero());
        w.step(0.01).unwrap();
        check(&w);
    }
    for _ in 0..600 {
        w.step(0.01).unwrap();
        for v in w.velocities_mut() {
            *v = *v * 0.97;
        }
        check(&w);
    }
    let x: Vec<f64> = w.positions().iter().flat_map(|v| v.0).collect();
    let height = |c: &[f64]| {
        let ys: Vec<f64> = c.chunks(3).map(|p| p[1]).collect();
        ys.iter().cloned().fold(f64::MIN, f64::max) - ys.iter().cloned().fold(f64::MAX, f64::min)
    };
    let h_rest = height(&rest.concat());
    assert!(
        height(&x) < 0.95 * h_rest,
        "deformation did not persist: {} vs {h_rest}",
        height(&x)
    );
}

#[test]
fn beta_one_reproduces_imposed_deformations() {
    // Linear: an F that keeps the rest shape's size, Σ ‖F qᵢ‖² = Σ ‖qᵢ‖² (unit masses, q
    // about the centroid), is a goal exactly.
    let rest = block3(3, 0.1);
    let f0: Mat<f64, 3> = Mat([[1.2, 0.1, 0.0], [0.0, 0.7, 0.2], [0.0, 0.0, 1.0]]);
    let c = Vector([0.1; 3]);
    let size = |m: Mat<f64, 3>| -> f64 {
        rest.iter()
            .map(|p| (m * (Vector(*p) - c)).norm_squared())
            .sum()
    };
    let f = f0 * (size(Mat::identity()) / size(f0)).sqrt();
    let mut b = BodyDesc::new(rest.clone());
    b.mode = Mode::Linear { beta: 1.0 };
    let mut w = World::<3>::new(WorldParams::default()).unwrap();
    w.add_body(b).unwrap();
    for p in w.positions_mut() {
        *p = f * *p + Vector([1.0, 2.0, 3.0]);
    }
    let before: Vec<_> = w.positions().to_vec();
    let goals = w.goal_positions(0.01).unwrap();
    for (g, x) in goals.iter().zip(&before) {
        assert!(
            (*g - *x).norm() < 1e-13,
            "linear goal off by {}",
            (*g - *x).norm()
        );
    }
    // Quadratic: x = L q + Q (q², cross terms) is a goal exactly.
    let mut b = BodyDesc::new(rest.clone());
    b.mode = Mode::Quadratic { beta: 1.0 };
    let mut w = World::<3>::new(WorldParams::default()).unwrap();
    w.add_body(b).unwrap();
    for p in w.positions_mut() {
        let [x, y, z] = p.0;
        *p = Vector([
            x + 0.8 * y * y + 0.1 * x * z,
            y - 0.5 * x * x,
            z + 0.3 * x * y,
        ]);
    }
    let before: Vec<_> = w.positions().to_vec();
    let goals = w.goal_positions(0.01).unwrap();
    for (g, x) in goals.iter().zip(&before) {
        assert!(
            (*g - *x).norm() < 1e-12,
            "quadratic goal off by {}",
            (*g - *x).norm()
        );
    }
}

#[test]
fn world_features_behave() {
    let p = WorldParams::<2> {
        gravity: [0.0, -9.81],
        ground: Some(0.0),
        friction: 0.5,
        ..Default::default()
    };
    let mut w = World::<2>::new(p).unwrap();
    let mut b = BodyDesc::new(block2(3, 3).iter().map(|q| [q[0], q[1] + 1.0]).collect());
    b.stiffness = 0.5;
    w.add_body(b).unwrap();
    let mut other = BodyDesc::new(
        block2(3, 3)
            .iter()
            .map(|q| [q[0] + 0.05, q[1] + 2.0])
            .collect(),
    );
    other.stiffness = 0.5;
    w.add_body(other).unwrap();
    let mut p = w.params().clone();
    p.contact_radius = Some(0.04);
    w.set_params(p).unwrap();
    w.set_pinned(0, true);
    let pinned_at = w.positions()[0];
    for _ in 0..300 {
        w.step(1.0 / 120.0).unwrap();
    }
    assert_eq!(w.positions()[0], pinned_at);
    assert!(
        w.positions().iter().all(|x| x[1] >= 0.0),
        "a particle went through the ground"
    );
    // Contacts keep the two bodies apart: no pair of particles of different bodies closer
    // than a fraction of the contact distance.
    let (a0, n) = w.body_range(0);
    let (b0, m) = w.body_range(1);
    let mut closest = f64::MAX;
    for i in a0..a0 + n {
        for j in b0..b0 + m {
            closest = closest.min((w.positions()[i] - w.positions()[j]).norm());
        }
    }
    assert!(closest > 0.04, "bodies interpenetrate: {closest}");
    let err = World::<2>::new(WorldParams::default())
        .unwrap()
        .add_body(BodyDesc::new(vec![]))
        .unwrap_err();
    assert!(err.to_string().contains("no particles"));
}

#[test]
fn warm_started_rotation_is_scale_free() {
    // A body turned by 90° about z: the warm-started goals (from the identity) scale with
    // the body, whatever its size and particle mass, and match the exact polar goals.
    let goals = |size: f64, mass: f64, rotation: RotationMethod| {
        let rest: Vec<[f64; 3]> = block3(3, 0.1).iter().map(|p| p.map(|c| c * size)).collect();
        let mut b = BodyDesc::new(rest);
        b.masses = vec![mass; 27];
        b.rotation = rotation;
        let mut w = World::<3>::new(WorldParams::default()).unwrap();
        w.add_body(b).unwrap();
        for p in w.positions_mut() {
            *p = Vector([-p[1], p[0], p[2]]);
        }
        let g = w.goal_positions(0.01).unwrap();
        g.iter().map(|v| *v * (1.0 / size)).collect::<Vec<_>>()
    };
    let warm = RotationMethod::WarmStart { iterations: 10 };
    let off = |a: &[Vector<f64, 3>], b: &[Vector<f64, 3>]| {
        a.iter()
            .zip(b)
            .map(|(p, q)| (*p - *q).norm())
            .fold(0.0, f64::max)
    };
    let unit = goals(1.0, 1.0, warm);
    // Ten iterations from the identity converge to a few 1e-6 of the exact rotation.
    let exact = off(&unit, &goals(1.0, 1.0, RotationMethod::Polar));
    assert!(exact < 1e-5, "warm start off the polar goals by {exact:e}");
    for (size, mass) in [(1e-3, 1e-6), (1e-6, 1.0), (1e3, 1e3)] {
        let d = off(&goals(size, mass, warm), &unit);
        assert!(
            d < 1e-12,
            "size {size}, mass {mass}: goals differ by {d:e} × size"
        );
    }
}

#[test]
fn plastic_flow_stays_finite_for_large_h_creep() {
    // h·c_creep = 7 and 10 with a body squashed in two axes: the flow per step is limited to
    // the whole elastic stretch, so S_p stays finite, det S_p = 1, within c_max.
    for (h, creep) in [(1.0, 7.0), (1.0 / 60.0, 600.0)] {
        let rest = block3(3, 0.1);
        let mut b = BodyDesc::new(rest.clone());
        b.mode = Mode::Linear { beta: 0.5 };
        b.stiffness = 0.5;
        b.plasticity = Some(Plasticity {
            yield_limit: 0.01,
            creep,
            max: 0.5,
        });
        let mut w = World::<3>::new(WorldParams::default()).unwrap();
        w.add_body(b).unwrap();
        for p in w.positions_mut() {
            *p = Vector([0.4 * p[0], 0.3 * p[1], p[2]]);
        }
        for _ in 0..50 {
            w.step(h).unwrap();
            assert!(w
                .positions()
                .iter()
                .all(|p| p.0.iter().all(|c| c.is_finite())));
            for sp in w.plastic_deformations().unwrap() {
                assert!((sp.determinant() - 1.0).abs() < 1e-9, "det S_p {sp:?}");
                let e = (sp - Mat::identity()).symmetric_part().eigh();
                let dev = e.values.0.iter().map(|l| l.abs()).fold(0.0, f64::max);
                assert!(dev <= 0.5 + 1e-9, "‖S_p − I‖ = {dev}");
            }
        }
    }
}

#[test]
fn bad_parameters_are_refused_by_name() {
    // The simulator's own error, and the crate's it becomes: the same variant and message.
    let name_of = |e: SimError| {
        let core: shapematch::Error = e.clone().into();
        assert_eq!(core.to_string(), e.to_string());
        match (e, core) {
            (
                SimError::InvalidParameter { name, reason },
                shapematch::Error::InvalidParameter { name: n, reason: r },
            ) if (n.as_str(), r.as_str()) == (name.as_str(), reason.as_str()) => name,
            other => panic!("{other:?}"),
        }
    };
    let ok = WorldParams::<2>::default();
    let cases: Vec<(WorldParams<2>, &str)> = vec![
        (
            WorldParams {
                gravity: [0.0, f64::NAN],
                ..ok.clone()
            },
            "gravity",
        ),
        (
            WorldParams {
                ground: Some(f64::NAN),
                ..ok.clone()
            },
            "ground",
        ),
        (
            WorldParams {
                contact_radius: Some(f64::INFINITY),
                ..ok.clone()
            },
            "contact_radius",
        ),
        (
            WorldParams {
                contact_radius: Some(1e308),
                ..ok.clone()
            },
            "contact_radius",
        ),
        (
            WorldParams {
                contact_radius: Some(0.0),
                ..ok.clone()
            },
            "contact_radius",
        ),
        (
            WorldParams {
                restitution: f64::NAN,
                ..ok.clone()
            },
            "restitution",
        ),
        (
            WorldParams {
                friction: 1.5,
                ..ok.clone()
            },
            "friction",
        ),
        (
            WorldParams {
                walls: Some(([0.0, 1.0], [1.0, 1.0])),
                ..ok.clone()
            },
            "walls",
        ),
    ];
    for (p, name) in cases {
        assert_eq!(name_of(World::new(p.clone()).err().unwrap()), name, "{p:?}");
        let mut w = World::new(ok.clone()).unwrap();
        assert_eq!(name_of(w.set_params(p).unwrap_err()), name);
        assert_eq!(w.params(), &ok);
    }
    let mut w = World::new(ok).unwrap();
    w.add_body(BodyDesc::new(block2(2, 2))).unwrap();
    let before = w.positions().to_vec();
    for h in [0.0, -1.0, 1e-310, f64::NAN, f64::INFINITY] {
        assert_eq!(name_of(w.step(h).unwrap_err()), "h");
    }
    assert_eq!(w.positions(), &before[..]);
    assert_eq!(
        name_of(w.set_force(0, [f64::NAN, 0.0], 0.0).unwrap_err()),
        "force"
    );
    assert_eq!(
        name_of(w.set_force(0, [0.0, 0.0], -1.0).unwrap_err()),
        "drag"
    );
}
