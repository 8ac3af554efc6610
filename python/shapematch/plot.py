"""Figures of alignments, RMSD over frames and simulation animations (needs matplotlib:
``pip install 'shapematch[plot]'``)."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

__all__ = [
    "ffmpeg_path",
    "outline_edges",
    "plot_alignment",
    "plot_procrustes",
    "plot_rmsd",
    "project",
    "write_animation",
]


def outline_edges(n: int) -> np.ndarray:
    """The edges of a closed outline of ``n`` points in order (point i to i+1, the last to
    the first), for :func:`plot_alignment`.

    Parameters
    ----------
    n : int
        The number of points.

    Returns
    -------
    ndarray, shape (n, 2)
        Pairs of point indices.

    Examples
    --------
    >>> from shapematch.plot import outline_edges
    >>> outline_edges(3)
    array([[0, 1],
           [1, 2],
           [2, 0]])
    """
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
            LineCollection(list(np.stack([s, t], axis=1)), colors="0.75", linewidths=0.6, zorder=1)
        )
    # Many points: smaller dots, so that a structure stays readable.
    size = 9 if len(s) <= 500 else 2
    for pts, color, label in ((t, "#c0392b", labels[1]), (s, "#2471a3", labels[0])):
        if len(edges):
            ax.add_collection(
                LineCollection(list(pts[edges]), colors=color, linewidths=1.2, alpha=0.6, zorder=2)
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
    target), side by side; 3D point sets as their xy and xz projections.

    Parameters
    ----------
    source, target, aligned : ndarray, shape (n, d), d in {2, 3}
        The point sets, ``aligned`` the source after its fit.
    paths : sequence of str or os.PathLike
        The files to write, each in the format its extension names (PNG, SVG, PDF ...).
    names : (str, str)
        The legend's names of source and target.
    title : str
        The figure's title.
    edges : ndarray, shape (k, 2), optional
        Indices of points drawn joined by lines (an outline, a chain's trace, a mesh's
        edges); without them the points alone.

    Returns
    -------
    list of Path
        ``paths``, written.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> out = pathlib.Path(tempfile.mkdtemp())
    >>> import numpy as np, shapematch as sm
    >>> from shapematch.plot import outline_edges, plot_alignment
    >>> square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    >>> target = square @ np.array([[0.0, -1.0], [1.0, 0.0]]) + 2.0
    >>> moved = sm.align(square, target).apply(square)
    >>> [p.name for p in plot_alignment(square, target, moved, [out / "fit.png"],
    ...                                 edges=outline_edges(4))]
    ['fit.png']
    """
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


def plot_procrustes(
    aligned: np.ndarray,
    consensus: np.ndarray,
    paths: Sequence[str | os.PathLike[str]],
    *,
    edges: np.ndarray | None = None,
    groups: np.ndarray | None = None,
    labels: Sequence[str] = (),
    title: str = "",
) -> list[Path]:
    """The shapes of a generalized Procrustes analysis: every aligned shape thin and faint,
    coloured by its group, and the consensus bold on top; 3D as the xy and xz projections.

    Parameters
    ----------
    aligned : ndarray, shape (K, n, d), d in {2, 3}
        The aligned shapes (:attr:`shapematch.ProcrustesResult.aligned`).
    consensus : ndarray, shape (n, d)
        The mean shape.
    paths : sequence of str or os.PathLike
        The files to write, each in the format its extension names.
    edges : ndarray, shape (k, 2), optional
        Points joined by lines, as in :func:`plot_alignment`.
    groups : ndarray, shape (K,), optional
        An integer group of each shape, which picks its colour.
    labels : sequence of str
        The legend's name of each group.
    title : str
        The figure's title.

    Returns
    -------
    list of Path
        ``paths``, written.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> out = pathlib.Path(tempfile.mkdtemp())
    >>> import numpy as np, shapematch as sm
    >>> from shapematch.plot import plot_procrustes
    >>> shapes = np.random.default_rng(0).standard_normal((5, 6, 2))
    >>> gpa = sm.procrustes(shapes)
    >>> [p.name for p in plot_procrustes(gpa.aligned, gpa.consensus, [out / "gpa.svg"])]
    ['gpa.svg']
    """
    plt = _pyplot()
    from matplotlib.collections import LineCollection

    edges = np.zeros((0, 2), dtype=np.intp) if edges is None else np.asarray(edges)
    groups = np.zeros(len(aligned), dtype=np.intp) if groups is None else np.asarray(groups)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    views = [(0, 1)] if aligned.shape[-1] == 2 else [(0, 1), (0, 2)]
    fig, axes = plt.subplots(
        1, len(views), figsize=(6 * len(views), 5.4), squeeze=False, constrained_layout=True
    )
    alpha = float(np.clip(15 / max(len(aligned), 1), 0.15, 0.8))
    for ax, (a, b) in zip(axes[0], views):
        for g in np.unique(groups):
            pts = aligned[groups == g][..., [a, b]]
            color = colors[int(g) % len(colors)]
            if len(edges):
                segments = pts[:, edges].reshape(-1, 2, 2)
                ax.add_collection(
                    LineCollection(list(segments), colors=color, linewidths=0.6, alpha=alpha)
                )
            label = labels[int(g)] if int(g) < len(labels) else None
            flat = pts.reshape(-1, 2)
            ax.scatter(flat[:, 0], flat[:, 1], s=6, color=color, alpha=alpha, lw=0)
            ax.scatter([], [], s=12, color=color, label=label)
        m = consensus[:, [a, b]]
        if len(edges):
            ax.add_collection(LineCollection(list(m[edges]), colors="k", linewidths=1.8))
        ax.scatter(m[:, 0], m[:, 1], s=14, color="k", zorder=3, label="consensus")
        ax.set_aspect("equal", adjustable="datalim")
        ax.autoscale_view()
        ax.set_xlabel("xyz"[a])
        ax.set_ylabel("xyz"[b])
        ax.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    out = [Path(p) for p in paths]
    for p in out:
        fig.savefig(p, dpi=120)
    plt.close(fig)
    return out


def plot_rmsd(
    values: np.ndarray,
    path: str | os.PathLike[str],
    *,
    title: str = "",
    superposed: bool = True,
) -> Path:
    """RMSD against frame index.

    Parameters
    ----------
    values : ndarray, shape (frames,)
        The RMSD of each frame.
    path : str or os.PathLike
        The file to write, in the format its extension names.
    title : str
        The figure's title.
    superposed : bool
        Whether the values are after superposition (the axis label says which).

    Returns
    -------
    Path
        ``path``, written.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> out = pathlib.Path(tempfile.mkdtemp())
    >>> import numpy as np
    >>> from shapematch.plot import plot_rmsd
    >>> plot_rmsd(np.linspace(0.0, 1.5, 20), out / "rmsd.png").name
    'rmsd.png'
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.5), constrained_layout=True)
    ax.plot(np.arange(len(values)), values, "-", lw=1)
    ax.set_xlabel("frame")
    ax.set_ylabel("RMSD after superposition" if superposed else "RMSD without superposition")
    if title:
        ax.set_title(title)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


#: The 3D view: turned about the vertical axis, then seen from above (degrees).
AZIMUTH, ELEVATION = -30.0, 20.0
#: Depth shades per colour: far particles fade toward the background, near ones are full.
SHADES = 12
_BACKGROUND, _GROUND, _GRID, _TEXT = (255, 255, 255), (228, 226, 220), (200, 197, 188), (0, 0, 0)


def ffmpeg_path() -> str | None:
    """The ffmpeg that writes ``.mp4`` animations, or None.

    Returns
    -------
    str or None
        Its path on the ``PATH``, or None where there is none (then animations are GIFs).

    Examples
    --------
    >>> from shapematch.plot import ffmpeg_path
    >>> ffmpeg_path() is None or ffmpeg_path().endswith("ffmpeg")
    True
    """
    import shutil

    return shutil.which("ffmpeg")


def project(points: np.ndarray, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Screen coordinates (right, up) and depth (toward the viewer) of points: 2D ones as
    they are (depth 0), 3D ones in the oblique view of :data:`AZIMUTH` and
    :data:`ELEVATION` about ``centre``, orthographic.

    Parameters
    ----------
    points : ndarray, shape (n, d), d in {2, 3}
        The points.
    centre : ndarray, shape (d,)
        The point the view turns about.

    Returns
    -------
    screen : ndarray, shape (n, 2)
        Right and up.
    depth : ndarray, shape (n,)
        Toward the viewer.

    Examples
    --------
    >>> import numpy as np
    >>> from shapematch.plot import project
    >>> screen, depth = project(np.array([[1.0, 2.0]]), np.zeros(2))
    >>> screen, depth
    (array([[1., 2.]]), array([0.]))
    """
    if points.shape[-1] == 2:
        return points - centre, np.zeros(points.shape[:-1])
    a, e = np.radians(AZIMUTH), np.radians(ELEVATION)
    x, y, z = np.moveaxis(points - centre, -1, 0)
    right = np.cos(a) * x + np.sin(a) * z
    toward = -np.sin(a) * x + np.cos(a) * z
    up = np.cos(e) * y - np.sin(e) * toward  # seen from above: nearer is lower
    depth = np.sin(e) * y + np.cos(e) * toward
    return np.stack([right, up], axis=-1), depth


def _rgb(color: str) -> tuple[int, int, int]:
    from matplotlib.colors import to_rgb

    r, g, b = to_rgb(color)
    return round(255 * r), round(255 * g), round(255 * b)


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
    labels: Sequence[str] = (),
    times: Sequence[float] | None = None,
    progress: Callable[[], None] | None = None,
    size: tuple[int, int] = (640, 480),
) -> Path:
    """Particles over time as an animation (``.gif`` with Pillow, ``.mp4`` with ffmpeg),
    each group of rows in its colour, named in a legend by ``labels``, with the simulated
    time ``times[i]`` (seconds) of each frame and the ``ground`` plane ``y = ground``.

    2D positions are drawn as they are; 3D ones in an oblique view from above (see
    :func:`project`), farther particles smaller and faded and drawn first, the ground a
    gridded plane. Particles are drawn straight into palette images (no figure per frame),
    which makes rendering cost about as much as writing the file.

    Parameters
    ----------
    frames : sequence of ndarray, each (n, d), d in {2, 3}
        The particles' positions at each frame.
    groups : sequence of slice
        The rows of each group (a body), drawn in its colour.
    path : str or os.PathLike
        The file to write, ``.gif`` or ``.mp4``.
    colors : sequence of str
        A matplotlib colour per group (default: matplotlib's cycle).
    view : (xmin, xmax, ymin, ymax), optional
        The shown part of the x-y plane (default: the particles' extent).
    title : str
        Written at the top.
    fps : int
        Frames per second.
    ground : float, optional
        The height of the ground plane ``y = ground``, drawn.
    labels : sequence of str
        The legend's name of each group.
    times : sequence of float, optional
        The simulated time of each frame (seconds), written on it.
    progress : callable, optional
        Called with no arguments after each frame.
    size : (int, int)
        Width and height in pixels.

    Returns
    -------
    Path
        ``path``, written.

    Raises
    ------
    ValueError
        For another extension, or ``.mp4`` without ffmpeg.
    ImportError
        Without Pillow (the extra ``shapematch[plot]``).

    Examples
    --------
    >>> import pathlib, tempfile
    >>> out = pathlib.Path(tempfile.mkdtemp())
    >>> import numpy as np
    >>> from shapematch.plot import write_animation
    >>> frames = [np.array([[0.0, 1.0 - t], [0.5, 1.0]]) for t in np.linspace(0.0, 1.0, 5)]
    >>> write_animation(frames, [slice(0, 2)], out / "drop.gif", ground=0.0).name
    'drop.gif'
    """
    try:
        from PIL import Image, ImageDraw, ImageFont
    except ImportError as e:
        import importlib.util

        # An installed Pillow that does not load (its library not mapped for want of memory,
        # say) is not a missing one.
        if importlib.util.find_spec("PIL") is not None:
            raise ImportError(f"Pillow is installed but could not be loaded: {e}") from None
        raise ImportError("animations need Pillow: pip install 'shapematch[plot]'") from None

    out = Path(path)
    suffix = out.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"animations are .gif or .mp4, not '{suffix or out.name}'")
    if suffix == ".mp4" and ffmpeg_path() is None:
        raise ValueError("writing .mp4 needs ffmpeg on the PATH; write a .gif instead")
    stack = [np.asarray(f, dtype=np.float64) for f in frames]
    dim = stack[0].shape[-1]
    every = np.concatenate(stack)
    lo, hi = every.min(axis=0), every.max(axis=0)
    if view is not None:
        lo[:2], hi[:2] = (view[0], view[2]), (view[1], view[3])
    if ground is not None:
        lo[1] = min(lo[1], ground)
    pad = 0.05 * (hi - lo).max()
    if dim == 3:
        lo[2], hi[2] = lo[2] - pad, hi[2] + pad
    centre = (lo + hi) / 2
    # Screen extent: the projected corners of the box the particles stay in.
    corners = np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(dim, -1).T
    flat, _ = project(corners, centre)
    depth_all = project(every, centre)[1]
    d_lo, d_hi = depth_all.min(), depth_all.max()
    s_lo, s_hi = flat.min(axis=0), flat.max(axis=0)
    width, height = size
    top = 28 + 16 * max(len(labels), 1)  # title and legend
    scale = min((width - 20) / (s_hi[0] - s_lo[0]), (height - top - 10) / (s_hi[1] - s_lo[1]))

    def pixels(screen: np.ndarray) -> np.ndarray:
        x = 10 + (screen[..., 0] - s_lo[0]) * scale
        y = height - 10 - (screen[..., 1] - s_lo[1]) * scale
        return np.stack([x, y], axis=-1)

    # Palette: 4 fixed entries, then SHADES depth shades of each group's colour.
    names = list(colors) or ["C0", "C1", "C2", "C3"]
    bases = [_rgb(names[k % len(names)]) for k in range(len(groups))]
    palette = [*_BACKGROUND, *_GROUND, *_GRID, *_TEXT]
    for base in bases:
        for j in range(SHADES):
            fade = 0.45 * (1 - j / (SHADES - 1)) if dim == 3 else 0.0
            palette += [round(c + fade * (b - c)) for c, b in zip(base, _BACKGROUND)]
    font = ImageFont.load_default(size=13)
    count = len(stack[0])
    # A particle's radius: a fraction of the mean spacing, so that bodies read as solids.
    first = pixels(project(stack[0], centre)[0])
    area = sum(np.prod(np.ptp(first[g], axis=0) + 1) for g in groups if len(first[g]))
    radius = float(np.clip(0.3 * np.sqrt(area / max(count, 1)), 1.2, 6.0))

    def base_image() -> Image.Image:
        im = Image.new("P", size, 0)
        im.putpalette(palette)
        draw = ImageDraw.Draw(im)
        if ground is not None and dim == 2:
            y = pixels(np.array([0.0, ground - centre[1]]))[1]
            draw.line([(0, y), (width, y)], fill=2, width=2)
        elif ground is not None:
            xs, zs = np.linspace(lo[0], hi[0], 9), np.linspace(lo[2], hi[2], 9)
            quad = np.array(
                [
                    [lo[0], ground, lo[2]],
                    [hi[0], ground, lo[2]],
                    [hi[0], ground, hi[2]],
                    [lo[0], ground, hi[2]],
                ]
            )
            draw.polygon([tuple(p) for p in pixels(project(quad, centre)[0])], fill=1)
            for x in xs:
                ends = np.array([[x, ground, lo[2]], [x, ground, hi[2]]])
                draw.line([tuple(p) for p in pixels(project(ends, centre)[0])], fill=2)
            for z in zs:
                ends = np.array([[lo[0], ground, z], [hi[0], ground, z]])
                draw.line([tuple(p) for p in pixels(project(ends, centre)[0])], fill=2)
        draw.text((10, 6), title, fill=3, font=font)
        for k, label in enumerate(labels[: len(groups)]):
            y = 26 + 16 * k
            draw.rectangle([10, y + 2, 20, y + 12], fill=4 + SHADES * k + SHADES - 1)
            draw.text((26, y), label, fill=3, font=font)
        return im

    owner = np.zeros(count, dtype=np.intp)
    for k, g in enumerate(groups):
        owner[g] = k
    background = base_image()

    def render(i: int) -> Image.Image:
        im = background.copy()
        draw = ImageDraw.Draw(im)
        screen, depth = project(stack[i], centre)
        xy = pixels(screen)
        rel = (depth - d_lo) / (d_hi - d_lo) if d_hi > d_lo else np.ones(count)
        shade = np.rint(rel * (SHADES - 1)).astype(np.intp)
        r = radius * (0.7 + 0.6 * rel) if dim == 3 else np.full(count, radius)
        fill = 4 + SHADES * owner + shade
        for j in np.argsort(depth, kind="stable"):  # far first, near over them
            x, y, rj = xy[j, 0], xy[j, 1], r[j]
            draw.ellipse([x - rj, y - rj, x + rj, y + rj], fill=int(fill[j]))
        if times is not None:
            stamp = f"t = {times[i]:.3f} s"
            draw.text((width - 10 - draw.textlength(stamp, font=font), 6), stamp, fill=3, font=font)
        if progress is not None:
            progress()
        return im

    duration = round(1000 / fps)
    if suffix == ".gif":
        # Pillow's GIF writer holds every frame's image until the last, and crashes (SIGSEGV,
        # Pillow 13) rather than raising where an allocation then fails: the room it needs is
        # taken and given back first, so that a full memory is a MemoryError here instead.
        np.ones((len(stack) + 16) * width * height, dtype=np.uint8)
        first_image = render(0)
        rest = (render(i) for i in range(1, len(stack)))
        first_image.save(out, save_all=True, append_images=rest, duration=duration, loop=0)
    else:
        _write_mp4(out, (render(i) for i in range(len(stack))), size, fps)
    return out


def _write_mp4(out: Path, images, size: tuple[int, int], fps: int) -> None:
    import subprocess

    cmd = [
        str(ffmpeg_path()),
        "-y",
        "-loglevel",
        "error",
        "-f",
        "rawvideo",
        "-pix_fmt",
        "rgb24",
        "-s",
        f"{size[0]}x{size[1]}",
        "-r",
        str(fps),
        "-i",
        "-",
        "-pix_fmt",
        "yuv420p",
        str(out),
    ]
    with subprocess.Popen(cmd, stdin=subprocess.PIPE) as proc:
        assert proc.stdin is not None
        for im in images:
            proc.stdin.write(im.convert("RGB").tobytes())
        proc.stdin.close()
        if proc.wait() != 0:
            raise ValueError(f"ffmpeg could not write {out}")
