"""Shape space on top of the batched fits: centroid sizes, the Procrustes distances between
shapes (full sin ρ, partial 2 sin(ρ/2), Riemannian ρ, from the similarity fit of one onto
the other) and the tangent coordinates of a :func:`~shapematch.procrustes` result.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shapematch._align import align
from shapematch._validate import (
    c_aligned,
    check_weights,
    choice,
    flag,
    nonfinite_point,
    real_array,
)

if TYPE_CHECKING:
    from shapematch._procrustes import ProcrustesResult

__all__ = ["procrustes_distance", "procrustes_tangent"]

#: The shape distances: full (sin ρ), partial (2 sin(ρ/2)) and Riemannian (ρ), for the
#: Procrustes angle ρ between two shapes (Dryden & Mardia 2016, §3.3).
DISTANCES = ("full", "partial", "riemannian")

#: Squared sizes below this (or non-finite) are recomputed from a power-of-two rescaled copy.
_TINY = 2.0**-900


def centre_size(x: np.ndarray, w: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Weighted centroids ``(..., d)`` and centroid sizes ``(...)`` of ``(..., n, d)`` point
    sets, in float64; sizes that over- or underflow are recomputed from a copy scaled by a
    power of two (exact), so every finite input has a finite size."""
    x = x.astype(np.float64, copy=False)

    def mean(x: np.ndarray) -> np.ndarray:
        if w is None:
            return x.mean(axis=-2)
        return np.einsum("...n,...nd->...d", w, x) / w.sum(axis=-1)[..., None]

    # Far from the origin the mean is off by up to an ulp of the offset, δ, and the size by
    # about (δ / spread)²: the centred points' own mean, taken off them, leaves δ at an ulp
    # of the spread (the centroid itself cannot be nearer than an ulp of the offset).
    c = mean(x)
    y = x - c[..., None, :]
    shift = mean(y)
    y = y - shift[..., None, :]
    c = c + shift

    def sums(y: np.ndarray) -> np.ndarray:
        sq = np.einsum("...nd,...nd->...n", y, y)
        return sq.sum(axis=-1) if w is None else np.einsum("...n,...n->...", w, sq)

    s2 = sums(y)
    odd = ~np.isfinite(s2) | (s2 < _TINY)
    if np.any(odd):
        big = np.abs(y).max(axis=(-2, -1))
        ok = np.isfinite(big) & (big > 0)
        e = np.where(ok, np.exp2(-np.floor(np.log2(np.where(ok, big, 1.0)))), 1.0)
        rescaled = np.sqrt(sums(y * e[..., None, None])) / e
        return c, np.where(odd, rescaled, np.sqrt(s2))
    return c, np.sqrt(s2)


def check_finite(x: np.ndarray, name: str) -> None:
    """A NaN or infinite point is an error naming the first, before any arithmetic (which
    would warn on it)."""
    bad = nonfinite_point(x)
    if bad is not None:
        raise ValueError(f"{name}[{', '.join(map(str, bad))}]: point is NaN or infinite")


def check_sizes(x: np.ndarray, sizes: np.ndarray, name: str) -> None:
    """Configurations (of finite points) of size 0 or whose size overflows are errors
    naming the first."""
    if not np.all(np.isfinite(sizes)):
        where = ", ".join(map(str, np.argwhere(~np.isfinite(sizes))[0]))
        raise ValueError(f"{name}[{where}]: centroid size overflows (weights too large)")
    zero = np.argwhere(sizes == 0)
    if len(zero):
        where = ", ".join(map(str, zero[0]))
        at = f"{name}[{where}]" if where else name
        raise ValueError(
            f"{at} has centroid size 0: its landmarks (those of positive weight) coincide"
        )


def shapes_array(shapes: ArrayLike, name: str = "shapes") -> np.ndarray:
    x = real_array(shapes, name)
    if x.ndim != 3 or x.shape[-1] not in (2, 3):
        raise ValueError(f"{name} must have shape (K, n, 2) or (K, n, 3), got shape {x.shape}")
    return c_aligned(x)


def distance_kind(distance: str | None, scale: bool) -> str | None:
    if distance is None:
        return "full" if scale else None
    kind = choice(distance, "distance", DISTANCES)
    if not scale:
        raise ValueError(
            f"distance={kind!r} is a shape distance and needs scale=True; scale=False gives "
            "size-and-shape distances (leave distance unset)"
        )
    return kind


def shape_distance(
    rmsd: np.ndarray, fit_scale: np.ndarray, total, source_size, target_size, kind: str
) -> np.ndarray:
    """The distance between two shapes from the similarity fit of one onto the other:
    sin ρ = residual / target size (from the residuals themselves, so exact fits give 0),
    cos ρ = c · source size / target size (Umeyama's scale c)."""
    sin = rmsd.astype(np.float64) * np.sqrt(total) / target_size
    if kind == "full":
        return sin
    rho = np.arctan2(sin, fit_scale.astype(np.float64) * source_size / target_size)
    return rho if kind == "riemannian" else 2 * np.sin(rho / 2)


def procrustes_distance(
    a: ArrayLike,
    b: ArrayLike,
    *,
    distance: str = "full",
    reflection: bool = False,
    weights: ArrayLike | None = None,
) -> NDArray[np.floating]:
    """The Procrustes distance between the shapes of two configurations, batched.

    With ρ the Procrustes angle between ``a`` and ``b`` (cos ρ = Σσᵢ / (‖a‖ ‖b‖), σ the
    singular values of the centred cross-covariance, the last one negated when the best
    orthogonal fit is improper and ``reflection`` is False): ``"full"`` is sin ρ, the residual
    of the best similarity fit of one onto the other at unit size (the distance
    :func:`procrustes` reports), ``"partial"`` 2 sin(ρ/2), the residual of the best rotation
    at unit size, and ``"riemannian"`` ρ itself. Each lies in [0, 1], [0, √2], [0, π/2];
    all are symmetric and invariant to translating, rotating and scaling either shape.

    Parameters
    ----------
    a, b : array_like, shape (..., n, d), d in {2, 3}
        Corresponding landmarks; leading dimensions broadcast as in :func:`align`.
    distance : {"full", "partial", "riemannian"}
    reflection : bool
        Mirror images are the same shape.
    weights : array_like, shape (..., n), optional
        Non-negative landmark weights (as in :func:`align`).

    Returns
    -------
    ndarray, shape (...)
        float32 when both are float32, else float64.

    Raises
    ------
    ValueError
        What :func:`align` raises, and a configuration of centroid size 0 (naming it).

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    >>> turned = 2 * square @ np.array([[0.0, 1.0], [-1.0, 0.0]]) + 1
    >>> bool(shapematch.procrustes_distance(square, turned) < 1e-15)
    True
    >>> mirrored = square * [-1.0, 1.0]
    >>> bool(shapematch.procrustes_distance(square, mirrored, reflection=True) < 1e-15)
    True
    """
    kind = choice(distance, "distance", DISTANCES)
    reflection = flag(reflection, "reflection")
    src, tgt = c_aligned(real_array(a, "a")), c_aligned(real_array(b, "b"))
    for name, arr in (("a", src), ("b", tgt)):
        if arr.ndim >= 2:  # else align names the shape
            check_finite(arr, name)
    fit = align(a, b, weights=weights, scale=True, reflection=reflection)
    w = None if weights is None else c_aligned(real_array(weights, "weights"), np.float64)
    sizes = []
    for name, arr in (("a", src), ("b", tgt)):
        size = centre_size(arr, w)[1]
        check_sizes(arr, size, name)
        sizes.append(size)
    total = tgt.shape[-2] if w is None else w.sum(axis=-1)
    out = shape_distance(fit.rmsd, fit.scale, total, sizes[0], sizes[1], kind)
    return np.asarray(out, dtype=fit.rmsd.dtype)


def procrustes_tangent(
    result: ProcrustesResult, *, weights: ArrayLike | None = None
) -> NDArray[np.floating]:
    """Procrustes tangent coordinates of a :func:`procrustes` result, for a PCA of shape
    variation: the orthogonal projection of each shape onto the tangent plane of shape space
    at the consensus (Dryden & Mardia 2016, §4.4; Rohlf 1999).

    With μ the consensus at unit size and zₖ aligned shape k at unit size (its partial
    Procrustes fit), ``vₖ = zₖ − ⟨zₖ, μ⟩ μ``: centred, orthogonal to μ, of length sin ρₖ
    (the full Procrustes distance). ``v.reshape(K, -1)`` is the data matrix of a PCA; adding
    μ gives geomorph's projected coordinates. A ``scale=False`` result gives the tangent
    coordinates of the shapes of its fits (size removed); for a size-and-shape PCA use
    ``result.aligned - result.consensus``.

    Parameters
    ----------
    result : ProcrustesResult
        Its ``aligned`` (K, n, d) and ``consensus`` (n, d) are used.
    weights : array_like, shape (n,), optional
        The landmark weights given to :func:`procrustes` (the inner product ⟨·,·⟩ weighs
        landmarks by them).

    Returns
    -------
    ndarray, shape (K, n, d)
        In the dtype of ``result.aligned``.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> rng = np.random.default_rng(0)
    >>> shapes = rng.standard_normal((8, 10, 2))
    >>> v = shapematch.procrustes_tangent(shapematch.procrustes(shapes))
    >>> v.shape, bool(np.abs(v.sum(axis=1)).max() < 1e-12)  # centred
    ((8, 10, 2), True)
    """
    aligned = shapes_array(result.aligned, "result.aligned")
    _, n, d = aligned.shape
    consensus = c_aligned(real_array(result.consensus, "result.consensus"))
    if consensus.shape != (n, d):
        raise ValueError(
            f"result.consensus must have shape ({n}, {d}) like each aligned shape, got "
            f"{consensus.shape}"
        )
    w = check_weights(weights, n)
    check_finite(aligned, "result.aligned")
    check_finite(consensus, "result.consensus")
    c_z, s_z = centre_size(aligned, w)
    check_sizes(aligned, s_z, "result.aligned")
    c_m, s_m = centre_size(consensus, w)
    check_sizes(consensus, s_m, "result.consensus")
    z = (aligned - c_z[:, None, :]) / s_z[:, None, None]
    mu = (consensus - c_m) / s_m
    zw = z if w is None else z * w[:, None]
    along = np.einsum("knd,nd->k", zw, mu)
    return (z - along[:, None, None] * mu).astype(aligned.dtype)
