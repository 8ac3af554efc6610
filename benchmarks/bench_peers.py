"""Batched SVD side by side: shapematch, numpy.linalg.svd and Eigen's JacobiSVD, same run.

Eigen is the C++ program ``benchmarks/peers/eigen_svd.cpp``, built here with g++ against
Debian's ``libeigen3-dev`` (``apt-get install libeigen3-dev``; skipped with a note when the
headers or g++ are missing), with ``-O3 -march=native -fopenmp`` and as many OpenMP threads
as shapematch uses. Each library decomposes its own 10⁶ standard-normal matrices (same
distribution); printed: ns per matrix, worst relative reconstruction error, and the ratio to
shapematch. Run: ``python benchmarks/bench_peers.py [--count N]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
from bench_svd import best_time, cpu_model, worst_reconstruction

import shapematch as sm

HERE = Path(__file__).resolve().parent
EIGEN = Path("/usr/include/eigen3")


def eigen_results(count: int) -> dict[str, tuple[float, float]]:
    if not (EIGEN / "Eigen").exists() or shutil.which("g++") is None:
        print("Eigen: skipped (needs g++ and libeigen3-dev)")
        return {}
    exe = HERE / "results" / "eigen_svd"
    exe.parent.mkdir(exist_ok=True)
    src = HERE / "peers" / "eigen_svd.cpp"
    if not exe.exists() or exe.stat().st_mtime < src.stat().st_mtime:
        subprocess.run(
            [
                "g++",
                "-O3",
                "-march=native",
                "-fopenmp",
                "-DNDEBUG",
                f"-I{EIGEN}",
                str(src),
                "-o",
                str(exe),
            ],
            check=True,
        )
    env = {**os.environ, "OMP_NUM_THREADS": str(sm.num_threads())}
    out = subprocess.run(
        [str(exe), str(count)], capture_output=True, text=True, env=env, check=True
    ).stdout
    return {
        name: (float(ns), float(err))
        for name, ns, err in (line.split() for line in out.splitlines())
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1_000_000)
    args = parser.parse_args()
    print(
        f"CPU: {cpu_model()}; shapematch {sm.simd_level()} kernels on {sm.num_threads()} threads;"
        f" {args.count:,} matrices per case\n"
    )
    eigen = eigen_results(args.count)
    rng = np.random.default_rng(0)
    print(f"{'case':<13}{'shapematch':>11}{'numpy':>14}{'Eigen':>14}   worst error: sm, np, Eigen")
    for n in (3, 2):
        for dtype in (np.float32, np.float64):
            a = rng.standard_normal((args.count, n, n)).astype(dtype)
            t_sm = best_time(lambda a=a: sm.svd(a), 3) / args.count * 1e9
            e_sm = worst_reconstruction(a, *sm.svd(a))
            t0 = time.perf_counter()
            res = np.linalg.svd(a)
            t_np = (time.perf_counter() - t0) / args.count * 1e9
            e_np = worst_reconstruction(a, *res)
            name = f"{n}x{n}_{np.dtype(dtype).name}"
            t_e, e_e = eigen.get(name, (float("nan"), float("nan")))
            print(
                f"{name:<13}{t_sm:>9.1f}ns{t_np:>8.0f} {t_np / t_sm:4.1f}x{t_e:>8.0f} "
                f"{t_e / t_sm:4.1f}x   {e_sm:.1e}, {e_np:.1e}, {e_e:.1e}"
            )


if __name__ == "__main__":
    main()
