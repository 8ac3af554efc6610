"""Point-set statistics built on the small decompositions: covariance, principal axes, and
anisotropic particle kernels (Yu & Turk 2013)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shapematch._linalg import eigh, svd
from shapematch._validate import real_array

__all__ = ["AnisotropyResult", "PrincipalAxes", "anisotropy", "covariance", "principal_axes"]


def _points(points: ArrayLike, weights: ArrayLike | None):
    p = real_array(points, "points")
    if p.ndim < 2 or p.shape[-1] not in (2, 3) or p.shape[-2] == 0:
        raise ValueError(f"points must have shape (..., n >= 1, 2 or 3), got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points contain NaN or infinite coordinates")
    n = p.shape[-2]
    if weights is None:
        w = np.ones(p.shape[:-1], dtype=p.dtype)
    else:
        w = real_array(weights, "weights")
        if w.shape[-1:] != (n,):
            raise ValueError(f"weights must have shape (..., {n}), got shape {w.shape}")
        if np.any(w < 0) or not np.all(np.isfinite(w)):
            raise ValueError("weights must be finite and non-negative")
        if np.any(w.sum(-1) == 0):
            raise ValueError("weights are all zero for some point set")
        w = np.broadcast_to(w, np.broadcast_shapes(w.shape, p.shape[:-1]))
    return p, w


def _centroid_and_cov(p: np.ndarray, w: np.ndarray):
    w64 = w.astype(np.float64)
    total = w64.sum(-1)
    c = np.einsum("...n,...nd->...d", w64, p) / total[..., None]
    x = p - c[..., None, :]
    cov = np.einsum("...n,...ni,...nj->...ij", w64, x, x) / total[..., None, None]
    return c, cov


def covariance(points: ArrayLike, weights: ArrayLike | None = None) -> NDArray[np.floating]:
    """Weighted covariance ``Σ wᵢ (pᵢ − c)(pᵢ − c)ᵀ / Σ wᵢ`` of point sets.

    Accumulated in float64 and normalised by the total weight, like
    ``numpy.cov(..., bias=True, aweights=w)``; ``c`` is the weighted centroid.

    Parameters
    ----------
    points : array_like, shape (..., n, d), d in {2, 3}
        The point sets.
    weights : array_like, shape (..., n), optional
        Non-negative weights, not all zero; unit weights by default.

    Returns
    -------
    ndarray, shape (..., d, d)
        In the dtype of the points.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> p = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -2.0], [0.0, 2.0]])
    >>> shapematch.covariance(p)
    array([[0.5, 0. ],
           [0. , 2. ]])
    """
    p, w = _points(points, weights)
    return _centroid_and_cov(p, w)[1].astype(p.dtype)


class PrincipalAxes(NamedTuple):
    """The principal axes of point sets, from :func:`principal_axes`:
    ``cov = axes @ diag(variances) @ axesᵀ``.

    Attributes
    ----------
    centroid : (..., d)
        The weighted centroid.
    axes : (..., d, d)
        The axes as columns, a right-handed rotation.
    variances : (..., d)
        The variance along each axis, descending.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> p = np.array([[-2.0, 0.0], [2.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
    >>> shapematch.principal_axes(p).centroid
    array([0., 0.])
    """

    centroid: NDArray[np.floating]
    axes: NDArray[np.floating]
    variances: NDArray[np.floating]


def principal_axes(points: ArrayLike, *, weights: ArrayLike | None = None) -> PrincipalAxes:
    """Principal axes (PCA) of point sets: the eigenvectors of the weighted covariance.

    Ordered by descending variance and signed so that ``det(axes) = +1``.

    Parameters
    ----------
    points : array_like, shape (..., n, d), d in {2, 3}
        The point sets.
    weights : array_like, shape (..., n), optional
        Non-negative weights, not all zero; unit weights by default.

    Returns
    -------
    PrincipalAxes
        ``centroid``, ``axes`` and ``variances``, in the dtype of the points.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> p = np.array([[-2.0, 0.0], [2.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
    >>> fit = shapematch.principal_axes(p)
    >>> fit.variances
    array([2. , 0.5])
    """
    p, w = _points(points, weights)
    c, cov = _centroid_and_cov(p, w)
    values, vectors = eigh(cov)
    values, vectors = values[..., ::-1], vectors[..., ::-1]
    flip = np.linalg.det(vectors) < 0
    vectors[flip, :, -1] *= -1
    return PrincipalAxes(c.astype(p.dtype), vectors.astype(p.dtype), values.astype(p.dtype))


class AnisotropyResult(NamedTuple):
    """The anisotropic kernels of particles, from :func:`anisotropy`.

    Attributes
    ----------
    kernels : (n, d, d)
        The symmetric positive definite G of each particle.
    centers : (n, d)
        The smoothed kernel centres.
    neighbors : (n,)
        Neighbour counts (the particle itself included).

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> blob = np.random.default_rng(0).standard_normal((200, 2)) * [1.0, 0.2]
    >>> shapematch.anisotropy(blob, radius=0.5).kernels.shape
    (200, 2, 2)
    """

    kernels: NDArray[np.floating]
    centers: NDArray[np.floating]
    neighbors: NDArray[np.int64]


def anisotropy(
    points: ArrayLike,
    radius: float,
    *,
    k_r: float = 4.0,
    k_s: float = 1400.0,
    k_n: float = 0.5,
    n_eps: int = 25,
    smoothing: float = 0.9,
) -> AnisotropyResult:
    """Anisotropic smoothing kernels of particles (Yu & Turk 2013, §3).

    For each particle i, neighbours within ``radius`` get weights ``wᵢⱼ = 1 − (|xᵢ − xⱼ|/r)³``
    (eq. 11); their weighted mean x̄ᵢ and covariance Cᵢ (eq. 9–10) give, through the SVD
    ``Cᵢ = R Σ Rᵀ``, the kernel ``G = (1/h) R Σ̃⁻¹ Rᵀ`` (eq. 15) with ``h = radius/2``, where
    ``Σ̃ = k_s · diag(σ₁, max(σ₂, σ₁/k_r), ...)`` if the particle has more than ``n_eps``
    neighbours and ``k_n · I`` otherwise (eq. 15–16). The smoothed centres are
    ``(1 − λ) xᵢ + λ x̄ᵢ`` with λ = ``smoothing`` (eq. 6). The kernels' axis ratio is at most
    ``k_r``.

    Neighbours come from ``scipy.spatial.cKDTree`` (``query_pairs``): a well-kept k-d tree
    that returns every pair at once as arrays, so the sums are segmented NumPy reductions with
    no Python loop over particles. scipy is needed for this function only.

    Parameters
    ----------
    points : array_like, shape (n, d), d in {2, 3}
        The particles.
    radius : float
        The neighbourhood radius r (positive).
    k_r : float
        The largest ratio of a kernel's longest axis to its shortest.
    k_s : float
        The scale of the kernels of particles with many neighbours.
    k_n : float
        The scale of the isotropic kernel of particles with few.
    n_eps : int
        More neighbours than this give an anisotropic kernel.
    smoothing : float
        λ in [0, 1], the share of the neighbours' mean in the smoothed centres.

    Returns
    -------
    AnisotropyResult
        ``kernels``, ``centers`` and ``neighbors``.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> line = np.column_stack([np.linspace(0.0, 1.0, 60), np.zeros(60)])
    >>> g = shapematch.anisotropy(line, radius=0.3).kernels[30]
    >>> bool(g[1, 1] > g[0, 0])  # the kernel is narrow across the line
    True
    """
    try:
        from scipy.spatial import cKDTree
    except ImportError:
        raise ImportError("anisotropy needs scipy: pip install 'shapematch[apps]'") from None
    p = real_array(points, "points")
    if p.ndim != 2 or p.shape[1] not in (2, 3) or len(p) == 0:
        raise ValueError(f"points must have shape (n, 2) or (n, 3), got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points contain NaN or infinite coordinates")
    if not radius > 0 or not k_r >= 1 or not 0 <= smoothing <= 1:
        raise ValueError("radius must be > 0, k_r >= 1 and smoothing in [0, 1]")
    x = p.astype(np.float64)
    n, d = x.shape
    pairs = cKDTree(x).query_pairs(radius, output_type="ndarray")
    i = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(n)])
    j = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(n)])
    r = np.linalg.norm(x[i] - x[j], axis=1) / radius
    w = 1 - r**3
    total = np.bincount(i, weights=w, minlength=n)
    sums = np.stack([np.bincount(i, weights=w * x[j, k], minlength=n) for k in range(d)], 1)
    mean = sums.astype(np.float64) / total[:, None]
    dx = x[j] - mean[i]
    cov = np.zeros((n, d, d))
    np.add.at(cov, i, w[:, None, None] * dx[:, :, None] * dx[:, None, :])
    cov /= total[:, None, None]
    count = np.bincount(i, minlength=n)
    u, s, _ = svd(cov)
    sigma = np.maximum(s, s[:, :1] / k_r)
    many = count > n_eps
    sigma_t = np.where(many[:, None], k_s * sigma, k_n)
    # A particle whose neighbourhood is a single point (σ₁ = 0) gets the isotropic kernel.
    degenerate = s[:, 0] <= 0
    sigma_t[degenerate] = k_n
    u[degenerate] = np.eye(d)
    h = radius / 2
    kernels = np.einsum("nij,nj,nkj->nik", u, 1 / sigma_t, u) / h
    centers = (1 - smoothing) * x + smoothing * mean
    return AnisotropyResult(
        kernels.astype(p.dtype), centers.astype(p.dtype), count.astype(np.int64)
    )
