"""Registration without known correspondences: iterative closest points (ICP).

``icp(source, target)`` finds the transform ``T(x) = scale * rotation @ x + translation``
that moves the point set ``source`` onto the point set ``target`` (``fit.apply(source) ≈
target``), pairing each moved source point with its nearest target point, as scans of one
object, two meshes of one part or a robot's depth frames need. The k-d tree, the iterations
and every start run in the compiled core with the GIL released.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shapematch import _core, _validate
from shapematch._align import apply_map, homogeneous, quaternion
from shapematch._validate import (
    c_aligned,
    choice,
    count,
    flag,
    input_error,
    real_array,
    single_pair,
)

__all__ = ["Registration", "icp"]


class Registration(NamedTuple):
    """The pose found by :func:`icp`, ``x ↦ scale · rotation · x + translation``, and how
    well the moved source sits on the target.

    Attributes
    ----------
    rotation : (d, d)
        A proper rotation.
    translation : (d,)
    scale : ()
        1 unless ``scale=True``.
    rmsd : ()
        ``√(Σ wᵢ dᵢ² / Σ wᵢ)`` over the final correspondences, ``dᵢ`` their distances and
        ``wᵢ`` the kernel's weights (1 without a kernel, when it equals ``inlier_rmse``);
        NaN without correspondences.
    fitness : ()
        The fraction of source points with a partner (a target point within
        ``max_distance``).
    inlier_rmse : ()
        ``√(Σ dᵢ² / m)`` over the ``m`` final correspondences (Open3D's ``inlier_rmse``);
        NaN without any.
    correspondences : (n,) int64
        Each source point's partner in the target, −1 for none.
    iterations : int
        Pose updates of the winning start at ``max_distance``: at most ``max_iterations``.
    converged : bool
        Whether the winning start met ``tolerance``.
    status : str
        Why the winning start stopped, or that it cannot be told from another:

        - ``"converged"``: the objective's relative change fell to ``tolerance``, at the
          pose returned;
        - ``"max_iterations"``: ``max_iterations`` updates were made first (none for 0);
        - ``"stalled"`` (point-to-plane): the steps settled at a pose whose objective is
          above an earlier pose's by more than ``tolerance`` (the linearised step cycles
          there); the earlier, better pose is returned;
        - ``"ambiguous"``: another start ended more than 5° away, within 1 % of the
          objective or within 3 standard errors of the per-point cost differences, so the
          points cannot tell the two poses apart (a symmetric shape, or too little overlap
          to tell); ``converged`` still says whether the winner met ``tolerance``;
        - ``"no_overlap"``: fewer than d + 1 correspondences;
        - ``"degenerate"``: the correspondences do not determine a pose (the kernel's
          weights all vanish, or the target's normals leave every direction free).

        Only ``"converged"`` means the pose is trustworthy, and then only as far as some
        start reached its basin (see :func:`icp`'s notes).
    objective : ()
        The objective the iterations minimise, at the final pose (see :func:`icp`).
    max_distance : ()
        The cut used (the default's value when none was given).
    start : int
        The index of the winning start.
    coarse_iterations : int
        Pose updates the winning start made at the coarser cuts of its schedule, before
        those counted in ``iterations`` (0 from ``init``; see :func:`icp`).

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> cloud = np.random.default_rng(0).standard_normal((300, 3))
    >>> reg = shapematch.icp(cloud, cloud + [0.05, 0.0, 0.0])
    >>> reg.status, bool(reg.rmsd < 1e-9)
    ('converged', True)
    """

    rotation: NDArray[np.floating]
    translation: NDArray[np.floating]
    scale: NDArray[np.floating]
    rmsd: NDArray[np.floating]
    fitness: NDArray[np.floating]
    inlier_rmse: NDArray[np.floating]
    correspondences: NDArray[np.int64]
    iterations: int
    converged: bool
    status: str
    objective: NDArray[np.floating]
    max_distance: NDArray[np.floating]
    start: int
    coarse_iterations: int = 0

    @property
    def matrix(self) -> NDArray[np.floating]:
        """The homogeneous ``(d+1, d+1)`` matrix of the transform."""
        return homogeneous(self.rotation * self.scale, self.translation)

    @property
    def quaternion(self) -> NDArray[np.floating]:
        """The rotation as a unit quaternion ``(x, y, z, w)``, scalar last as scipy's; in 2D,
        the rotation about the z axis."""
        return quaternion(self.rotation)

    def apply(self, points: ArrayLike) -> NDArray[np.floating]:
        """``scale · rotation · p + translation`` for points ``(..., n, d)``."""
        return apply_map(self.rotation * self.scale, self.translation, points)

    def inverse(self) -> Registration:
        """The inverse transform ``y ↦ (1/scale) · rotationᵀ · (y − translation)``; the
        pair statistics stay those of the forward fit, with ``rmsd``, ``inlier_rmse``,
        ``objective`` and ``max_distance`` in the source's units."""
        rt = self.rotation.T
        inv = np.asarray(1 / self.scale)
        return self._replace(
            rotation=rt,
            translation=-(rt @ self.translation) * inv,
            scale=inv,
            rmsd=np.asarray(self.rmsd * inv),
            inlier_rmse=np.asarray(self.inlier_rmse * inv),
            objective=np.asarray(self.objective * inv * inv),
            max_distance=np.asarray(self.max_distance * inv),
        )


def _cloud(a: ArrayLike, name: str) -> np.ndarray:
    p = real_array(a, name)
    if p.ndim != 2 or p.shape[-1] not in (2, 3) or p.shape[0] == 0:
        raise ValueError(f"{name} must have shape (n >= 1, 2 or 3), got shape {p.shape}")
    return p


def _rotation_ok(r: np.ndarray) -> bool:
    d = r.shape[-1]
    ortho = np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(d)).max(axis=(-2, -1))
    return bool(np.all((ortho <= 1e-5) & (np.linalg.det(r) > 0)))


def _init(init: object, d: int, scale: bool) -> tuple[np.ndarray, np.ndarray, float] | None:
    """``init`` (an :class:`Alignment`, a :class:`Registration` or a homogeneous
    ``(d+1, d+1)`` similarity matrix) as ``(R, t, c)`` in float64."""
    if init is None:
        return None
    m = np.asarray(getattr(init, "matrix", init))
    if m.dtype.kind not in "fiu":
        raise TypeError(f"init must be a transform or a matrix, got {type(init).__name__}")
    m = m.astype(np.float64)
    if m.shape != (d + 1, d + 1):
        raise ValueError(f"init must be a ({d + 1}, {d + 1}) matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError("init has NaN or infinite entries")
    linear = m[:d, :d]
    det = np.linalg.det(linear)
    bottom = np.zeros(d + 1)
    bottom[d] = 1
    c = float(np.abs(det) ** (1 / d))
    if det <= 0 or not np.array_equal(m[d], bottom) or not _rotation_ok(linear / c):
        raise ValueError(
            "init must be a rotation, a translation and a positive uniform scale (a proper "
            "similarity transform, last row 0 … 0 1)"
        )
    if not scale and abs(c - 1) > 1e-6:
        raise ValueError(f"init has scale {c:.6g}: pass scale=True to fit a scale")
    return c_aligned(linear / c), c_aligned(m[:d, d]), c


def _bounded(n: int, name: str) -> int:
    """``n``, refused beyond ``sys.maxsize`` (what the core's counts hold)."""
    if n > sys.maxsize:
        raise ValueError(f"{name} must be at most sys.maxsize ({sys.maxsize}), got {n}")
    return n


def _starts(starts: int | ArrayLike, d: int, init: object) -> tuple[int, np.ndarray | None]:
    if isinstance(starts, (int, np.integer)) and not isinstance(starts, (bool, np.bool_)):
        return _bounded(count(starts, "starts"), "starts"), None
    r = real_array(starts, "starts").astype(np.float64)
    if r.ndim != 3 or r.shape[1:] != (d, d) or r.shape[0] == 0:
        raise ValueError(
            f"starts must be a count or rotations (k >= 1, {d}, {d}), got shape {r.shape}"
        )
    if not np.all(np.isfinite(r)) or not _rotation_ok(r):
        raise ValueError("starts must be proper rotations (orthogonal, determinant +1)")
    if init is not None:
        raise ValueError("give init or an array of starting rotations, not both")
    return 1, c_aligned(r)


def icp(
    source: ArrayLike,
    target: ArrayLike,
    *,
    init: object = None,
    method: str = "point",
    scale: bool = False,
    max_distance: float | None = None,
    kernel: str | None = None,
    max_iterations: int = 30,
    tolerance: float = 1e-6,
    starts: int | ArrayLike = 1,
    normals: ArrayLike | None = None,
    progress: Callable[[int], object] | None = None,
) -> Registration:
    """Register ``source`` onto ``target`` without correspondences (iterative closest
    points): ``fit.apply(source) ≈ target``.

    Each iteration pairs every moved source point with its nearest target point (a k-d tree
    built once), keeps the pairs at most ``max_distance`` apart, and fits the pose to them:
    the weighted Kabsch/Umeyama fit of :func:`align` (``method="point"``), or one
    linearised least-squares step on the distances to the partners' tangent planes
    (``method="plane"``: Chen & Medioni; Low 2004). Both decrease the objective

        f = (1/n) Σᵢ min(ρ(rᵢ²), ρ(δ²))

    over all n source points, ``rᵢ`` the residual to the nearest target point and ``δ =
    max_distance``: a point without a partner costs as much as one at the cut.

    Parameters
    ----------
    source : array_like, shape (n, d), d in {2, 3}
    target : array_like, shape (m, d)
        The two point sets, of any sizes.
    init : Alignment, Registration or array_like (d+1, d+1), optional
        The starting pose; by default the identity rotation about the centroids (and, with
        ``scale=True``, the ratio of the RMS radii about them).
    method : {"point", "plane"}
        Point-to-point or point-to-plane residuals.
    scale : bool
        Also fit a uniform scale (point-to-point only).
    max_distance : float, optional
        Pairs farther apart are not correspondences; default 3× the target's median
        nearest-neighbour spacing. Starts far from the pose need more (the iterations creep
        when most points have no partner).
    kernel : {None, "huber", "tukey"}
        A robust loss ρ (reweighted least squares). Huber's threshold is ``max_distance / 3``
        (the median spacing at the default ``max_distance``): ``ρ(s) = s`` up to it,
        linear in ``√s`` beyond. Tukey's biweight has ``c = max_distance``: ``ρ(s) = (c²/3)
        (1 − (1 − s/c²)³)``, whose weight falls to zero exactly at the cut. Without one,
        ``ρ(s) = s``.
    max_iterations : int
        At most this many pose updates per start at ``max_distance`` (0 evaluates the
        start; at most ``sys.maxsize``). Every start but ``init`` is a guess and first
        takes a coarse-to-fine schedule: up to 10 updates at each cut ``max_distance · 2ᵏ``
        from the largest below the target's RMS radius down to ``2 · max_distance`` (24
        cuts at most), so that the whole shape, not the few points within the cut, draws
        it in (counted apart, in ``coarse_iterations``).
    tolerance : float
        Stop when the objective changes by at most this fraction of itself (any finite
        value ≥ 0: 0 stops where the change is rounding, a 2⁻⁵² part of the cut's cost or
        of the target's squared size, whichever is less).
    starts : int or array_like (k, d, d)
        An int runs up to that many starts: ``init`` (or the identity), the principal-axes
        frames (each proper sign combination: 4 in 3D, 2 in 2D; where two of the target's
        variances are within 10 % of each other, as a nut's about its axis or most shapes
        in 2D, those turned about the distinct axis by multiples of 11.25°, 90°, 45°, 135°,
        22.5° … first: 60 more in 3D, 30 in 2D; then the 20 frames that permute the axes),
        then seeded random rotations, all but ``init`` about the centroids. Centroids and
        axes are those of each set's crowded points: a point whose 6th-nearest neighbour is
        beyond 3× the median such distance (an outlier) does not count. An array gives the
        starting rotations (about the centroids) itself. Starts run in parallel; the lowest
        objective wins, a tie going to the lower index. Each start holds about 300 bytes
        until the end (at most ``sys.maxsize``; a count that does not fit in memory raises
        ``MemoryError`` before any work).
    normals : array_like (m, d), optional
        The target's normals, for ``method="plane"`` (any non-zero length); by default
        each target point's normal is the least-variance axis of its 10 nearest points.
    progress : callable, optional
        ``progress(ended)`` is called while the starts run, with the number of starts that
        ended since its last call (0 while they run): once when the first start begins,
        then at most every 50 ms. An exception it raises, or a signal's (Ctrl-C's
        ``KeyboardInterrupt``, checked at each call even without a callback), stops every
        start before its next pose update and propagates.

    Returns
    -------
    Registration
        The pose and the fit's statistics (see :class:`Registration`); float32 when both
        point sets are float32, else float64 (the iterations run in float64 in any case).

    Raises
    ------
    ValueError
        Bad shapes, NaN or infinite coordinates (naming the first), options out of range,
        ``scale=True`` with ``method="plane"``, an ``init`` that is not a proper similarity
        (or has a scale other than 1 without ``scale=True``), starting rotations that are
        not rotations, a source too far from the target, for the target's size, to be moved
        in float64.
    MemoryError
        Too many starts (or points) to hold.

    Notes
    -----
    The result is the same, bit for bit, whatever the number of threads, and scales with
    the points (the iterations run on the points times a power of two that brings the
    target's largest coordinate near 1, and every result is scaled back exactly): sets of
    any size in float64's range register alike. ``max_distance`` can be as small as
    wished (below the coordinates' rounding only coincident points pair) or as large (a
    cut beyond 10¹⁰⁰ times the target's largest coordinate pairs as much as any larger).
    Out of reach from
    one start: rotations beyond about 45° (use ``starts``), and symmetric shapes, whose
    symmetric poses are equally good (``status="ambiguous"`` flags both). Point-to-point
    stops where the nearest partners stop changing, short of the pose on a sampled
    surface; before it reports ``"converged"``, the line of its last 8 updates is searched,
    onwards and back by moves the size of the RMS residual, and the iterations go on from a
    lower objective found there. That does not find every way out: on 100 evenly spaced
    points of a smooth closed curve, a turn can still end 1.9° short (half the spacing),
    "converged" at a minimum of the objective; point-to-plane reaches the pose.

    ``"converged"`` is only as good as the starts: when none reaches the true pose's basin
    and the best wrong pose is clearly better than the others, nothing flags it. On
    PyVista's threaded nut with 16 starts or fewer, a turn of 120° with 0.5 % noise or of
    45° with 10 % outliers ends so (tests/test_icp.py uses 64, which find every case). With
    70 % overlap and a cut of a tenth of the size, the objective itself can prefer a wrong
    pose (the airplane, 178° off, has a lower objective than the true pose's), which no
    number of starts mends.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    >>> curve = np.c_[1.5 * np.cos(t) * (1 + 0.3 * np.cos(2 * t)), np.sin(t)]
    >>> turn = np.array([[np.cos(0.2), -np.sin(0.2)], [np.sin(0.2), np.cos(0.2)]])
    >>> fit = shapematch.icp(curve, curve @ turn.T + [0.1, 0.0], max_distance=0.3, method="plane")
    >>> fit.status, bool(np.allclose(fit.rotation, turn, atol=1e-6))
    ('converged', True)

    Point-to-point stops where its nearest partners stop changing: on this curve of 200
    points that is 0.17 rad of the 0.2; the search along its last updates carries it on to
    the pose itself.

    >>> fit = shapematch.icp(curve, curve @ turn.T + [0.1, 0.0], max_distance=0.3)
    >>> fit.status, bool(np.allclose(fit.rotation, turn, atol=1e-6))
    ('converged', True)
    """
    src, tgt = _cloud(source, "source"), _cloud(target, "target")
    d = src.shape[1]
    if tgt.shape[1] != d:
        raise ValueError(
            f"source and target must have the same dimension, got {d} and {tgt.shape[1]}"
        )
    dtype = np.float32 if src.dtype == np.float32 and tgt.dtype == np.float32 else np.float64
    method = choice(method, "method", ("point", "plane"))
    if kernel is not None:
        kernel = choice(kernel, "kernel", ("huber", "tukey"))
    scale = flag(scale, "scale")
    if scale and method == "plane":
        raise ValueError("scale=True needs method='point': the point-to-plane step has no scale")
    if max_distance is not None:
        # The tolerance argument shadows the helper of the same name.
        max_distance = _validate.tolerance(max_distance, "max_distance")
        if max_distance == 0:
            raise ValueError("max_distance must be positive, got 0.0")
    max_iterations = _bounded(count(max_iterations, "max_iterations", minimum=0), "max_iterations")
    tol = _validate.tolerance(tolerance, "tolerance")
    n_starts, rotations = _starts(starts, d, init)
    pose = _init(init, d, scale)
    nrm = None
    if normals is not None:
        nrm = real_array(normals, "normals")
        if nrm.shape != tgt.shape:
            raise ValueError(
                f"normals must have the target's shape {tgt.shape}, got shape {nrm.shape}"
            )
        bad = np.flatnonzero(~np.isfinite(nrm).all(axis=1))
        if len(bad):
            raise ValueError(f"normals[{bad[0]}] is NaN or infinite")
        nrm = c_aligned(nrm, dtype)
    src, tgt = c_aligned(src, dtype), c_aligned(tgt, dtype)
    try:
        out = _core.icp(
            src,
            tgt,
            nrm,
            pose,
            rotations,
            n_starts,
            method,
            scale,
            max_distance,
            kernel,
            max_iterations,
            tol,
            progress,
        )
    except ValueError as exc:
        raise input_error(exc, single_pair(src, tgt)) from None
    r, t, c, e, inlier, fitness, objective, corr, iters, coarse, converged, status, start, md = out
    return Registration(
        r, t, c, e, fitness, inlier, corr, iters, converged, status, objective, md, start, coarse
    )
