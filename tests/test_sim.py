"""The simulator against a vectorised NumPy reference step, and its Python API."""

from __future__ import annotations

import numpy as np
import pytest
from sim_reference import ReferenceWorld

from shapematch.sim import Body, World, grid_clusters


def random_body(rng, d, n=40):
    return rng.uniform(0, 0.5, (n, d))


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("mode", ["rigid", "linear", "quadratic"])
@pytest.mark.parametrize("clustered", [False, True])
def test_step_matches_numpy_reference(d, mode, clustered):
    rng = np.random.default_rng(d * 10 + len(mode))
    world, ref = World(d, gravity=[0.0, -9.81, 0.0][:d]), ReferenceWorld(d, [0.0, -9.81, 0.0][:d])
    for k in range(2):
        pos = random_body(rng, d) + k
        vel = rng.standard_normal(pos.shape)
        masses = rng.uniform(0.5, 2.0, len(pos))
        clusters = grid_clusters(pos, 0.2) if clustered else None
        world.add(Body(pos, vel, masses, clusters, mode=mode, beta=0.6, stiffness=0.7))
        ref.add(pos, vel, masses, clusters, mode, 0.6, 0.7)
    # Start from a deformed state so that every term matters.
    x0 = world.positions + 0.05 * rng.standard_normal((len(world), d))
    world.positions = x0
    ref.x = x0.copy()
    h = 1 / 60
    for _ in range(3):
        world.step(h)
        ref.step(h)
    scale = np.abs(ref.x).max()
    np.testing.assert_allclose(world.positions, ref.x, rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(world.velocities, ref.v, rtol=0, atol=1e-9 * np.abs(ref.v).max())


def test_bodies_from_shapes():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    b = Body.from_polygon(square, 0.1)
    assert len(b.positions) == 100 and b.dim == 2
    tri = Body.from_polygon([[0, 0], [1, 0], [0, 1]], 0.1)
    assert 40 < len(tri.positions) < 60  # about half the square
    box = Body.from_box((0, 0, 0), (0.2, 0.2, 0.2), 0.1)
    assert len(box.positions) == 27 and box.dim == 3
    ball = Body.from_shape(lambda p: (p**2).sum(1) <= 1.0, (-1, -1, -1), (1, 1, 1), 0.25)
    assert np.all((ball.positions**2).sum(1) <= 1.0)
    clustered = box.with_grid_clusters(0.1)
    assert sorted({i for c in clustered.clusters for i in c}) == list(range(27))
    moved = box.moved((1.0, 0.0, 0.0), angle=np.pi / 2)
    np.testing.assert_allclose(moved.positions.mean(0) - box.positions.mean(0), [1, 0, 0])


def test_world_api_and_errors():
    w = World(2, gravity=(0, -9.81), ground=0.0, dtype=np.float32)
    i = w.add(Body.from_box((0.0, 0.2), (0.2, 0.4), 0.1, stiffness=0.5))
    assert i == 0 and len(w) == 9
    assert w.positions.dtype == np.float32
    w.pin([0])
    before = w.positions[0].copy()
    w.step(0.01, n=50)
    np.testing.assert_array_equal(w.positions[0], before)
    # A uniform pull moves the centre of mass as a free particle would (shape matching
    # conserves momentum): symplectic Euler gives x_n = x_0 + h² a n(n + 1)/2.
    free = World(2)
    free.add(Body.from_box((0.0, 0.0), (0.2, 0.2), 0.1, stiffness=0.5))
    start = free.positions.mean(0)
    free.pull(range(9), force=(2.0, 0.0))
    free.step(0.01, n=50)
    np.testing.assert_allclose(
        free.positions.mean(0) - start, [1e-4 * 2.0 * 50 * 51 / 2, 0], atol=1e-12
    )
    m = w.metrics(0.01)
    assert set(m) == {"kinetic", "potential", "linear_momentum", "angular_momentum", "max_speed"}
    assert w.body_slice(0) == slice(0, 9)
    with pytest.raises(ValueError, match="mode"):
        Body.from_box((0, 0), (1, 1), 0.5, mode="soft")
    with pytest.raises(ValueError, match="2D body cannot join a 3D world"):
        World(3).add(Body.from_box((0, 0), (1, 1), 0.5))
    with pytest.raises(ValueError, match="stiffness"):
        World(2).add(Body.from_box((0, 0), (1, 1), 0.5, stiffness=2.0))
    with pytest.raises(ValueError, match="particle 9"):
        World(2).add(Body.from_box((0, 0), (1, 1), 0.5, clusters=[[0, 9]]))
    with pytest.raises(ValueError, match="dim"):
        World(4)
    with pytest.raises(ValueError, match="time step"):
        w.step(0.0)
    with pytest.raises(ValueError, match="expected 9 positions, got 3"):
        w.positions = np.zeros((3, 2))
    with pytest.raises(ValueError, match=r"shape \(n, 2\)"):
        w.positions = np.zeros((9, 3))


def test_momentum_from_python():
    rng = np.random.default_rng(3)
    w = World(3)
    pos = random_body(rng, 3, 60)
    w.add(
        Body(
            pos,
            rng.standard_normal(pos.shape),
            clusters=grid_clusters(pos, 0.2),
            mode="quadratic",
            beta=0.5,
            stiffness=0.6,
        )
    )
    p0 = np.array(w.metrics(0.01)["linear_momentum"])
    l0 = np.array(w.metrics(0.01)["angular_momentum"])
    w.step(0.01, n=500)
    m = w.metrics(0.01)
    np.testing.assert_allclose(m["linear_momentum"], p0, atol=1e-10 * 60)
    np.testing.assert_allclose(m["angular_momentum"], l0, atol=1e-10 * 60)


def test_deterministic_whatever_the_thread_count():
    import shapematch as sm

    def run(threads):
        sm.set_num_threads(threads)
        w = World(3, gravity=(0.0, -9.81, 0.0), ground=0.0, contact_radius=0.03)
        for k in range(40):  # enough clusters and particles to take the parallel path
            box = Body.from_box((0, 0, 0), (0.3, 0.3, 0.3), 0.1, mode="quadratic", stiffness=0.5)
            w.add(box.with_grid_clusters(0.15).moved((0.32 * (k % 8), 0.2 + 0.32 * (k // 8), 0.0)))
        w.step(1 / 120, n=30)
        return w.positions

    before = sm.num_threads()
    try:
        np.testing.assert_array_equal(run(1), run(2))
    finally:
        sm.set_num_threads(before)
