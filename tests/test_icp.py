"""Registration without correspondences (``sm.icp``) on data from other projects: PyVista's
airplane, ant and nut meshes (the vertices of the PLY files its wheel ships, read without
importing PyVista), each registered against a transformed copy of itself under rotations,
noise, outliers, resampling, partial overlap and scale. Every pose is judged by an
independent objective (SciPy's k-d tree) and by its rotation error; Open3D's
``registration_icp`` runs beside it from the same start. The rest checks the API: 2D,
float32, statuses, determinism across thread counts, and the errors."""

from __future__ import annotations

import _thread
import importlib.util
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import plyfile
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation
from test_ranges import DTYPES, EPS, MAX_OFFSET_EXP, SCALE_EXPS, grid_points, quarter_turn

import shapematch as sm


def _examples() -> Path:
    spec = importlib.util.find_spec("pyvista")
    assert spec is not None and spec.submodule_search_locations, "pyvista is a dev requirement"
    # The data folder only: importing PyVista would import VTK.
    return Path(spec.submodule_search_locations[0]) / "examples"


MESHES = ("airplane.ply", "ant.ply", "nut.ply")


def _mesh(name: str) -> np.ndarray:
    v = plyfile.PlyData.read(_examples() / name)["vertex"]
    return np.c_[v["x"], v["y"], v["z"]].astype(np.float64)


def _size(p: np.ndarray) -> float:
    return float(np.linalg.norm(p.max(0) - p.min(0)))


def objective(src, tgt, rotation, translation, scale, md) -> float:
    """The point-to-point objective ``mean(min(d², md²))``, from SciPy's k-d tree."""
    d, _ = cKDTree(tgt).query(src @ (scale * np.asarray(rotation)).T + translation)
    return float(np.mean(np.minimum(d * d, md * md)))


def plane_objective(src, tgt, normals, matrix, md) -> float:
    """The point-to-plane objective: squared distances to the nearest target point's tangent
    plane for pairs within ``md``, ``md²`` for the rest."""
    y = src @ matrix[:3, :3].T + matrix[:3, 3]
    d, j = cKDTree(tgt).query(y)
    r = np.einsum("ni,ni->n", y - tgt[j], normals[j])
    return float(np.mean(np.where(d <= md, r * r, md * md)))


def knn_normals(x: np.ndarray, k: int = 10) -> np.ndarray:
    """Least-variance axes of each point's ``k`` nearest points (NumPy's eigh)."""
    _, idx = cKDTree(x).query(x, k)
    nb = x[idx] - x[idx].mean(1, keepdims=True)
    return np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))[1][:, :, 0]


def degrees(a, b) -> float:
    """The angle between two rotations, from ``‖A − B‖_F = 2√2 sin(θ/2)``."""
    half = min(1.0, float(np.linalg.norm(np.asarray(a) - b)) / (2 * np.sqrt(2)))
    return float(np.degrees(2 * np.arcsin(half)))


def _symmetries(name: str, p: np.ndarray) -> list[np.ndarray]:
    """The rotations the mesh maps onto itself under: the identity, and for the nut the half
    turn about its axis (its one distinct principal axis), as the mesh realises it (refined
    by registering the turned nut onto itself: its vertices are not exactly symmetric)."""
    if name != "nut.ply":
        return [np.eye(3)]
    c = p.mean(0)
    w, v = np.linalg.eigh(np.cov(p.T))
    axis = v[:, 0] if w[1] - w[0] > w[2] - w[1] else v[:, 2]
    half = 2 * np.outer(axis, axis) - np.eye(3)
    init = np.eye(4)
    init[:3, :3], init[:3, 3] = half, c - half @ c
    fit = sm.icp(p, p, init=init, max_distance=0.1 * _size(p), max_iterations=200, tolerance=0)
    assert degrees(fit.rotation, half) < 2
    return [np.eye(3), fit.rotation]


CONDITIONS = ("copy", "noise", "outliers", "resample", "partial", "scale0.2", "scale5")
ROTATIONS = (10, 45, 120, 179)


def _case(p: np.ndarray, condition: str, degrees_: int, seed: int):
    """Source, target, true rotation, translation and scale of one case."""
    rng = np.random.default_rng(seed)
    size = _size(p)
    axis = rng.standard_normal(3)
    rot = Rotation.from_rotvec(np.radians(degrees_) * axis / np.linalg.norm(axis)).as_matrix()
    t = rng.uniform(-0.2, 0.2, 3) * size
    c = {"scale0.2": 0.2, "scale5": 5.0}.get(condition, 1.0)
    src, tgt = p, c * p @ rot.T + t
    if condition == "noise":  # 0.5 % of the size
        tgt = tgt + rng.normal(0, 0.005 * size, tgt.shape)
    elif condition == "outliers":  # 10 % more points, uniform in the bounding box
        tgt = np.r_[tgt, rng.uniform(tgt.min(0), tgt.max(0), (len(tgt) // 10, 3))]
    elif condition == "resample":  # 80 % of the points
        tgt = tgt[np.sort(rng.choice(len(tgt), int(0.8 * len(tgt)), replace=False))]
    elif condition == "partial":  # each keeps 85 % along a random direction: 70 % overlap
        u = rng.standard_normal(3)
        proj = p @ (u / np.linalg.norm(u))
        lo, hi = np.quantile(proj, [0.15, 0.85])
        src, tgt = p[proj <= hi], tgt[proj >= lo]
    return src, tgt, rot, t, c


@pytest.fixture(scope="module")
def meshes():
    return {name: _mesh(name) for name in MESHES}


@pytest.mark.parametrize("degrees_", ROTATIONS)
@pytest.mark.parametrize("condition", CONDITIONS)
@pytest.mark.parametrize("name", MESHES)
def test_mesh_registration(meshes, name, condition, degrees_):
    """Success: a rotation error of at most 1° modulo the mesh's symmetries, or an objective
    at most the true pose's (1e-6 relative). A case that does not succeed must not say
    "converged"."""
    p = meshes[name]
    src, tgt, rot, t, c = _case(p, condition, degrees_, seed=ROTATIONS.index(degrees_))
    # A start within 10° needs no others (but the nut, whose threads make a valley of screw
    # motions); beyond, 64: the identity, the 4 principal-axes frames and 59 of their turns
    # about the distinct axis of a shape round about it (the nut), or the other frames.
    single = degrees_ == 10 and condition == "copy" and name != "nut.ply"
    starts = 1 if single else 64
    # With 30 % missing or 10 % outliers, pairs must reach farther than 3× the spacing.
    md = 0.1 * _size(p) if condition in ("outliers", "partial") else None
    fit = sm.icp(src, tgt, starts=starts, max_distance=md, scale=c != 1.0, max_iterations=50)
    md = float(fit.max_distance)
    error = min(degrees(fit.rotation, rot @ s) for s in _symmetries(name, p))
    true = objective(src, tgt, rot, t, c, md)
    got = objective(src, tgt, fit.rotation, fit.translation, fit.scale, md)
    # The core's own objective is the independent one.
    assert got == pytest.approx(float(fit.objective), rel=1e-9, abs=1e-12 * md * md)
    success = error <= 1.0 or got <= true * (1 + 1e-6)
    assert success or fit.status != "converged", ("silent failure", error, got, true)
    assert success, (error, got, true, fit.status)
    if c != 1.0:
        assert float(fit.scale) == pytest.approx(c, rel=1e-6)


@pytest.mark.parametrize("name", MESHES)
def test_starts_reach_a_half_turn(meshes, name):
    """One start does not reach a half turn; the principal-axes starts do."""
    p = meshes[name]
    src, tgt, rot, _, _ = _case(p, "copy", 179, seed=3)
    one = sm.icp(src, tgt, max_iterations=50)
    many = sm.icp(src, tgt, starts=32, max_iterations=50)
    assert degrees(one.rotation, rot) > 1.0
    assert min(degrees(many.rotation, rot @ s) for s in _symmetries(name, p)) < 1e-3
    assert many.start > 0 and many.fitness == 1.0


# Open3D's registration_icp beside ours: the same start, max_distance and iteration count.


def _open3d(src, tgt, init, md, iterations, normals=None):
    # open3d-cpu is a benchmark requirement (requirements-bench.txt, `make bench`): its wheel
    # is 300 MB and needs the system's libusb, too much for every test run. Imported only
    # here: it is slow to load.
    open3d = pytest.importorskip("open3d", reason="open3d-cpu is installed by `make bench`")

    reg = open3d.pipelines.registration

    def cloud(x, n=None):
        pc = open3d.geometry.PointCloud()
        pc.points = open3d.utility.Vector3dVector(x)
        if n is not None:
            pc.normals = open3d.utility.Vector3dVector(n)
        return pc

    est = (
        reg.TransformationEstimationPointToPoint()
        if normals is None
        else reg.TransformationEstimationPointToPlane()
    )
    criteria = reg.ICPConvergenceCriteria(max_iteration=iterations)
    r = reg.registration_icp(cloud(src), cloud(tgt, normals), md, init, est, criteria)
    return np.asarray(r.transformation)


@pytest.mark.parametrize("method", ["point", "plane"])
@pytest.mark.parametrize("condition", ["copy", "noise", "outliers", "resample"])
@pytest.mark.parametrize("name", MESHES)
def test_side_by_side_with_open3d(meshes, name, condition, method):
    """From the centroids matched, 10° from the truth: our final objective is at most Open3D's
    (1e-6 relative) wherever Open3D converges (its pose after 30 iterations equals its pose
    after 31). Both methods use the same normals (NumPy's, from 10 neighbours)."""
    p = meshes[name]
    src, tgt, _, _, _ = _case(p, condition, 10, seed=11)
    normals = knn_normals(tgt) if method == "plane" else None
    evaluate = (
        (lambda m: objective(src, tgt, m[:3, :3], m[:3, 3], 1.0, md))
        if method == "point"
        else (lambda m: plane_objective(src, tgt, normals, m, md))
    )
    init = np.eye(4)
    init[:3, 3] = tgt.mean(0) - src.mean(0)  # the centroids matched, the turn left
    compared = 0
    for fraction in (0.02, 0.05):
        md = fraction * _size(p)
        theirs = _open3d(src, tgt, init, md, 30, normals)
        if not np.array_equal(theirs, _open3d(src, tgt, init, md, 31, normals)):
            continue
        # All 30 iterations, as Open3D's (which stops only where its pose no longer moves).
        ours = sm.icp(
            src,
            tgt,
            init=init,
            method=method,
            normals=normals,
            max_distance=md,
            max_iterations=30,
            tolerance=0,
        )
        assert evaluate(ours.matrix) <= evaluate(theirs) * (1 + 1e-6) + 1e-24 * md * md
        compared += 1
    if not compared:
        pytest.skip("Open3D did not converge within 30 iterations for either cut")


# The API, on small clouds.


def _egg(n: int, seed: int) -> np.ndarray:
    """Points on an egg with bumps: no rotation maps it onto itself."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(-1, 1, n)
    rho = np.sqrt(1 - z * z)
    x, y = rho * np.cos(u), rho * np.sin(u)
    r = 1 + 0.15 * np.sin(3 * u) * z + 0.1 * x
    return np.c_[1.6 * r * x * (1 + 0.25 * x), r * y, 0.6 * r * z]


def _curve(n: int) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = 1 + 0.3 * np.cos(2 * t) + 0.15 * np.sin(3 * t)
    return np.c_[1.5 * r * np.cos(t), r * np.sin(t)]


def _turn(d: int, deg: float) -> np.ndarray:
    if d == 2:
        a = np.radians(deg)
        return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return Rotation.from_rotvec(np.radians(deg) * np.array([0.3, -1.0, 0.5]) / 1.16).as_matrix()


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("d", [2, 3])
def test_recovers_a_motion_in_2d_and_3d(d, dtype):
    src = (_curve(400) if d == 2 else _egg(1500, 1)).astype(dtype)
    rot = _turn(d, 20)
    tgt = (src @ rot.T + 0.3).astype(dtype)
    fit = sm.icp(src, tgt, method="plane", max_distance=0.3, max_iterations=60)
    assert fit.rotation.dtype == dtype and fit.correspondences.dtype == np.int64
    assert fit.status == "converged" and fit.converged
    assert degrees(fit.rotation, rot) < (1e-2 if dtype == np.float32 else 1e-6)
    assert np.allclose(fit.apply(src), tgt, atol=1e-3 if dtype == np.float32 else 1e-9)
    assert fit.fitness == 1.0 and np.array_equal(fit.correspondences, np.arange(len(src)))
    back = fit.inverse()
    assert np.allclose(back.apply(fit.apply(src)), src, atol=1e-4 if dtype == np.float32 else 1e-9)
    assert np.allclose(fit.matrix[:d, :d], fit.rotation)
    q = fit.quaternion
    assert q.shape == (4,) and abs(np.linalg.norm(q) - 1) < 1e-6


def test_point_to_point_goes_on_past_where_its_partners_stop_changing():
    # On 200 points of this curve, a turn of 0.2 rad stops at 0.17: each point's nearest
    # partner no longer changes, so neither does the fit. The line search along the last
    # updates carries it on to the exact pose.
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    curve = np.c_[1.5 * np.cos(t) * (1 + 0.3 * np.cos(2 * t)), np.sin(t)]
    turn = _turn(2, np.degrees(0.2))
    tgt = curve @ turn.T + [0.1, 0.0]
    for init in (None, np.eye(3)):
        fit = sm.icp(curve, tgt, init=init, max_distance=0.3)
        assert fit.status == "converged" and degrees(fit.rotation, turn) < 1e-6
        assert objective(curve, tgt, fit.rotation, fit.translation, 1.0, 0.3) < 1e-24


def _loop(n: int, seed: int) -> np.ndarray:
    """`n` points at random along the closed curve of `_curve`."""
    t = np.random.default_rng(seed).uniform(0, 2 * np.pi, n)
    r = 1 + 0.3 * np.cos(2 * t) + 0.15 * np.sin(3 * t)
    return np.c_[1.5 * r * np.cos(t), r * np.sin(t)]


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("iterations", [0, 1, 2, 4])
def test_correspondences_from_far_off_with_a_wide_cut(iterations, d):
    # A cut of a third of the size, and a start 40 degrees and 0.3 off: most queries sit
    # far from the target, where the search goes through the grid of cells.
    sample = _loop if d == 2 else _egg
    src = sample(20_000, 5)
    tgt = sample(20_000, 6) @ _turn(d, 40).T + np.r_[0.3, np.zeros(d - 1)]
    fit = sm.icp(src, tgt, init=np.eye(d + 1), max_distance=0.6, max_iterations=iterations)
    d, j = cKDTree(tgt).query(fit.apply(src))
    assert np.array_equal(fit.correspondences, np.where(d <= 0.6, j, -1))
    assert 0.05 < fit.fitness


def test_correspondences_are_the_nearest_points_within_the_cut():
    src = _egg(600, 2)
    rng = np.random.default_rng(3)
    tgt = src @ _turn(3, 15).T + rng.normal(0, 0.01, src.shape)
    fit = sm.icp(src, tgt, max_distance=0.05, max_iterations=3, kernel="huber")
    d, j = cKDTree(tgt).query(fit.apply(src))
    inside = d <= 0.05
    assert np.array_equal(fit.correspondences, np.where(inside, j, -1))
    assert float(fit.fitness) == inside.mean()
    assert float(fit.inlier_rmse) == pytest.approx(np.sqrt(np.mean(d[inside] ** 2)), rel=1e-12)
    # Huber's weights min(1, k/d) with k = max_distance / 3.
    w = np.minimum(1, (0.05 / 3) / np.maximum(d[inside], 1e-300))
    assert float(fit.rmsd) == pytest.approx(np.sqrt(np.sum(w * d[inside] ** 2) / w.sum()))


def test_default_max_distance_is_three_median_spacings():
    tgt = _egg(800, 4)
    d, _ = cKDTree(tgt).query(tgt, 2)
    fit = sm.icp(tgt, tgt, max_iterations=0)
    # The median of an even count is the upper middle value.
    assert float(fit.max_distance) == pytest.approx(3 * np.sort(d[:, 1])[len(tgt) // 2])


def test_max_iterations_zero_evaluates_the_start():
    src = _egg(500, 5)
    tgt = src @ _turn(3, 5).T
    init = np.eye(4)
    init[:3, 3] = 0.01
    fit = sm.icp(src, tgt, init=init, max_distance=0.2, max_iterations=0)
    assert fit.iterations == 0 and fit.status == "max_iterations" and not fit.converged
    assert np.allclose(fit.matrix, init)
    assert float(fit.objective) == pytest.approx(objective(src, tgt, np.eye(3), 0.01, 1.0, 0.2))


def test_kernels_lower_their_own_objective():
    src = _egg(700, 6)
    rng = np.random.default_rng(7)
    tgt = np.r_[src @ _turn(3, 25).T, rng.uniform(-2, 2, (200, 3))]
    for kernel in (None, "huber", "tukey"):
        f = [
            float(sm.icp(src, tgt, max_distance=0.4, kernel=kernel, max_iterations=k).objective)
            for k in range(0, 12, 3)
        ]
        assert all(b <= a * (1 + 1e-12) for a, b in zip(f, f[1:])), (kernel, f)


def test_an_array_of_starts_and_the_ambiguous_status():
    # A box of points with three different sides: four proper rotations map it onto
    # itself, and the principal-axes starts find them all, equally good.
    g = np.stack(np.meshgrid(np.arange(9), np.arange(6), np.arange(3), indexing="ij"), -1)
    box = 0.5 * g.reshape(-1, 3).astype(float)
    tgt = box @ _turn(3, 10).T
    fit = sm.icp(box, tgt, starts=5)
    assert fit.status == "ambiguous" and fit.converged
    one = sm.icp(box, tgt)
    assert one.status == "converged"
    egg = _egg(1000, 8)
    rot = _turn(3, 150)
    starts = np.stack([np.eye(3), _turn(3, 140)])
    fit = sm.icp(egg, egg @ rot.T, starts=starts)
    assert fit.start == 1 and degrees(fit.rotation, rot) < 1e-6


def test_no_overlap():
    src = _egg(300, 9)
    fit = sm.icp(src, src + np.array([50.0, 0, 0]), init=np.eye(4), max_distance=0.5)
    assert fit.status == "no_overlap" and fit.iterations == 0 and float(fit.fitness) == 0
    assert np.isnan(fit.rmsd) and np.isnan(fit.inlier_rmse)
    assert np.all(fit.correspondences == -1)


def test_same_bits_on_any_thread_count():
    src = _egg(4000, 10)
    tgt = _egg(3000, 11) @ _turn(3, 60).T
    before = sm.num_threads()
    try:
        fits = []
        for threads in (1, 2, 3):
            sm.set_num_threads(threads)
            fits.append(
                [
                    sm.icp(src, tgt, starts=6, method=m, kernel="tukey", max_distance=0.3)
                    for m in ("point", "plane")
                ]
            )
    finally:
        sm.set_num_threads(before)
    for other in fits[1:]:
        for a, b in zip(fits[0], other):
            for x, y in zip(a, b):
                assert np.asarray(x).tobytes() == np.asarray(y).tobytes()


def test_init_from_an_alignment_and_scale():
    src = _egg(800, 12)
    tgt = 3.0 * src @ _turn(3, 12).T + 1.0
    rough = sm.align(src[:5], tgt[:5] + 0.05, scale=True)
    fit = sm.icp(src, tgt, init=rough, scale=True, max_distance=0.5)
    assert float(fit.scale) == pytest.approx(3.0, rel=1e-9)
    with pytest.raises(ValueError, match="scale=True"):
        sm.icp(src, tgt, init=rough)


def test_normals_from_the_caller():
    src = _egg(1200, 13)
    rot = _turn(3, 15)
    tgt = src @ rot.T
    normals = knn_normals(tgt) * 3.0  # any length
    fit = sm.icp(src, tgt, method="plane", normals=normals, max_distance=0.3)
    assert fit.converged and degrees(fit.rotation, rot) < 1e-6
    # The target is kept in its own spatial order inside; errors name the caller's index.
    normals[717] = 0.0
    with pytest.raises(ValueError, match=r"normals\[717\]"):
        sm.icp(src, tgt, method="plane", normals=normals, max_distance=0.3)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"method": "line"}, "method"),
        ({"kernel": "cauchy"}, "kernel"),
        ({"method": "plane", "scale": True}, "scale=True"),
        ({"max_distance": 0.0}, "max_distance"),
        ({"max_distance": -1.0}, "max_distance"),
        ({"max_distance": np.inf}, "max_distance"),
        ({"tolerance": -1.0}, "tolerance"),
        ({"max_iterations": -1}, "max_iterations"),
        ({"starts": 0}, "starts"),
        ({"starts": sys.maxsize + 1}, "starts"),
        ({"max_iterations": sys.maxsize + 1}, "max_iterations"),
        ({"tolerance": np.inf}, "tolerance"),
        ({"starts": np.zeros((2, 3, 3))}, "rotations"),
        ({"starts": np.eye(2)[None]}, "starts"),
        ({"starts": np.eye(3)[None], "init": np.eye(4)}, "not both"),
        ({"init": np.eye(3)}, "init"),
        ({"init": np.diag([1.0, 1.0, -1.0, 1.0])}, "init"),
        ({"init": 2 * np.eye(4)}, "init"),
        ({"normals": np.ones((5, 3))}, "normals"),
        ({"normals": np.zeros((50, 3)), "method": "plane"}, "normals"),
    ],
)
def test_bad_options_raise(kwargs, match):
    p = _egg(50, 14)
    with pytest.raises(ValueError, match=match):
        sm.icp(p, p, **kwargs)


def test_bad_points_raise():
    p = _egg(50, 15)
    bad = p.copy()
    bad[7, 1] = np.nan
    with pytest.raises(ValueError, match=r"source\[7\]"):
        sm.icp(bad, p)
    with pytest.raises(ValueError, match=r"target\[7\]"):
        sm.icp(p, bad)
    with pytest.raises(ValueError, match="dimension"):
        sm.icp(p, p[:, :2])
    with pytest.raises(ValueError, match="shape"):
        sm.icp(p[:0], p)
    with pytest.raises(ValueError, match="shape"):
        sm.icp(p[None], p)
    with pytest.raises(TypeError):
        sm.icp(p.astype(complex), p)
    nrm = np.ones_like(p)
    nrm[3] = np.inf
    with pytest.raises(ValueError, match=r"normals\[3\]"):
        sm.icp(p, p, method="plane", normals=nrm)


def test_iterations_are_bounded_and_the_coarse_stages_counted_apart():
    """A guessed start's coarse stages are counted in ``coarse_iterations``; ``iterations``
    never exceeds ``max_iterations``."""
    src = _egg(1500, 21)
    tgt = src @ _turn(3, 25).T + 0.05
    for k in (0, 1, 3, 100):
        fit = sm.icp(src, tgt, max_distance=0.05, max_iterations=k)
        assert fit.iterations <= k, (k, fit.iterations)
        # The schedule runs from the RMS radius (about 1) down to 2·0.05: four cuts.
        assert 1 <= fit.coarse_iterations <= 4 * 10 or k == 0
        if fit.status == "max_iterations":
            assert fit.iterations == k and not fit.converged
    # From init, no schedule.
    init = sm.icp(src, tgt, init=np.eye(4), max_distance=0.3, max_iterations=5)
    assert init.coarse_iterations == 0 and init.iterations <= 5


def test_vanishing_weights_are_degenerate():
    """Tukey's weight is 0 at the cut: every pair exactly there leaves nothing to fit."""
    g = np.stack(np.meshgrid(*[np.arange(4.0)] * 3, indexing="ij"), -1).reshape(-1, 3) * 4
    tgt = g + np.array([0.5, 0.0, 0.0])  # each pair exactly 0.5 apart
    fit = sm.icp(g, tgt, init=np.eye(4), max_distance=0.5, kernel="tukey")
    assert fit.status == "degenerate" and fit.iterations == 0 and float(fit.fitness) == 1


def test_a_tiny_max_distance_returns():
    """``max_distance`` far below the coordinates' rounding: its square underflows to 0, so
    only coincident points pair; the coarse schedule stays bounded (24 cuts at most)."""
    p = _egg(2000, 22)
    for md in (1e-150, 1e-170, 5e-324):
        fit = sm.icp(p, p + 0.1, max_distance=md)
        assert fit.coarse_iterations <= 24 * 10, (md, fit.coarse_iterations)
        assert float(fit.max_distance) == md
        exact = sm.icp(p, p, init=np.eye(4), max_distance=md)
        assert exact.status == "converged" and float(exact.fitness) == 1
        assert np.array_equal(exact.correspondences, np.arange(len(p)))


def _turned(d: int, dtype, offset_exp: int | None = None, scale_exp: int = 0):
    """A set of test_ranges' exact grid points and its quarter turn, at an offset of
    2^offset_exp (source and target apart) or a scale of 2^scale_exp; the true pose."""
    rng = np.random.default_rng(30 + d)
    base = grid_points(rng, 40, d)
    rot = quarter_turn(d)
    f = 2.0**scale_exp
    off_s = np.zeros(d) if offset_exp is None else 2.0**offset_exp * np.array([1, -1, 0.5][:d])
    off_t = np.zeros(d) if offset_exp is None else 2.0**offset_exp * np.array([-0.5, 1, 1][:d])
    src = (base * f + off_s).astype(dtype)
    tgt = (base @ rot.T * f + off_t).astype(dtype)
    return src, tgt, rot, off_t - rot @ off_s, f


CLASS_ROWS = [
    *[
        ("offset", dtype, d, k)
        for dtype in DTYPES
        for d in (2, 3)
        for k in range(0, MAX_OFFSET_EXP[dtype] + 1, 8)
    ],
    *[("scale", dtype, d, k) for dtype in DTYPES for d in (2, 3) for k in SCALE_EXPS[dtype]],
]


@pytest.mark.parametrize(("kind", "dtype", "d", "exp"), CLASS_ROWS)
def test_icp_numeric_classes_table(kind, dtype, d, exp):
    """sm.icp over test_ranges' numeric classes (offsets to 2⁴⁰ of the spread, scales over
    each dtype's range): the principal-axes starts reach the quarter turn, whose pairs are
    exact, so the pose is that of the exact data to rounding, at every size."""
    src, tgt, rot, t, f = _turned(d, dtype, *((exp, 0) if kind == "offset" else (None, exp)))
    fit = sm.icp(src, tgt, starts=1 + 2 ** (d - 1))
    eps = EPS[dtype]
    assert fit.status == "converged", (kind, exp, fit.status)
    assert fit.rotation.dtype == dtype
    assert np.abs(fit.rotation.astype(float) - rot).max() <= 1000 * eps
    size = f * (1 + np.abs(t).max() / f + (2.0**exp if kind == "offset" else 0))
    assert np.abs(fit.translation.astype(float) - t).max() <= 1000 * eps * size
    assert float(fit.fitness) == 1
    # The default cut, 3 median spacings, in the data's own units (SciPy's squared
    # distances would overflow: it measures the set scaled back by 2^-exp, exactly).
    ref = tgt.astype(float) / f
    spacing = f * np.sort(cKDTree(ref).query(ref, 2)[0][:, 1])[len(tgt) // 2]
    assert float(fit.max_distance) == pytest.approx(3 * spacing, rel=1e-6)


LIMIT_ROWS = [
    # (option, value, what happens): 0, 1, the documented largest value, and beyond.
    ("starts", 0, ValueError),
    ("starts", 1, None),
    ("starts", sys.maxsize + 1, ValueError),
    ("max_iterations", 0, None),
    ("max_iterations", 1, None),
    ("max_iterations", sys.maxsize, None),
    ("max_iterations", sys.maxsize + 1, ValueError),
    ("max_distance", 0.0, ValueError),
    ("max_distance", 1.0, None),
    ("max_distance", sys.float_info.max, None),
    ("max_distance", np.inf, ValueError),
    ("tolerance", 0.0, None),
    ("tolerance", 1.0, None),
    ("tolerance", sys.float_info.max, None),
    ("tolerance", np.inf, ValueError),
]


@pytest.mark.parametrize(("option", "value", "error"), LIMIT_ROWS)
def test_options_that_bound_work_at_their_limits(option, value, error):
    src = _egg(400, 23)
    tgt = src @ _turn(3, 10).T
    kwargs = {option: value}
    if error is not None:
        with pytest.raises(error, match=option):
            sm.icp(src, tgt, **kwargs)
        return
    fit = sm.icp(src, tgt, **kwargs)
    assert fit.iterations <= kwargs.get("max_iterations", 30)
    if option == "max_distance" and value > 1:
        # Every point pairs, and the pose is found all the same.
        assert float(fit.fitness) == 1 and float(fit.max_distance) == value
    if option != "max_iterations" or value > 1:
        assert degrees(fit.rotation, _turn(3, 10)) < 0.1, (option, value, fit.status)


def test_starts_beyond_memory_raise_memory_error():
    """Starts too many to hold raise MemoryError before any work (in a subprocess whose
    address space is capped at 4 GiB), no abort."""
    code = textwrap.dedent(
        """
        import resource, sys
        import numpy as np
        import shapematch as sm
        resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))
        p = np.random.default_rng(0).standard_normal((50, 3))
        for n in (10**8, 10**9, sys.maxsize):
            try:
                sm.icp(p, p, starts=n)
            except MemoryError as e:
                print("MemoryError", n, e)
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("MemoryError") == 3, out.stdout


def test_progress_counts_every_start():
    src = _egg(300, 24)
    calls = []
    fit = sm.icp(src, src @ _turn(3, 30).T, starts=40, progress=calls.append)
    assert sum(calls) == 40 and calls[0] == 0
    assert fit.start < 40


@pytest.fixture
def python_sigint():
    """Python's own SIGINT handler for the test: a run started in the background has SIGINT
    ignored from birth, and ``interrupt_main`` then does nothing (the call would run on to
    its end)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def _interrupt_first_call(how: str):
    calls = []

    def progress(ended):
        calls.append(ended)
        if how == "raise":
            raise KeyboardInterrupt
        if len(calls) == 1:
            _thread.interrupt_main()  # SIGINT's KeyboardInterrupt, from the signal check

    return calls, progress


LONG_CALLS = {
    # Calls that run long: a great many starts; endless point-to-plane steps at tolerance
    # 0; a tiny cut's coarse schedule from many starts.
    "many starts": ({"starts": 10**6}, 2000),
    "endless steps": (
        {"method": "plane", "max_iterations": sys.maxsize, "tolerance": 0.0, "starts": 64},
        2000,
    ),
    "tiny cut": ({"max_distance": 1e-170, "starts": 10**4}, 2000),
}


@pytest.mark.parametrize("how", ["raise", "signal"])
@pytest.mark.parametrize("call", sorted(LONG_CALLS))
@pytest.mark.usefixtures("python_sigint")
def test_an_interrupt_stops_every_long_call(call, how):
    """The first progress call interrupts (raising KeyboardInterrupt, or signalling
    SIGINT): the call raises at once, after no further progress call."""
    kwargs, n = LONG_CALLS[call]
    src = _egg(n, 25)
    calls, progress = _interrupt_first_call(how)
    with pytest.raises(KeyboardInterrupt):
        sm.icp(src, src @ _turn(3, 40).T, progress=progress, **kwargs)
    assert calls == [0]


def test_cli_names_its_own_options(tmp_path):
    src = _egg(200, 26)
    for name, pts in (("a.csv", src), ("b.csv", src @ _turn(3, 5).T)):
        np.savetxt(tmp_path / name, pts)
    cli = [sys.executable, "-m", "shapematch", "align", "a.csv", "b.csv", "--icp"]
    out = subprocess.run([*cli, "--scale", "--plane"], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 2 and "--scale" in out.stderr and "--plane" in out.stderr
    assert "scale=True" not in out.stderr and "Traceback" not in out.stderr
