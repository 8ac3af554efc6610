"""Figures of alignments, RMSD over frames and simulation animations (needs matplotlib:
``pip install 'shapematch[plot]'``)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["outline_edges", "plot_alignment", "plot_rmsd", "write_animation"]


def outline_edges(n: int) -> np.ndarray:
    """The ``(n, 2)`` edges of a closed outline of ``n`` points in order (point i to i+1,
    the last to the first), for :func:`plot_alignment`."""
    i = np.arange(n)
    return np.column_stack([i, np.roll(i, -1)])


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ImportError("figures need matplotlib: pip install 'shapematch[plot]'") from None
    return plt


def _draw(ax, source, target, *, labels, correspondences: bool, edges, dims=(0, 1)):
    from matplotlib.collections import LineCollection

    a, b = dims
    s, t = source[:, [a, b]], target[:, [a, b]]
    if correspondences:
        ax.add_collection(
            LineCollection(np.stack([s, t], axis=1), colors="0.75", linewidths=0.6, zorder=1)
        )
    # Many points: smaller dots, so that a structure stays readable.
    size = 9 if len(s) <= 500 else 2
    for pts, color, label in ((t, "#c0392b", labels[1]), (s, "#2471a3", labels[0])):
        if len(edges):
            ax.add_collection(
                LineCollection(pts[edges], colors=color, linewidths=1.2, alpha=0.6, zorder=2)
            )
        ax.scatter(pts[:, 0], pts[:, 1], s=size, color=color, label=label, zorder=3)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("xyz"[a])
    ax.set_ylabel("xyz"[b])


def plot_alignment(
    source: np.ndarray,
    target: np.ndarray,
    aligned: np.ndarray,
    paths: Sequence[str | os.PathLike[str]],
    *,
    names: tuple[str, str] = ("source", "target"),
    title: str = "",
    edges: np.ndarray | None = None,
) -> list[Path]:
    """Before (source and target, with correspondences) and after (aligned source on the
    target), side by side; 3D point sets as their xy and xz projections. ``edges``, ``(k, 2)``
    indices of points, are drawn as lines (an outline, a chain's trace, a mesh's edges);
    without them the points alone. Writes each of ``paths`` (the format from the extension:
    PNG, SVG, PDF ...) and returns them."""
    plt = _pyplot()
    edges = np.zeros((0, 2), dtype=np.intp) if edges is None else np.asarray(edges)
    d = source.shape[-1]
    views = [(0, 1)] if d == 2 else [(0, 1), (0, 2)]
    fig, axes = plt.subplots(
        len(views), 2, figsize=(10, 4.6 * len(views)), squeeze=False, constrained_layout=True
    )
    for row, dims in enumerate(views):
        _draw(
            axes[row, 0],
            source,
            target,
            labels=names,
            correspondences=True,
            edges=edges,
            dims=dims,
        )
        _draw(
            axes[row, 1],
            aligned,
            target,
            labels=(f"{names[0]}, aligned", names[1]),
            correspondences=True,
            edges=edges,
            dims=dims,
        )
        axes[row, 0].set_title("before")
        axes[row, 1].set_title("after")
    axes[0, 1].legend(loc="best", fontsize=8)
    axes[0, 0].legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    out = [Path(p) for p in paths]
    for p in out:
        fig.savefig(p, dpi=120)
    plt.close(fig)
    return out


def plot_rmsd(values: np.ndarray, path: str | os.PathLike[str], *, title: str = "") -> Path:
    """RMSD against frame index."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.5), constrained_layout=True)
    ax.plot(np.arange(len(values)), values, "-", lw=1)
    ax.set_xlabel("frame")
    ax.set_ylabel("RMSD after superposition")
    if title:
        ax.set_title(title)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def write_animation(
    frames: Sequence[np.ndarray],
    groups: Sequence[slice],
    path: str | os.PathLike[str],
    *,
    colors: Sequence[str] = (),
    view: tuple[float, float, float, float] | None = None,
    title: str = "",
    fps: int = 30,
    ground: float | None = None,
) -> Path:
    """Particles over time as an animation (``.gif`` with Pillow, ``.mp4`` with ffmpeg),
    each group of rows in its colour; 3D positions are shown from the side (x, y)."""
    plt = _pyplot()
    from matplotlib import animation

    out = Path(path)
    suffix = out.suffix.lower()
    writer: animation.AbstractMovieWriter
    if suffix == ".gif":
        writer = animation.PillowWriter(fps=fps)
    elif suffix == ".mp4":
        if not animation.writers.is_available("ffmpeg"):
            raise ValueError("writing .mp4 needs ffmpeg on the PATH; write a .gif instead")
        writer = animation.FFMpegWriter(fps=fps)
    else:
        raise ValueError(f"animations are .gif or .mp4, not '{suffix or out.name}'")
    fig, ax = plt.subplots(figsize=(6, 5), constrained_layout=True)
    if view is not None:
        ax.set_xlim(view[0], view[1])
        ax.set_ylim(view[2], view[3])
    ax.set_aspect("equal")
    if ground is not None:
        ax.axhline(ground, color="0.4", lw=1)
    palette = list(colors) or ["C0", "C1", "C2", "C3"]
    dots = [
        ax.scatter(frames[0][g, 0], frames[0][g, 1], s=6, color=palette[k % len(palette)])
        for k, g in enumerate(groups)
    ]
    label = ax.set_title(title)

    def update(i):
        for dot, g in zip(dots, groups):
            dot.set_offsets(frames[i][g, :2])
        label.set_text(f"{title}  (frame {i + 1}/{len(frames)})")
        return dots

    anim = animation.FuncAnimation(fig, update, frames=len(frames), blit=False)
    anim.save(str(out), writer=writer)
    plt.close(fig)
    return out
