"""Generalized Procrustes analysis: shapematch against ktch on the same data, in one run.

Two workloads, both full GPA (unit centroid size, ktch's default tol 1e-7 for both):
ktch's own mosquito wings (127 shapes × 18 landmarks, 2D) and a synthetic set of 10⁵
shapes × 50 landmarks in 3D (noisy copies of one shape, turned, scaled and moved at
random). ktch aligns one shape at a time with scipy; on the synthetic set it is timed on
the first ``--peer-shapes`` shapes (default 10⁴; its time grows linearly with the count),
next to shapematch on the same subset, and shapematch alone on the whole set. Prints the
best of ``--repeat`` runs and the ratio to shapematch. Run:
``python benchmarks/bench_procrustes.py [--shapes N] [--peer-shapes M] [--repeat R]``.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from bench_svd import settle

import shapematch as sm


def best(f, repeat: int) -> tuple[float, object]:
    """Best wall time of ``repeat`` calls of ``f`` (after ``settle``), and its last result."""
    settle()
    t_best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f()
        t_best = min(t_best, time.perf_counter() - t0)
    return t_best, out


def synthetic(k: int, n: int, rng: np.random.Generator) -> np.ndarray:
    base = rng.standard_normal((n, 3))
    turns = sm.polar(rng.standard_normal((k, 3, 3))).rotation
    noisy = base + 0.05 * rng.standard_normal((k, n, 3))
    size = rng.uniform(0.5, 2.0, (k, 1, 1))
    return size * noisy @ np.swapaxes(turns, 1, 2) + rng.normal(0, 5, (k, 1, 3))


def ktch_gpa(x: np.ndarray):
    from ktch.landmark import GeneralizedProcrustesAnalysis

    gpa = GeneralizedProcrustesAnalysis(n_dim=x.shape[-1])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gpa.fit_transform(x.reshape(len(x), -1)).reshape(x.shape), gpa.mu_


def compare(label: str, x: np.ndarray, repeat: int) -> float:
    """Prints both times and the ratio; returns ktch's time per shape."""
    t_sm, ours = best(lambda: sm.procrustes(x), repeat)
    t_kt, (aligned, mu) = best(lambda: ktch_gpa(x), repeat)
    # Same result up to the orientation of the consensus (one rotation of everything).
    d = x.shape[-1]
    u, _, vt = np.linalg.svd(mu.T @ ours.consensus)
    q = u @ vt
    err = float(np.abs(ours.aligned @ q.T - aligned).max())
    print(f"{label}: {len(x):,} shapes x {x.shape[1]} landmarks, {d}D")
    print(f"  {'shapematch.procrustes':<24}{t_sm * 1e3:10.2f} ms   {1.0:7.1f}x")
    print(f"  {'ktch GPA':<24}{t_kt * 1e3:10.2f} ms   {t_kt / t_sm:7.1f}x   (max |Δ| {err:.1e})")
    return t_kt / len(x)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shapes", type=int, default=100_000)
    parser.add_argument("--peer-shapes", type=int, default=10_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    try:
        from ktch.datasets import load_landmark_mosquito_wings
    except ImportError:
        raise SystemExit("this benchmark needs ktch: pip install ktch") from None

    compare("mosquito wings", load_landmark_mosquito_wings().coords, args.repeat)
    x = synthetic(args.shapes, 50, np.random.default_rng(0))
    peer = compare("synthetic subset", x[: args.peer_shapes], 1)
    t_sm, result = best(lambda: sm.procrustes(x), args.repeat)
    ours = t_sm / len(x)
    print(f"synthetic: {len(x):,} shapes x 50 landmarks, 3D ({result.iterations} iterations)")
    print(f"  {'shapematch.procrustes':<24}{t_sm * 1e3:10.2f} ms   {ours * 1e6:8.2f} µs/shape")
    print(
        f"  {'ktch GPA (subset)':<24}{'':13}{peer * 1e6:8.2f} µs/shape   {peer / ours:7.1f}x"
        "   (per shape: ktch on the subset, shapematch on the whole set)"
    )


if __name__ == "__main__":
    main()
