"""Voxel downsampling: ``sm.downsample`` against Open3D's ``voxel_down_sample`` and
small_gicp's ``voxelgrid_sampling`` (each where installed), on 10⁶ points.

The points: 10⁶ uniform in a 10 m cube, float64. Voxels of 0.05, 0.2 and 1 m (about 8·10⁶
possible cells, so nearly one point each; 1.25·10⁵ cells; 10³ cells). Each peer gets its
own input type built outside the timing (an Open3D ``PointCloud``; small_gicp takes the
NumPy array). Median of ``--rounds`` calls, alternated. shapematch's grid is anchored half
a voxel below the points' minimum, as Open3D anchors its own, so that both have the same
cells. Open3D's cells come in its own order; the check compares the sorted centroids with
ours (to 1e-9 m: Open3D sums the coordinates, we sum offsets from each cell's first
point). Threads: shapematch's ``--threads``; Open3D's voxel downsampling runs on one thread.

Run: ``python benchmarks/bench_downsample.py [--threads 2] [--rounds 5]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import shapematch as sm


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    sm.set_num_threads(args.threads)
    p = np.random.default_rng(0).random((1_000_000, 3)) * 10.0
    peers = {}
    try:
        import open3d as o3d

        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
        peers["open3d"] = lambda v: np.asarray(cloud.voxel_down_sample(v).points)
    except ImportError:
        print("open3d is not installed: no Open3D column")
    try:
        import small_gicp

        peers["small_gicp"] = lambda v: small_gicp.voxelgrid_sampling(
            p, v, num_threads=args.threads
        ).points()[:, :3]
    except ImportError:
        print("small_gicp is not installed: no small_gicp column")
    # Open3D anchors its grid half a voxel below the points' minimum: the same cells.
    low = p.min(axis=0)
    print(f"10^6 points, float64, {args.threads} threads, median of {args.rounds}\n")
    print(
        f"{'voxel':>6}{'cells':>10}{'shapematch ms':>15}"
        + "".join(f"{k + ' ms':>16}{'ratio':>8}" for k in peers)
    )
    for voxel in (0.05, 0.2, 1.0):
        times: dict[str, list[float]] = {"shapematch": [], **{k: [] for k in peers}}
        out = {}
        calls = {"shapematch": lambda v: sm.downsample(p, v, origin=low - v / 2), **peers}
        for _ in range(args.rounds):
            for name, call in calls.items():
                t0 = time.perf_counter()
                out[name] = call(voxel)
                times[name].append(time.perf_counter() - t0)
        ours = statistics.median(times["shapematch"])
        row = f"{voxel:>6}{len(out['shapematch']):>10,}{ours * 1e3:>15.1f}"
        for name in peers:
            theirs = statistics.median(times[name])
            row += f"{theirs * 1e3:>16.1f}{theirs / ours:>7.2f}x"
            a = np.sort(out["shapematch"].view("f8,f8,f8"), axis=0).view(np.float64)
            b = np.sort(np.ascontiguousarray(out[name]).view("f8,f8,f8"), axis=0).view(np.float64)
            if a.shape != b.shape or np.abs(a - b).max() > 1e-9:
                row += " (differs)"
        print(row)


if __name__ == "__main__":
    main()
