"""Procrustes analysis of lions and unicorns
=========================================

Generalized Procrustes analysis of the bundled lion and unicorn outlines and variants of
them: each outline bent by a smooth random deformation, then turned, scaled and moved, all
made here from a fixed seed. One ``sm.procrustes`` call superposes all of them; a PCA of
their tangent coordinates (``sm.procrustes_tangent``) separates lions from unicorns on the
first component. Writes ``procrustes_shapes.png`` (or the path given).

    python examples/procrustes_shapes.py [OUT.png]
"""

from __future__ import annotations

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import shapematch as sm
from shapematch._data import SHAPES, load_shape
from shapematch.plot import outline_edges

#: Variants of each outline, and the size of their deformation (of the outline's own size).
VARIANTS = 15
BEND = 0.03


def variants(outline: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` copies of a closed outline, each displaced by a sum of a few low
    harmonics along the outline (a smooth bend), then given a random pose and size."""
    n = len(outline)
    t = 2 * np.pi * np.arange(n) / n
    size = np.sqrt(((outline - outline.mean(0)) ** 2).sum())
    out = []
    for _ in range(count):
        bend = np.zeros_like(outline)
        for h in range(1, 5):
            a, b = rng.normal(0, BEND * size / (h * np.sqrt(n)), (2, 2))
            bend += np.outer(np.cos(h * t), a) + np.outer(np.sin(h * t), b)
        angle = rng.uniform(-np.pi, np.pi)
        turn = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        out.append(rng.uniform(0.5, 2.0) * (outline + bend) @ turn.T + rng.uniform(-3, 3, 2))
    return np.array(out)


def compute() -> dict[str, np.ndarray]:
    """The shapes, their superposition and the first two principal components of their
    tangent coordinates: the data the figure draws."""
    rng = np.random.default_rng(0)
    outlines = [load_shape(name) for name in SHAPES]
    shapes = np.concatenate(
        [np.concatenate([o[None], variants(o, VARIANTS, rng)]) for o in outlines]
    )
    groups = np.repeat(np.arange(len(outlines)), VARIANTS + 1)
    result = sm.procrustes(shapes)
    v = sm.procrustes_tangent(result).reshape(len(shapes), -1)
    v = v - v.mean(axis=0)
    u, s, vt = np.linalg.svd(v, full_matrices=False)
    # A fixed sign for each component: its largest loading positive (a sum of loadings can
    # be near zero, and then rounding alone would flip it).
    u = u * np.sign(vt[np.arange(len(vt)), np.abs(vt).argmax(axis=1)])
    return {
        "shapes": shapes,
        "groups": groups,
        "aligned": result.aligned,
        "consensus": result.consensus,
        "distances": result.distances,
        "iterations": np.array(result.iterations),
        "scores": (u * s)[:, :2],
        "explained": s[:2] ** 2 / (s**2).sum(),
    }


def draw(data: dict[str, np.ndarray], out: str) -> None:
    colors = ("#c0392b", "#2471a3")
    edges = outline_edges(data["shapes"].shape[1])
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8), constrained_layout=True)
    for pts, g in zip(data["shapes"], data["groups"]):
        axes[0].plot(*pts[np.r_[edges[:, 0], 0]].T, color=colors[g], lw=0.7, alpha=0.7)
    axes[0].set_title(f"{len(data['shapes'])} outlines as given")
    for pts, g in zip(data["aligned"], data["groups"]):
        axes[1].plot(*pts[np.r_[edges[:, 0], 0]].T, color=colors[g], lw=0.6, alpha=0.35)
    axes[1].plot(*data["consensus"][np.r_[edges[:, 0], 0]].T, color="k", lw=2, label="consensus")
    axes[1].legend(loc="lower right", fontsize=8)
    axes[1].set_title(f"superposed (full GPA, {int(data['iterations'])} iterations)")
    for g, name in enumerate(SHAPES):
        pc = data["scores"][data["groups"] == g]
        axes[2].scatter(pc[:, 0], pc[:, 1], s=18, color=colors[g], label=name)
    ex = data["explained"]
    axes[2].set_xlabel(f"PC1 ({100 * ex[0]:.1f} % of the shape variance)")
    axes[2].set_ylabel(f"PC2 ({100 * ex[1]:.1f} %)")
    axes[2].legend(fontsize=8)
    axes[2].set_title("PCA of the tangent coordinates")
    for ax in axes[:2]:
        ax.set_aspect("equal", adjustable="datalim")
    fig.savefig(out, dpi=90)
    plt.close(fig)


def main() -> None:
    out = sys.argv[1] if len(sys.argv) > 1 else "procrustes_shapes.png"
    data = compute()
    for g, name in enumerate(SHAPES):
        d = data["distances"][data["groups"] == g]
        print(f"{name}: mean full Procrustes distance to the consensus {d.mean():.4f}")
    print(f"PC1 explains {100 * data['explained'][0]:.1f} % of the shape variance")
    draw(data, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
