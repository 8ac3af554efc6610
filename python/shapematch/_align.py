"""Point-set alignment with known correspondences (the Python face of ``shapematch._core``).

``align(source, target)`` finds the transform ``T(x) = scale * rotation @ x + translation``
minimising ``Σ wᵢ ‖targetᵢ − T(sourceᵢ)‖²``, so that ``fit.apply(source) ≈ target``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shapematch import _core
from shapematch._validate import (
    empty_results,
    flag,
    input_error,
    prepare_pairs,
    single_pair,
)

__all__ = ["AffineAlignment", "Alignment", "align", "align_affine", "rmsd"]


def homogeneous(linear: np.ndarray, translation: np.ndarray) -> np.ndarray:
    d = linear.shape[-1]
    m = np.zeros((*linear.shape[:-2], d + 1, d + 1), dtype=linear.dtype)
    m[..., :d, :d] = linear
    m[..., :d, d] = translation
    m[..., d, d] = 1
    return m


def apply_map(linear: np.ndarray, translation: np.ndarray, points: ArrayLike) -> np.ndarray:
    p = np.asarray(points)
    d = linear.shape[-1]
    if p.ndim < 2 or p.shape[-1] != d:
        raise ValueError(f"points must have shape (..., n, {d}), got shape {p.shape}")
    return p @ np.swapaxes(linear, -1, -2) + translation[..., None, :]


class Alignment(NamedTuple):
    """The similarity transform ``x ↦ scale · rotation · x + translation`` found by
    :func:`align`; every field has the batch shape ``...`` of the inputs in front.

    Attributes
    ----------
    rotation : (..., d, d)
        Orthogonal; a proper rotation (det +1) unless ``reflection=True`` found a better
        improper fit.
    translation : (..., d)
    scale : (...)
        1 for rigid alignment.
    rmsd : (...)
        ``√(Σ wᵢ ‖rᵢ‖² / Σ wᵢ)`` of the residuals after alignment.
    rank : (...)
        Number of singular values of the weighted cross-covariance above ``d·ε·σ₁``:
        ``rotation`` is unique when ``rank >= d - 1``; 0 means coincident points (or a
        coincident target), 1 collinear ones.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    >>> fit = shapematch.align(square, square + [2.0, 3.0])
    >>> fit.translation
    array([2., 3.])
    >>> np.allclose(fit.inverse().apply(square + [2.0, 3.0]), square)
    True
    """

    rotation: NDArray[np.floating]
    translation: NDArray[np.floating]
    scale: NDArray[np.floating]
    rmsd: NDArray[np.floating]
    rank: NDArray[np.int64]

    @property
    def matrix(self) -> NDArray[np.floating]:
        """The homogeneous ``(..., d+1, d+1)`` matrix of the transform."""
        return homogeneous(
            self.rotation * np.asarray(self.scale)[..., None, None], self.translation
        )

    @property
    def quaternion(self) -> NDArray[np.floating]:
        """The rotation as a unit quaternion ``(..., 4)``, scalar last ``(x, y, z, w)`` as
        scipy's; in 2D, the rotation about the z axis. NaN where ``rotation`` is improper."""
        return quaternion(self.rotation)

    def apply(self, points: ArrayLike) -> NDArray[np.floating]:
        """``scale · rotation · p + translation`` for points ``(..., n, d)``."""
        return apply_map(
            self.rotation * np.asarray(self.scale)[..., None, None], self.translation, points
        )

    def inverse(self) -> Alignment:
        """The inverse transform ``y ↦ (1/scale) · rotationᵀ · (y − translation)``; its
        ``rmsd`` is measured in the source's units (``rmsd / scale``)."""
        rt = np.swapaxes(self.rotation, -1, -2)
        # np.asarray keeps 0-d results arrays (NumPy turns 0-d arithmetic into scalars).
        inv_scale = np.asarray(1 / np.asarray(self.scale))
        t = -(rt @ self.translation[..., None])[..., 0] * inv_scale[..., None]
        rmsd = np.asarray(np.asarray(self.rmsd) * inv_scale)
        return Alignment(rt, t, inv_scale, rmsd, self.rank)


def quaternion(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)``, scalar last, of rotations ``(..., d, d)`` (in 2D about
    the z axis), in their dtype; NaN for improper ones."""
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape[-1] == 2:
        half = 0.5 * np.arctan2(r[..., 1, 0], r[..., 0, 0])
        zeros = np.zeros_like(half)
        q = np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=-1)
    else:
        q = _quaternion_3d(r)
    q[np.linalg.det(r) < 0] = np.nan
    return q.astype(rotation.dtype)


def _quaternion_3d(r: np.ndarray) -> np.ndarray:
    """Shepperd's method: the largest of the four squared components decides the formula."""
    tr = np.trace(r, axis1=-2, axis2=-1)
    diag = np.stack([r[..., 0, 0], r[..., 1, 1], r[..., 2, 2], tr], axis=-1)
    k = np.argmax(diag, axis=-1)
    q = np.empty((*r.shape[:-2], 4))
    sym = {  # q_i * 4 q_k for the chosen k
        (0, 1): r[..., 0, 1] + r[..., 1, 0],
        (0, 2): r[..., 0, 2] + r[..., 2, 0],
        (1, 2): r[..., 1, 2] + r[..., 2, 1],
        (0, 3): r[..., 2, 1] - r[..., 1, 2],
        (1, 3): r[..., 0, 2] - r[..., 2, 0],
        (2, 3): r[..., 1, 0] - r[..., 0, 1],
    }
    for kk in range(4):
        sel = k == kk
        if not np.any(sel):
            continue
        big = np.sqrt(np.maximum(1 + 2 * diag[..., kk] - tr, 0.0) if kk < 3 else 1 + tr)
        cols = []
        for i in range(4):
            if i == kk:
                cols.append(big / 2)
            else:
                a, b = min(i, kk), max(i, kk)
                cols.append(sym[(a, b)] / (2 * big))
        q[sel] = np.stack(cols, axis=-1)[sel]
    q *= np.where(q[..., 3:] < 0, -1.0, 1.0)  # w >= 0, as scipy's canonical form
    return q


def alignments(columns: tuple[np.ndarray, ...], batch: tuple[int, ...]) -> Alignment:
    """The core's five flat columns (rotation, translation, scale, rmsd, rank) shaped as the
    batch's :class:`Alignment`."""
    r, t, c, e, k = columns
    d = t.shape[-1]
    return Alignment(
        r.reshape((*batch, d, d)),
        t.reshape((*batch, d)),
        c.reshape(batch),
        e.reshape(batch),
        k.reshape(batch),
    )


class AffineAlignment(NamedTuple):
    """The affine map ``x ↦ linear · x + translation`` found by :func:`align_affine`.

    Attributes
    ----------
    matrix : (..., d+1, d+1)
        The homogeneous matrix of the map.
    linear : (..., d, d)
        The linear part.
    translation : (..., d)
        The translation.
    rmsd : (...)
        The residual's root-mean-square after the map.
    rank : (...)
        The rank of the weighted source covariance: d when the fit is unique; below that
        ``linear`` is the minimum-norm least-squares solution.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> src = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    >>> fit = shapematch.align_affine(src, 3 * src + 1)
    >>> np.round(fit.apply(src), 12) + 0.0
    array([[1., 1.],
           [4., 1.],
           [1., 4.]])
    """

    matrix: NDArray[np.floating]
    linear: NDArray[np.floating]
    translation: NDArray[np.floating]
    rmsd: NDArray[np.floating]
    rank: NDArray[np.int64]

    def apply(self, points: ArrayLike) -> NDArray[np.floating]:
        """``linear · p + translation`` for points ``(..., n, d)``."""
        return apply_map(self.linear, self.translation, points)


def align(
    source: ArrayLike,
    target: ArrayLike,
    *,
    weights: ArrayLike | None = None,
    scale: bool = False,
    reflection: bool = False,
) -> Alignment:
    """Best rotation, translation (and scale) moving ``source`` onto ``target``.

    Minimises ``Σᵢ wᵢ ‖targetᵢ − (c R sourceᵢ + t)‖²`` over rotations ``R`` (Kabsch 1976),
    translations ``t`` and, with ``scale=True``, scales ``c > 0`` (Umeyama 1991); points
    correspond by index.

    Parameters
    ----------
    source, target : array_like, shape (..., n, d), d in {2, 3}
        Corresponding points; leading dimensions broadcast (one reference against a
        ``(B, n, d)`` trajectory, or the reverse).
    weights : array_like, shape (..., n), optional
        Non-negative weights, not all zero; broadcast like the points.
    scale : bool
        Also fit a uniform scale (the similarity transform).
    reflection : bool
        Allow an improper orthogonal ``R`` (det −1) when it fits better.

    Returns
    -------
    Alignment
        ``rotation``, ``translation``, ``scale``, ``rmsd``, ``rank`` (see :class:`Alignment`),
        float32 when both point sets are float32, else float64. Centroids and covariances are
        accumulated in float64 in any case.

    Raises
    ------
    ValueError
        Mismatched shapes, d not 2 or 3, no points, NaN/Inf coordinates (naming the first bad
        index), negative weights, all-zero weights, weights of the wrong shape.

    Notes
    -----
    Degenerate items never fail and never give NaN: where ``R`` is not unique
    (``rank < d - 1``) the optimal ``R`` closest to the identity is returned, and ``scale`` is
    1 at rank 0. Identical inputs give exactly ``rmsd == 0`` and the identity.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> src = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    >>> rot90 = np.array([[0.0, -1.0], [1.0, 0.0]])
    >>> fit = shapematch.align(src, src @ rot90.T + [5.0, 1.0])
    >>> np.round(fit.rotation, 12) + 0.0
    array([[ 0., -1.],
           [ 1.,  0.]])
    >>> np.round(fit.translation, 12) + 0.0
    array([5., 1.])
    """
    # Plain bools skip the call: it is a measurable part of one small alignment.
    if scale.__class__ is not bool or reflection.__class__ is not bool:
        scale, reflection = flag(scale, "scale"), flag(reflection, "reflection")
    if weights is None:
        # The common call on one (n, d) pair: the core checks the arrays itself and answers
        # None when the general path is needed (any layout but C order, for one).
        try:
            fit = _core.align_pair(source, target, scale, reflection)
        except ValueError as exc:
            context = single_pair(np.asarray(source), np.asarray(target))
            raise input_error(exc, context) from None
        if fit is not None:
            return Alignment._make(fit)
    prep = prepare_pairs(source, target, weights)
    d = prep.source.shape[-1]
    if math.prod(prep.batch) == 0:
        return Alignment(*empty_results(prep, (d, d), (d,), (), ()))
    try:
        columns = _core.align(prep.source, prep.target, prep.weights, scale, reflection)
    except ValueError as exc:
        raise input_error(exc, prep) from None
    return alignments(columns, prep.batch)


def rmsd(
    source: ArrayLike,
    target: ArrayLike,
    *,
    weights: ArrayLike | None = None,
    superpose: bool = True,
) -> NDArray[np.floating]:
    """Root-mean-square deviation ``√(Σ wᵢ ‖targetᵢ − sourceᵢ‖² / Σ wᵢ)``, batched.

    With ``superpose=True`` (the default) after the optimal rigid superposition of
    ``source`` onto ``target``; exactly 0.0 for identical inputs.

    Parameters
    ----------
    source, target : array_like, shape (..., n, d), d in {2, 3}
        Corresponding points; leading dimensions broadcast as in :func:`align`.
    weights : array_like, shape (..., n), optional
        Non-negative weights, not all zero, as in :func:`align`.
    superpose : bool
        Superpose ``source`` onto ``target`` first (the default); else the coordinates as
        given.

    Returns
    -------
    ndarray, shape (...)
        The broadcast batch shape; float32 when both point sets are float32, else float64.

    Raises
    ------
    ValueError
        What :func:`align` raises.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> p = np.random.default_rng(0).standard_normal((10, 3))
    >>> float(shapematch.rmsd(p, p))
    0.0
    >>> bool(shapematch.rmsd(p, p + 1.0) < 1e-14)
    True
    >>> float(shapematch.rmsd(p, p + 1.0, superpose=False))
    1.7320508075688772
    """
    if superpose.__class__ is not bool:
        superpose = flag(superpose, "superpose")
    if weights is None:
        # The common call on one (n, d) pair, as in `align`.
        try:
            out = _core.rmsd_pair(source, target, superpose)
        except ValueError as exc:
            context = single_pair(np.asarray(source), np.asarray(target))
            raise input_error(exc, context) from None
        if out is not None:
            return out
    prep = prepare_pairs(source, target, weights)
    if math.prod(prep.batch) == 0:
        return empty_results(prep, (), rank=False)[0]
    try:
        out = _core.rmsd(prep.source, prep.target, prep.weights, superpose)
    except ValueError as exc:
        raise input_error(exc, prep) from None
    return out.reshape(prep.batch)


def align_affine(
    source: ArrayLike, target: ArrayLike, *, weights: ArrayLike | None = None
) -> AffineAlignment:
    """Affine least squares: ``min Σ wᵢ ‖targetᵢ − (M sourceᵢ + b)‖²`` over all ``M``, ``b``.

    Parameters
    ----------
    source, target : array_like, shape (..., n, d), d in {2, 3}
        Corresponding points; leading dimensions broadcast as in :func:`align`.
    weights : array_like, shape (..., n), optional
        Non-negative weights, not all zero, as in :func:`align`.

    Returns
    -------
    AffineAlignment
        ``matrix`` ``(..., d+1, d+1)``, ``linear`` ``M``, ``translation`` ``b``, ``rmsd`` and
        ``rank`` (of the source covariance).

    Raises
    ------
    ValueError
        What :func:`align` raises.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> src = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    >>> fit = shapematch.align_affine(src, src @ np.array([[2.0, 1.0], [0.0, 1.0]]).T)
    >>> np.round(fit.linear, 12) + 0.0
    array([[2., 1.],
           [0., 1.]])
    """
    prep = prepare_pairs(source, target, weights)
    b, d = prep.batch, prep.source.shape[-1]
    if math.prod(b) == 0:
        linear, translation, e, k = empty_results(prep, (d, d), (d,), ())
    else:
        try:
            m, t, e, k = _core.align_affine(prep.source, prep.target, prep.weights)
        except ValueError as exc:
            raise input_error(exc, prep) from None
        linear, translation = m.reshape((*b, d, d)), t.reshape((*b, d))
        e, k = e.reshape(b), k.reshape(b)
    return AffineAlignment(homogeneous(linear, translation), linear, translation, e, k)
