"""Decomposing a batch
===================

Decompose a generated batch of matrices and report the worst errors and the speed ratio.

Run it as ``python examples/decompose_batch.py`` (``make demo`` runs ``shapematch demo``, the
alignment of the bundled shapes, not this): 200,000 random 3x3 and 2x2 matrices (float32 and
float64), with the adversarial classes mixed in (rank-deficient, repeated singular values,
reflections, extreme scales), decomposed by shapematch; the script prints the worst error of
each guarantee relative to its bound, and how many times as long a ``numpy.linalg.svd`` call
takes on the same data.
"""

from __future__ import annotations

import time

import numpy as np

import shapematch as sm


def generate(n: int, count: int, dtype, rng: np.random.Generator) -> np.ndarray:
    """Random matrices with every tenth one rank-deficient, reflected, or badly scaled."""
    a = rng.standard_normal((count, n, n))
    a[::10, :, -1] = 0  # rank deficient
    a[1::10] *= np.array([1.0] * (n - 1) + [-1.0])  # reflected copies of random matrices
    a[2::10] = np.eye(n)  # repeated singular values
    big = 1e30 if dtype == np.float32 else 1e300
    a[3::10] *= big
    a[4::10] /= big
    return a.astype(dtype)


def worst(a: np.ndarray) -> dict[str, float]:
    """Worst error of each guarantee, in units of ε (the bound is 100)."""
    e = np.finfo(a.dtype).eps
    a64 = a.astype(np.float64)
    scale = np.abs(a64).max(axis=(-2, -1), keepdims=True)
    scale[scale == 0] = 1
    unit = a64 / scale
    norm = np.linalg.norm(unit, axis=(-2, -1))
    norm[norm == 0] = 1
    u, s, vh = (x.astype(np.float64) for x in sm.svd(a))
    rec = u @ (s[..., None] / scale * vh)
    eye = np.eye(a.shape[-1])
    ref = np.linalg.svd(unit, compute_uv=False)
    r, st = (x.astype(np.float64) for x in sm.polar(a))
    return {
        "svd reconstruction": float((np.linalg.norm(rec - unit, axis=(-2, -1)) / norm).max() / e),
        "orthogonality of U": float(np.abs(np.swapaxes(u, -1, -2) @ u - eye).max() / e),
        "singular values vs LAPACK": float(
            (np.abs(s / scale[..., 0] - ref).max(axis=-1) / np.maximum(ref[:, 0], 1e-300)).max() / e
        ),
        "polar RS = A": float(
            (np.linalg.norm(r @ (st / scale) - unit, axis=(-2, -1)) / norm).max() / e
        ),
    }


def main() -> None:
    rng = np.random.default_rng(2026)
    count = 200_000
    print(f"shapematch {sm.__version__}: {count:,} matrices per case, worst errors in units of ε")
    print("(the guaranteed bound is 100 ε for each)\n")
    for n in (3, 2):
        for dtype in (np.float32, np.float64):
            a = generate(n, count, dtype, rng)
            t0 = time.perf_counter()
            sm.svd(a)
            t_sm = time.perf_counter() - t0
            t0 = time.perf_counter()
            np.linalg.svd(a)
            t_np = time.perf_counter() - t0
            errs = worst(a)
            print(
                f"{n}x{n} {np.dtype(dtype).name}: {t_sm / count * 1e9:6.1f} ns/matrix, "
                f"numpy.linalg.svd takes {t_np / t_sm:5.1f}x as long"
            )
            for name, value in errs.items():
                status = "ok" if value <= 100 else "OVER BOUND"
                print(f"    {name:<28}{value:8.2f} ε  {status}")


if __name__ == "__main__":
    main()
