"""Point-set alignment: shapematch against NumPy and scipy on the same data, in one run.

Two workloads: one ``align`` call on a 100-point 3D pair from Python (latency, validation and
result construction included), and a batch of 10⁴ pairs × 100 points in float64 (throughput).
Prints µs or ns per pair and the ratio to shapematch. Run:
``python benchmarks/bench_align.py [--pairs N]``.
"""

from __future__ import annotations

import argparse
import timeit

import numpy as np
from bench_svd import settle

import shapematch as sm


def numpy_kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The textbook float64 NumPy Kabsch (one pair)."""
    cs, cd = src.mean(0), dst.mean(0)
    h = (src - cs).T @ (dst - cd)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1, 1, d]) @ u.T


def numpy_kabsch_batched(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Kabsch vectorised over a (B, n, 3) batch: the best plain-NumPy way."""
    xs = src - src.mean(1, keepdims=True)
    xd = dst - dst.mean(1, keepdims=True)
    h = np.swapaxes(xs, 1, 2) @ xd
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2)))
    fix = np.ones((len(src), 3))
    fix[:, 2] = d
    return np.swapaxes(vt, 1, 2) @ (fix[:, :, None] * np.swapaxes(u, 1, 2))


def per_call(f, number: int) -> float:
    """Best time per call over 5 runs of ``number`` calls, after ``settle``."""
    settle()
    return min(timeit.repeat(f, number=number, repeat=5)) / number


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=10_000)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    src = rng.standard_normal((100, 3))
    rot = sm.polar(rng.standard_normal((3, 3))).rotation
    dst = src @ rot.T + 1 + 0.01 * rng.standard_normal((100, 3))

    rows = [("shapematch.align", per_call(lambda: sm.align(src, dst), 20_000))]
    rows.append(("shapematch.rmsd", per_call(lambda: sm.rmsd(src, dst), 20_000)))
    rows.append(("numpy Kabsch", per_call(lambda: numpy_kabsch(src, dst), 2_000)))
    try:
        from scipy.spatial.transform import Rotation

        def scipy_align():
            return Rotation.align_vectors(dst - dst.mean(0), src - src.mean(0))

        rows.append(("scipy align_vectors", per_call(scipy_align, 2_000)))
    except ImportError:
        pass
    base = rows[0][1]
    print("one call, 100-point 3D pair, float64 (validation and results included)")
    for name, t in rows:
        print(f"  {name:<24}{t * 1e6:9.2f} µs   {t / base:7.1f}x")

    b = args.pairs
    srcs = rng.standard_normal((b, 100, 3))
    rots = sm.polar(rng.standard_normal((b, 3, 3))).rotation
    dsts = srcs @ np.swapaxes(rots, 1, 2) + rng.standard_normal((b, 1, 3))
    t_sm = per_call(lambda: sm.align(srcs, dsts), 3) / b
    t_np = per_call(lambda: numpy_kabsch_batched(srcs, dsts), 3) / b
    r_sm = sm.align(srcs, dsts).rotation
    err = float(np.abs(r_sm - rots).max())
    print(f"\nbatch of {b:,} pairs x 100 points, float64, per pair")
    name = "shapematch.align"
    print(f"  {name:<24}{t_sm * 1e9:9.0f} ns   {1.0:7.1f}x   (max |R - R_true| {err:.1e})")
    print(f"  {'numpy batched Kabsch':<24}{t_np * 1e9:9.0f} ns   {t_np / t_sm:7.1f}x")


if __name__ == "__main__":
    main()
