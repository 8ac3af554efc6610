"""Independent float64 references: NumPy/LAPACK and closed forms, no shapematch code."""

from __future__ import annotations

import numpy as np


def rotation(n: int, rng: np.random.Generator) -> np.ndarray:
    """A uniformly random proper rotation (QR of a Gaussian matrix, signs fixed)."""
    q, r = np.linalg.qr(rng.standard_normal((n, n)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def with_singular_values(s, rng: np.random.Generator) -> np.ndarray:
    """``Q1 diag(s) Q2ᵀ`` for random rotations: a matrix whose singular values are ``|s|``."""
    s = np.asarray(s, dtype=np.float64)
    n = s.size
    return rotation(n, rng) @ np.diag(s) @ rotation(n, rng).T


def adversarial(n: int, eps: float, rng: np.random.Generator) -> list[tuple[str, np.ndarray]]:
    """The accuracy contract's input classes, as float64 matrices."""
    se = np.sqrt(eps)
    spectra = {
        "rank0": [0, 0, 0],
        "rank1": [1, 0, 0],
        "rank2": [2, 1, 0],
        "repeated": [1, 1, 1],
        "repeated_top": [2, 2, 1],
        "repeated_bottom": [2, 1, 1],
        "nearly_repeated": [1, 1 - 4 * eps, 1 - 8 * eps],
        "sqrt_eps_zero": [1, se, 0],
        "sqrt_eps_eps": [1, se, eps],
        "reflection": [1, 1, -1],
        "scaled_reflection": [3, 2, -0.5],
    }
    out = []
    for name, s in spectra.items():
        s = np.array(s[:n], dtype=np.float64)
        for k in range(3):
            out.append((f"{name}/{k}", with_singular_values(s, rng)))
        out.append((f"{name}/diagonal", np.diag(s)))
    for k in range(3):
        r = rotation(n, rng)
        out.append((f"rotation/{k}", 2.5 * r))
        out.append((f"reflected_rotation/{k}", r @ np.diag([-1.0] + [1.0] * (n - 1))))
    perm = np.zeros((n, n))
    for i in range(n):
        perm[i, (i + 1) % n] = -1.0 if i % 2 == 0 else 1.0
    out.append(("signed_permutation", perm))
    g = rng.standard_normal((n, n))
    out.append(("symmetric", g + g.T))
    zr = g.copy()
    zr[-1] = 0
    out.append(("zero_row", zr))
    zc = g.copy()
    zc[:, 0] = 0
    out.append(("zero_column", zc))
    out.append(("general", g))
    return out


def scales(dtype) -> list[float]:
    return [1.0, 1e-30, 1e30] if dtype == np.float32 else [1.0, 1e-300, 1e300]


def fro_norm(a: np.ndarray) -> np.ndarray:
    """‖A‖_F of each matrix, without overflow or underflow (entries up to 1e308)."""
    m = np.abs(a).max(axis=(-2, -1), keepdims=True)
    m = np.where(m == 0, 1.0, m)
    return np.linalg.norm(a / m, axis=(-2, -1)) * m[..., 0, 0]


def unit(a: np.ndarray) -> np.ndarray:
    """‖A‖_F shaped to divide A by (1 for zero matrices)."""
    n = fro_norm(a)
    return np.where(n == 0, 1.0, n)[..., None, None]


def unit_det(a: np.ndarray) -> np.ndarray:
    """det(A/‖A‖_F): the sign of det A without underflow."""
    return np.linalg.det(a / unit(a))


def umeyama(src: np.ndarray, dst: np.ndarray, w=None, scale=False, reflection=False):
    """Weighted Kabsch/Umeyama in float64 with numpy.linalg.svd (Umeyama 1991, eq. 34-42).

    Returns (R, t, c, rmsd) with dst ≈ c R src + t.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    n, d = src.shape
    w = np.ones(n) if w is None else np.asarray(w, dtype=np.float64)
    wn = w / w.sum()
    mu_s, mu_d = wn @ src, wn @ dst
    xs, xd = src - mu_s, dst - mu_d
    cov = (xd * wn[:, None]).T @ xs  # Σ w (dst')(src')ᵀ, Umeyama's Σ_xy
    u, s, vt = np.linalg.svd(cov)
    sign = np.eye(d)
    if not reflection and np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[-1, -1] = -1
    r = u @ sign @ vt
    var = (wn * (xs**2).sum(axis=1)).sum()
    c = np.trace(np.diag(s) @ sign) / var if scale else 1.0
    t = mu_d - c * r @ mu_s
    res = dst - (c * src @ r.T + t)
    return r, t, c, np.sqrt((wn * (res**2).sum(axis=1)).sum())
