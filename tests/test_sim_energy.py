"""The simulator never gains energy it was not given, never turns NaN silently, and its
bundled scenes come to rest (issue 14).

E = kinetic + shape-matching − Σ m g·x (``World.energy``); W_pull is the work of the pull
forces, Σ f·Δx over each step. The bundled scenes (damped) satisfy
E(t) − E(0) ≤ W_pull(0, t) + 1e-9 |E(0)| at every step. Undamped examples swing: symplectic
Euler trades E back and forth by up to all of it at α = 1, so they are held to the energy it
conserves, E − offset, within a stated tolerance; examples with bad parameters must be
refused up front by a ValueError naming the parameter.
"""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import shapematch as sm
from shapematch._data import load_shape
from shapematch.scenes import SCENES
from shapematch.sim import Body, World

SLOW = bool(os.environ.get("SHAPEMATCH_SLOW"))


def offset(world, h):
    """(h/2) Σ v·∇U with ∇U = (α/h²) m (x − ḡ) − m g − f: symplectic Euler
    (v⁺ = v − h∇U(x), x⁺ = x + h v⁺) conserves E − offset exactly when U is quadratic, while
    E itself swings by up to the whole energy in play at α = 1 (ωh = 1)."""
    alpha = np.concatenate([np.full(len(b.positions), b.stiffness) for b in world.bodies])
    x, v, m = world.positions, world.velocities, world.masses
    grad = (alpha * m / h**2)[:, None] * (x - world.goal_positions(h))
    grad -= m[:, None] * world.gravity + world.forces
    return 0.5 * h * float((v * grad).sum())


def swing(alpha):
    """How far E may rise above the modified energy Ẽ = E − offset: without gravity or pulls,
    Ẽ ≥ (1 − √α/2) E. The shape-matching part of the offset is (h/2) Σ vᵢ·(α mᵢ/h²)(xᵢ − ḡᵢ),
    at most (√α/2) Σ √mᵢ‖vᵢ‖ · √(α mᵢ)‖xᵢ − ḡᵢ‖/h ≤ (√α/2)(K + U) by Cauchy–Schwarz, as
    U ≥ Σ (α/2h²) mᵢ‖xᵢ − ḡᵢ‖² (each particle's mass split evenly over its clusters, ḡᵢ the
    mean of their goals). So E(t) ≤ Ẽ(t) / (1 − √α/2), where the step's budget holds Ẽ."""
    return 1.0 / (1.0 - np.sqrt(alpha) / 2.0)


def run_checking_energy(
    world, h, steps, action=None, *, tol=1e-9, modified=False, scale=None, swing_of_e=None
):
    """Step ``world``, asserting after every step that the energy (E, or E − offset with
    ``modified``) exceeds its start by at most the work of the pulls + ``tol`` · ``scale``
    (default |E(0)|), and that the state is finite. With ``swing_of_e`` (and ``modified``),
    E itself must stay within that factor of the level Ẽ is held to (see :func:`swing`)."""

    def energy():
        return world.energy(h) - (offset(world, h) if modified else 0.0)

    e0 = energy()
    scale = scale or max(abs(e0), 1e-300)
    work = 0.0
    for i in range(steps):
        if action is not None:
            action(world, i)
        f, x0 = world.forces, world.positions
        world.step(h)
        x = world.positions
        assert np.isfinite(x).all() and np.isfinite(world.velocities).all(), f"step {i}"
        work += float((f * (x - x0)).sum())
        excess = (energy() - e0 - work) / scale
        assert excess <= tol, f"step {i}: energy grew by {excess:.3g} of {scale:.3g}"
        if swing_of_e is not None:
            level = e0 + work + tol * scale
            assert world.energy(h) <= swing_of_e * level, f"step {i}: E beyond its swing"


#: "inverted" starts mirrored, where A_pq is improper and its polar rotation jumps as det A_pq
#: passes 0: the step is not energy-exact across that kink, and E rises to 1.10 E(0) in the
#: first 3 steps of the recovery (measured), then falls to 0.03 E(0) by step 40.
TOL = {"inverted": 0.15}


@pytest.mark.parametrize("name", sorted(SCENES))
def test_bundled_scenes_never_gain_energy(name):
    sc = SCENES[name]()
    run_checking_energy(sc.world, sc.dt, sc.steps, sc.action, tol=TOL.get(name, 1e-9))


@pytest.mark.parametrize("name", sorted(SCENES))
def test_bundled_scenes_come_to_rest(name):
    # 5 simulated seconds after the last force, the largest speed stays below 1 mm/s.
    sc = SCENES[name]()
    settle = sc.quiet + round(5 / sc.dt)
    for i in range(settle + round(1 / sc.dt)):
        if sc.action is not None:
            sc.action(sc.world, i)
        sc.world.step(sc.dt)
        if i >= settle:
            assert np.linalg.norm(sc.world.velocities, axis=1).max() < 1e-3, f"step {i}"


def lion(mode, **material):
    shape = load_shape("lion")
    shape = shape - shape.min(0) + (0.1, 0.05)
    return Body.from_polygon(shape, 0.035, mode=mode, **material).with_grid_clusters(0.12)


def test_linear_mode_with_grid_clusters_keeps_its_energy():
    # The reduced case of issue 14: this body reached 924 m/s and twice its size by
    # t = 15 s, because the paper's det(A)^(-1/d) normalisation is not conservative.
    w = World(2, gravity=(0.0, -9.81), ground=0.0)
    w.add(lion("linear", beta=0.3, stiffness=0.8))
    h = 1 / 960
    run_checking_energy(w, h, 4 * 960, modified=True, tol=1e-3)
    x = w.positions
    extent = x.max(0) - x.min(0)
    rest = lion("linear").positions
    assert np.all(extent < 1.2 * (rest.max(0) - rest.min(0)))


@pytest.mark.parametrize("seed", [0, 9, 38])
def test_large_steps_of_a_rigid_body_keep_their_energy(seed):
    # `make test-slow`'s counterexample: 4 particles, rigid, α = 1, h = 1 s, moving about their
    # own size per step. Symplectic Euler on the rotating shape is chaotic there, like a
    # kicked rotor, and E − offset drifted to 17.8, 2.1 and 3.3 times its start in 10⁴ steps
    # for these seeds; the step's energy budget holds it, and keeps both momenta.
    rng = np.random.default_rng(seed)
    box = Body.from_box((0.0, 2.0), (1.0, 3.0), 1.0)
    w = World(2)
    w.add(Body(box.positions, masses=rng.uniform(0.5, 2.0, 4), stiffness=1.0))
    x = w.positions
    x[:, 1] = 2.0 + 0.5 * (x[:, 1] - 2.0)
    w.positions = x + 0.1 * rng.standard_normal(x.shape)
    w.velocities = rng.standard_normal(x.shape)
    before = w.metrics(1.0)
    run_checking_energy(w, 1.0, 10_000, modified=True, tol=0.05)
    after = w.metrics(1.0)
    # The body drifts ~10⁴ sizes away, where each step rounds g − x (and x × v) at that
    # size: the bound is 64ε of those terms per step. A budget that touched the rigid motion
    # would move the momenta by the order of themselves.
    m, x, v = w.masses, np.abs(w.positions).max(), np.abs(w.velocities).max()
    per_step = 64 * np.finfo(float).eps * m.sum() * (v + x)
    for k, size in (("linear_momentum", 1.0), ("angular_momentum", x)):
        np.testing.assert_allclose(after[k], before[k], rtol=0, atol=10_000 * per_step * size)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"contact_radius": float("inf")}, "contact_radius"),
        ({"contact_radius": 1e308}, "contact_radius"),
        ({"contact_radius": -1.0}, "contact_radius"),
        ({"gravity": (0.0, float("nan"))}, "gravity"),
        ({"ground": float("nan")}, "ground"),
        ({"walls": ((0.0, 0.0), (1.0, float("inf")))}, "walls"),
        ({"restitution": float("nan")}, "restitution"),
        ({"friction": 2.0}, "friction"),
    ],
)
def test_bad_world_parameters_are_refused_by_name(kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name} "):
        World(2, **kwargs)


def test_bad_step_and_force_parameters_are_refused_by_name():
    w = World(2)
    w.add(Body.from_box((0, 0), (0.2, 0.2), 0.1))
    before = w.positions
    for h in (0.0, -1.0, 1e-310, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"^h "):
            w.step(h)
    np.testing.assert_array_equal(w.positions, before)
    with pytest.raises(ValueError, match=r"^force "):
        w.pull([0], (float("nan"), 0.0))
    with pytest.raises(ValueError, match=r"^drag "):
        w.pull([0], (0.0, 0.0), drag=-1.0)
    with pytest.raises(ValueError, match="damping"):
        w.add(Body.from_box((0, 0), (0.2, 0.2), 0.1, damping=1.5))


def test_ctrl_c_interrupts_between_whole_steps():
    # Free particles at rest under gravity: after n whole steps every velocity is exactly
    # g h n, so the interrupted state shows that it stopped between two steps.
    w = World(2, gravity=(0.0, -1.0))
    w.add(Body.from_box((0, 0), (0.2, 0.2), 0.1, stiffness=0.0))  # no rounding in v
    h = 2.0**-10
    timer = threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGINT))
    # Python's own handler, even where the test runs with SIGINT ignored (a background job).
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            w.step(h, n=10**9)
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)
    v = w.velocities
    n = -v[0, 1] / h
    assert n > 0 and n == round(n)
    np.testing.assert_array_equal(v, np.broadcast_to([0.0, -h * n], v.shape))


MODES = ("rigid", "linear", "quadratic")


@st.composite
def examples(draw):
    d = draw(st.sampled_from([2, 3]))
    size = 10.0 ** draw(st.floats(-6, 3))
    mass = 10.0 ** draw(st.floats(-6, 3))
    per_axis = draw(st.integers(2, 6 if d == 3 else 16))
    spacing = size / (per_axis - 1)
    mode = draw(st.sampled_from(MODES))
    cells = draw(st.one_of(st.none(), st.floats(1.0, 4.0)))
    plastic = draw(st.booleans())
    h = draw(st.sampled_from([1 / 960, 1 / 240, 1 / 60, 1 / 10, 1.0]))
    return {
        "d": d,
        "size": size,
        "spacing": spacing,
        "mass": mass,
        "mode": mode,
        "cells": cells,
        "beta": draw(st.floats(0.0, 1.0)),
        "stiffness": draw(st.floats(0.05, 1.0)),
        "rotation": draw(st.sampled_from(["polar", "warm"])),
        "plasticity": (
            (draw(st.floats(0.0, 0.2)), draw(st.floats(0.0, 1e3)), draw(st.floats(0.0, 0.9)))
            if plastic
            else None
        ),
        "damping": draw(st.sampled_from([0.0, 0.0, 0.05, 0.5])),
        "h": h,
        "gravity": draw(st.booleans()),
        "ground": draw(st.booleans()),
        "squash": draw(st.floats(0.05, 1.0)),
        "seed": draw(st.integers(0, 2**32 - 1)),
    }


@settings(
    max_examples=500 if SLOW else 100,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
@given(examples())
def test_no_example_gains_energy(ex):
    check_example(ex, 10_000 if SLOW else 1_000)


@pytest.mark.parametrize(("spacing", "h", "steps"), [(0.25, 1 / 240, 3_000), (0.2, 1 / 960, 5_000)])
def test_a_bouncing_body_does_not_regain_what_impacts_took(spacing, h, steps):
    # `make test-slow`'s examples: rigid 5x5x5 and 6x6x6 bodies thrown at ~60 m/s onto the
    # ground. With the slack of the energy budget growing in impact steps too, the first
    # regained what each impact took, and the rises that no velocity scaling could take back
    # (where the ground lifts particles) ratcheted E − offset up to 1.6 times its start by
    # step 2,571; with those rises raising the level for good, the second reached 1.6 times
    # by step 4,550.
    ex = {
        "d": 3, "size": 1.0, "spacing": spacing, "mass": 1.0, "mode": "rigid", "cells": None,
        "beta": 0.0, "stiffness": 0.6875, "rotation": "polar", "plasticity": (0.0, 0.0, 0.0),
        "damping": 0.0, "h": h, "gravity": True, "ground": True, "squash": 1.0, "seed": 0,
    }  # fmt: skip
    check_example(ex, steps)


def check_example(ex, steps):
    d, size = ex["d"], ex["size"]
    rng = np.random.default_rng(ex["seed"])
    body = Body.from_box(
        (0.0,) * d,
        (size,) * d,
        ex["spacing"],
        masses=None,
        mode=ex["mode"],
        beta=ex["beta"],
        stiffness=ex["stiffness"],
        rotation=ex["rotation"],
        plasticity=ex["plasticity"],
        damping=ex["damping"],
    )
    n = len(body.positions)
    body = Body(
        body.positions + (0.0, 2.0 * size, 0.0)[:d],
        masses=ex["mass"] * rng.uniform(0.5, 2.0, n),
        clusters=body.with_grid_clusters(ex["cells"] * ex["spacing"]).clusters
        if ex["cells"]
        else None,
        mode=body.mode,
        beta=body.beta,
        stiffness=body.stiffness,
        rotation=body.rotation,
        plasticity=body.plasticity,
        damping=body.damping,
    )
    g = 9.81 * min(size, 1.0)
    w = World(
        d,
        gravity=(0.0, -g, 0.0)[:d] if ex["gravity"] else None,
        ground=0.0 if ex["ground"] else None,
    )
    w.add(body)
    # Start squashed and scrambled, with random velocities: elastic energy to release.
    x = w.positions
    x[:, 1] = 2.0 * size + ex["squash"] * (x[:, 1] - 2.0 * size)
    x += 0.1 * size * rng.standard_normal(x.shape)
    w.positions = x
    w.velocities = size * rng.standard_normal(x.shape)
    h = ex["h"]
    m = w.masses
    scale = w.energy(h) + float(m.sum()) * (size**2 + (g * size if ex["gravity"] else 0.0))
    # E − offset is exact only for quadratic potentials: the rotation in the rigid and
    # linear goals leaves it swinging by up to 0.3 of the energy at α = 1 (measured), while
    # the energy growth of issue 14 multiplied it by 10⁴.
    # Without gravity, E itself is bounded by the swing of symplectic Euler.
    bound = None if ex["gravity"] else swing(ex["stiffness"])
    run_checking_energy(w, h, steps, modified=True, tol=0.5, scale=scale, swing_of_e=bound)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("rotation", ["polar", "warm"])
def test_undamped_energy_swings_within_the_symplectic_euler_bound(mode, rotation):
    # Issue Trust (6), item 8: a 0.5 x 0.3 x 0.4 box, undamped, random velocities, positions
    # perturbed, no gravity or walls: E rises 34-47 % above E(0) within 1,000 steps in every
    # mode (10 seeds, measured), which is no gain: Ẽ is held to rounding, and E stays below
    # Ẽ(0) / (1 − √α/2) (2.09 E(0) at most, from Ẽ(0) ≤ (1 + √α/2) E(0); measured: 0.92 of
    # the bound at worst).
    h, alpha = 1 / 60, 0.5
    for seed in range(2):
        rng = np.random.default_rng(seed)
        box = Body.from_box((0.0, 0.0, 0.0), (0.5, 0.3, 0.4), 0.1, mode=mode, beta=0.7,
                            stiffness=alpha, rotation=rotation)  # fmt: skip
        w = World(3)
        w.add(box)
        w.positions = w.positions + 0.05 * rng.standard_normal(w.positions.shape)
        w.velocities = rng.standard_normal(w.positions.shape)
        run_checking_energy(w, h, 1_000, modified=True, tol=1e-12, swing_of_e=swing(alpha))


def test_cubes_scene_shows_three_different_modes():
    # Under the same load: the rigid cube keeps its shape, the linear one deforms (and
    # only affinely), the quadratic one also bulges beyond any affine map.
    sc = SCENES["cubes"]()
    rest = [sc.world.positions[sc.world.body_slice(b)] for b in range(3)]
    for i in range(sc.quiet):
        sc.action(sc.world, i)
        sc.world.step(sc.dt)
    now = [sc.world.positions[sc.world.body_slice(b)] for b in range(3)]
    rigid_dev = [float(sm.align(r, x).rmsd) for r, x in zip(rest, now)]
    affine_dev = [float(sm.align_affine(r, x).rmsd) for r, x in zip(rest, now)]
    size = 0.4
    assert rigid_dev[0] < 0.02 * size
    assert rigid_dev[1] > 5 * rigid_dev[0] and affine_dev[1] < 0.2 * rigid_dev[1]
    assert affine_dev[2] > 3 * affine_dev[1] and rigid_dev[2] > 0.05 * size
