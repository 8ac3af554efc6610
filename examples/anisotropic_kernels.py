"""Anisotropic kernels (Yu & Turk 2013)
====================================

Anisotropic particle kernels (Yu & Turk 2013) for a 2D particle blob, drawn as ellipses
beside the isotropic kernels. Writes ``anisotropic_kernels.png`` (or the path given).

    python examples/anisotropic_kernels.py [OUT.png]
"""

from __future__ import annotations

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import EllipseCollection

import shapematch as sm


def blob(rng: np.random.Generator) -> np.ndarray:
    """A pool of fluid particles with a thin sheet and a few droplets above it."""
    pool = rng.uniform((-1.0, 0.0), (1.0, 0.4), (900, 2))
    sheet = np.column_stack([rng.uniform(-0.3, 0.5, 120), 0.55 + 0.02 * rng.standard_normal(120)])
    drops = rng.uniform((-0.8, 0.75), (0.8, 0.95), (12, 2))
    return np.vstack([pool, sheet, drops])


RADIUS = 0.12


def compute() -> dict[str, np.ndarray]:
    """The particles, their smoothed centres and kernel ellipses: the data the figure draws."""
    x = blob(np.random.default_rng(7))
    # k_s scales a full neighbourhood's covariance to about 1 (the paper's 1400 is for its
    # own units): here the inverse of the median largest singular value.
    probe = sm.anisotropy(x, RADIUS, n_eps=6, k_s=1.0)
    full = 1.0 / np.linalg.eigvalsh(probe.kernels)[:, 0] / (RADIUS / 2)
    res = sm.anisotropy(x, RADIUS, n_eps=6, k_s=1.0 / np.median(full))
    # The kernel's support {r : |G r| <= 1} is the ellipse with semi-axes 1/λ(G).
    lam, vec = np.linalg.eigh(res.kernels)
    angle = np.degrees(np.arctan2(vec[:, 1, 0], vec[:, 0, 0]))
    return {"particles": x, "centers": res.centers, "semi_axes": 1 / lam, "angle": angle}


def draw(data: dict[str, np.ndarray], out: str) -> None:
    x = data["particles"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), constrained_layout=True)
    for ax, title in zip(axes, ("isotropic kernels", "anisotropic kernels (Yu & Turk 2013)")):
        ax.set_title(title)
        ax.set_aspect("equal")
        ax.set_xlim(-1.1, 1.1)
        ax.set_ylim(-0.1, 1.05)
    h = RADIUS / 2
    iso = EllipseCollection(
        np.full(len(x), 2 * h),
        np.full(len(x), 2 * h),
        0,
        units="xy",
        offsets=x,
        offset_transform=axes[0].transData,
        facecolors="#2471a355",
        edgecolors="none",
    )
    axes[0].add_collection(iso)
    aniso = EllipseCollection(
        2 * data["semi_axes"][:, 0],
        2 * data["semi_axes"][:, 1],
        data["angle"],
        units="xy",
        offsets=data["centers"],
        offset_transform=axes[1].transData,
        facecolors="#c0392b55",
        edgecolors="none",
    )
    axes[1].add_collection(aniso)
    for ax in axes:
        ax.scatter(x[:, 0], x[:, 1], s=1, color="k")
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    out = sys.argv[1] if len(sys.argv) > 1 else "anisotropic_kernels.png"
    data = compute()
    draw(data, out)
    print(f"wrote {out}: {len(data['particles'])} particles, radius {RADIUS}")


if __name__ == "__main__":
    main()
