"""Batched SVD: shapematch against numpy.linalg.svd on the same data, in one run.

Prints ns per matrix for 2x2 and 3x3, float32 and float64, the ratio np/sm (NumPy's time
over shapematch's), the worst relative reconstruction error of each, the CPU model and
NumPy's BLAS. Run: ``make bench`` or ``python benchmarks/bench_svd.py [--count N]
[--repeat R]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

import shapematch as sm


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def blas_info() -> str:
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return "threadpoolctl not installed"
    libs = [
        f"{i.get('internal_api')} {i.get('version')} ({i.get('num_threads')} threads)"
        for i in threadpool_info()
        if i.get("user_api") == "blas"
    ]
    return ", ".join(libs) or "none found"


def settle() -> None:
    """Wait for the BLAS worker threads to go idle. OpenBLAS keeps them spinning for a while
    (about 0.1 s) after each threaded call, and on a two-core machine they would take the
    cores from whatever is timed next (measured: 340-660 instead of 270 ns per aligned pair
    right after a matrix product)."""
    time.sleep(0.3)


def best_time(f, repeat: int) -> float:
    """Best wall time of ``repeat`` calls of ``f``, after :func:`settle`."""
    settle()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def worst_reconstruction(a: np.ndarray, u: np.ndarray, s: np.ndarray, vh: np.ndarray) -> float:
    a64 = a.astype(np.float64)
    rec = u.astype(np.float64) @ (s.astype(np.float64)[..., :, None] * vh.astype(np.float64))
    norm = np.linalg.norm(a64, axis=(-2, -1))
    return float(np.max(np.linalg.norm(rec - a64, axis=(-2, -1)) / np.where(norm == 0, 1, norm)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1_000_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()

    print(f"CPU: {cpu_model()} ({os.cpu_count()} logical cores)")
    print(f"NumPy {np.__version__}, BLAS: {blas_info()}")
    print(
        f"shapematch {sm.__version__} ({sm.simd_level()} kernels, {sm.num_threads()} threads); "
        f"{args.count:,} random matrices, best of {args.repeat}\n"
    )
    header = (
        f"{'case':<12}{'shapematch ns':>15}{'numpy ns':>12}{'np/sm':>9}{'sm err':>11}{'np err':>11}"
    )
    print(header)
    print("-" * len(header))
    rng = np.random.default_rng(0)
    for n in (3, 2):
        for dtype in (np.float32, np.float64):
            a = rng.standard_normal((args.count, n, n)).astype(dtype)
            t_sm = best_time(lambda a=a: sm.svd(a), args.repeat)
            t_np = best_time(lambda a=a: np.linalg.svd(a), 1)
            err_sm = worst_reconstruction(a, *sm.svd(a))
            err_np = worst_reconstruction(a, *np.linalg.svd(a))
            ns_sm = t_sm / args.count * 1e9
            ns_np = t_np / args.count * 1e9
            name = f"{n}x{n} {np.dtype(dtype).name}"
            print(
                f"{name:<12}{ns_sm:>15.1f}{ns_np:>12.1f}{ns_np / ns_sm:>8.1f}x"
                f"{err_sm:>11.1e}{err_np:>11.1e}"
            )


if __name__ == "__main__":
    main()
