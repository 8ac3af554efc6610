"""Voxel downsampling: the centroid of each occupied cell of a grid over a point cloud."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shapematch import _core
from shapematch._validate import c_aligned, positive, real_array


def downsample(
    points: ArrayLike, voxel: float, *, origin: ArrayLike | None = None
) -> NDArray[np.floating]:
    """The centroids of the occupied cells of a voxel grid over a point cloud.

    The grid's cubes have side ``voxel`` and a corner at ``origin`` (by default the points'
    coordinate-wise minimum; Open3D's ``voxel_down_sample`` anchors its grid half a voxel
    lower, ``origin=points.min(axis=0) - voxel / 2`` gives its cells). A point ``p``
    lies in the cell ``floor((p - origin) / voxel)``, coordinate by coordinate in float64;
    the cell indices are kept as floats, so that none overflows far from the origin. Each
    occupied cell gives the mean of its points, summed in float64 as offsets from the cell's
    first point (accurate at any distance from the origin), and the cells come in the order
    of their first points. The result has the same bits for any number of threads.

    Parameters
    ----------
    points : array_like, shape (n, d), d in {2, 3}
        The point cloud.
    voxel : float
        The side of the grid's cubes: positive and finite.
    origin : array_like, shape (d,), optional
        A corner of the grid, finite; the points' minimum by default.

    Returns
    -------
    ndarray, shape (m, d)
        One centroid per occupied cell, in the dtype of the points (float32 centroids are
        the float64 ones rounded once); ``(0, d)`` for no points.

    Raises
    ------
    ValueError
        For points not of shape ``(n, 2 or 3)``, a NaN or infinite coordinate (its index
        named), a ``voxel`` that is not positive and finite, an ``origin`` of the wrong
        shape or not finite, or a ``voxel`` so small against the points' distance from the
        origin that a cell index is infinite.
    TypeError
        For a ``voxel`` that is not a number, or complex or non-numeric arrays.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> p = np.array([[0.0, 0.0], [0.5, 0.25], [1.5, 0.0], [0.25, 0.75]])
    >>> shapematch.downsample(p, 1.0)
    array([[0.25      , 0.33333333],
           [1.5       , 0.        ]])
    """
    p = real_array(points, "points")
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"points must have shape (n, 2 or 3), got shape {p.shape}")
    size = positive(voxel, "voxel")
    d = p.shape[1]
    if len(p) == 0:
        return np.empty((0, d), dtype=p.dtype)
    if origin is None:
        corner = p.min(axis=0).astype(np.float64)
        if not np.all(np.isfinite(corner)):
            corner = np.zeros(d)  # a non-finite point, which the core names
    else:
        corner = real_array(origin, "origin").astype(np.float64)
        if corner.shape != (d,):
            raise ValueError(f"origin must have shape ({d},), got shape {corner.shape}")
        if not np.all(np.isfinite(corner)):
            raise ValueError("origin must be finite")
    try:
        centroids, _ = _core.voxel_centroids(c_aligned(p), size, corner.tolist())
    except ValueError as e:
        # The core checks the points in its one pass and names the first bad one.
        if getattr(e, "kind", None) == "non_finite":
            index = getattr(e, "point", -1)
            raise ValueError(f"points[{index}] is not finite (NaN or infinite)") from None
        raise
    return centroids.astype(p.dtype, copy=False)
