"""Registration without correspondences: ``sm.icp`` against Open3D's ``registration_icp``,
side by side in one run, point-to-point and point-to-plane.

Data: two seeded, area-weighted samplings of the surface of PyVista's ``airplane.ply``
(``--points`` each, default 10⁵), the target turned by 10° and moved; the target's normals
are its faces' normals, given to both. Both start from the identity with the same
``max_distance`` (``--max-distance``, a fraction of the size: 5 % by default, which the 10°
turn's displacements fit under; at 1 %, 95 % of the points start without a partner,
neither library converges in 100 iterations, and the time goes into searches far from
every target point). Four timings each, best of ``--repeat``:

* tree build: the same call with only 4 source points and 0 iterations (the target's order,
  k-d tree and grid of cells and the checks, on their own);
* setup: 0 iterations (the k-d tree and one pass of pairs);
* per iteration: at most 30 iterations at a tolerance of 0, minus the setup, over the
  iterations made: ours stops where the pose no longer changes at all, and Open3D is then
  given as many iterations as ours made (the first iterations, far from the fit, cost
  the most, so both average over the same ones);
* to convergence: each with its own stopping rule (ours: the objective's relative change
  ≤ 1e-6; Open3D's: fitness and RMSE relative changes ≤ 1e-6), at most 100 iterations,
  tree build included, and the final objectives, both evaluated by SciPy.

The ratio is Open3D's time over ours (above 1: ours is faster). On a shared machine, run it
when idle: both libraries use every core.

Run: ``python benchmarks/bench_icp.py [--points N] [--repeat R] [--max-distance F]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import time
from pathlib import Path

import numpy as np
import plyfile
from bench_svd import settle
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

import shapematch as sm


def airplane() -> tuple[np.ndarray, np.ndarray]:
    spec = importlib.util.find_spec("pyvista")
    assert spec is not None and spec.submodule_search_locations, "pip install pyvista"
    data = plyfile.PlyData.read(Path(spec.submodule_search_locations[0]) / "examples/airplane.ply")
    v = data["vertex"]
    faces = np.array([f for f in data["face"]["vertex_indices"] if len(f) == 3])
    return np.c_[v["x"], v["y"], v["z"]].astype(np.float64), faces


def sample(vertices, faces, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points uniform on the surface (faces drawn by area) and their faces' normals."""
    rng = np.random.default_rng(seed)
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    cross = np.cross(b - a, c - a)
    area = np.linalg.norm(cross, axis=1)
    keep = area > 0
    a, b, c, cross, area = a[keep], b[keep], c[keep], cross[keep], area[keep]
    f = rng.choice(len(area), n, p=area / area.sum())
    u, v = rng.random((2, n))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    points = a[f] + u[:, None] * (b[f] - a[f]) + v[:, None] * (c[f] - a[f])
    return points, cross[f] / area[f, None]


def best(f, repeat: int):
    settle()
    t_best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f()
        t_best = min(t_best, time.perf_counter() - t0)
    return t_best, out


def objective(src, tgt, normals, m, md, plane: bool) -> float:
    y = src @ m[:3, :3].T + m[:3, 3]
    d, j = cKDTree(tgt).query(y)
    r2 = np.einsum("ni,ni->n", y - tgt[j], normals[j]) ** 2 if plane else d * d
    return float(np.mean(np.where(d <= md, r2, md * md)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--max-distance", type=float, default=0.05, help="fraction of the size")
    args = ap.parse_args()
    import open3d

    reg = open3d.pipelines.registration
    vertices, faces = airplane()
    src, _ = sample(vertices, faces, args.points, 1)
    tgt, normals = sample(vertices, faces, args.points, 2)
    size = float(np.linalg.norm(vertices.max(0) - vertices.min(0)))
    turn = Rotation.from_rotvec(np.radians(10) * np.array([0.3, -1.0, 0.5]) / 1.16).as_matrix()
    tgt = tgt @ turn.T + 0.01 * size
    normals = normals @ turn.T
    md = args.max_distance * size
    init = np.eye(4)

    def cloud(x, n=None):
        pc = open3d.geometry.PointCloud()
        pc.points = open3d.utility.Vector3dVector(x)
        if n is not None:
            pc.normals = open3d.utility.Vector3dVector(n)
        return pc

    o_src, o_tgt = cloud(src), cloud(tgt, normals)
    print(
        f"{args.points} points each, airplane.ply surface; shapematch {sm.num_threads()} "
        f"threads, Open3D {open3d.__version__} ({os.cpu_count()} cores); max_distance "
        f"{md:.4g} ({args.max_distance:.0%} of the size)"
    )
    print(f"{'':8s} {'':16s} {'shapematch':>12s} {'Open3D':>12s} {'ratio':>7s}")
    for method in ("point", "plane"):
        est = (
            reg.TransformationEstimationPointToPoint()
            if method == "point"
            else reg.TransformationEstimationPointToPlane()
        )
        nrm = normals if method == "plane" else None

        def ours(iterations, tol, method=method, nrm=nrm, source=src):
            return sm.icp(
                source,
                tgt,
                init=init,
                method=method,
                normals=nrm,
                max_distance=md,
                max_iterations=iterations,
                tolerance=tol,
            )

        def theirs(iterations, tol, est=est, source=o_src):
            criteria = reg.ICPConvergenceCriteria(tol, tol, iterations)
            return reg.registration_icp(source, o_tgt, md, init, est, criteria)

        # The tree on its own: the same call with 4 source points and no iterations.
        st, _ = best(lambda: ours(0, 0.0, source=src[:4]), args.repeat)
        ot, _ = best(lambda: theirs(0, 0.0, source=cloud(src[:4])), args.repeat)
        s0, _ = best(lambda: ours(0, 0.0), args.repeat)
        o0, _ = best(lambda: theirs(0, 0.0), args.repeat)
        s30, made = best(lambda: ours(30, 0.0), args.repeat)
        # Open3D makes as many iterations as ours did: the same steps from the same start
        # (the first ones, far from the fit, cost the most in both).
        k = max(made.iterations, 1)
        ok, _ = best(lambda k=k: theirs(k, 0.0), args.repeat)
        sc, fit = best(lambda: ours(100, 1e-6), args.repeat)
        oc, res = best(lambda: theirs(100, 1e-6), args.repeat)
        rows = [
            ("tree build", st, ot),
            ("setup", s0, o0),
            ("per iteration", (s30 - s0) / k, (ok - o0) / k),
            ("to convergence", sc, oc),
        ]
        for label, a, b in rows:
            print(f"{method:8s} {label:16s} {a * 1e3:10.2f}ms {b * 1e3:10.2f}ms {b / a:6.2f}x")
        f_ours = objective(src, tgt, normals, fit.matrix, md, method == "plane")
        f_o3d = objective(src, tgt, normals, np.asarray(res.transformation), md, method == "plane")
        print(
            f"{method:8s} {'objective':16s} {f_ours:12.5g} {f_o3d:12.5g}   "
            f"(ours after {fit.iterations} iterations, {fit.status})"
        )


if __name__ == "__main__":
    main()
