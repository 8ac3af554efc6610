"""Batched decompositions of 2x2 and 3x3 matrices (the Python face of ``shapematch._core``).

Values policy: ``svd``, ``eigh``, ``polar`` and ``det`` never raise because of values; an item
with a NaN or infinite entry gives NaN outputs for that item only. ``inv`` raises
``numpy.linalg.LinAlgError`` naming the first exactly singular item, as NumPy does. Shape and
dtype problems raise ``ValueError`` / ``TypeError`` naming the argument.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shapematch import _core

__all__ = ["EighResult", "PolarResult", "SVDResult", "det", "eigh", "inv", "polar", "svd"]


class SVDResult(NamedTuple):
    """``A = U @ (S[..., None] * Vh)``, as returned by :func:`svd`."""

    U: NDArray[np.floating]
    S: NDArray[np.floating]
    Vh: NDArray[np.floating]


class EighResult(NamedTuple):
    """``A @ eigenvectors = eigenvectors * eigenvalues[..., None, :]``, from :func:`eigh`."""

    eigenvalues: NDArray[np.floating]
    eigenvectors: NDArray[np.floating]


class PolarResult(NamedTuple):
    """``A = rotation @ stretch``, from :func:`polar`."""

    rotation: NDArray[np.floating]
    stretch: NDArray[np.floating]


def _real_array(a: ArrayLike, name: str) -> np.ndarray:
    """``a`` as a float32 or float64 array; other real dtypes become float64."""
    arr = np.asarray(a)
    if arr.dtype.kind == "c":
        raise TypeError(f"{name} must be real, got complex dtype {arr.dtype}")
    if arr.dtype.kind not in "fiub":
        raise TypeError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    if arr.dtype != np.float32 and arr.dtype != np.float64:
        arr = arr.astype(np.float64)
    return arr


def _c_aligned(a: np.ndarray, dtype=None) -> np.ndarray:
    """``a`` C-contiguous and aligned (the compiled kernels borrow it as a slice; arrays
    deserialised from a network buffer can be unaligned), copying only if needed."""
    return np.require(a, dtype=dtype, requirements=("C", "A"))


def _stack(a: ArrayLike, name: str = "a") -> tuple[np.ndarray, tuple[int, ...]]:
    """Validate a ``(..., n, n)`` stack, n in {2, 3}; return it as ``(B, n, n)`` C-ordered."""
    arr = _real_array(a, name)
    if arr.ndim < 2 or arr.shape[-1] != arr.shape[-2] or arr.shape[-1] not in (2, 3):
        raise ValueError(
            f"{name} must have shape (..., 2, 2) or (..., 3, 3), got shape {arr.shape}"
        )
    n = arr.shape[-1]
    batch = arr.shape[:-2]
    return _c_aligned(arr.reshape((-1, n, n))), batch


def svd(a: ArrayLike, *, rotations: bool = False) -> SVDResult:
    """Singular value decomposition of a stack of 2x2 or 3x3 matrices: ``A = U diag(S) Vh``.

    By default as :func:`numpy.linalg.svd`: ``S >= 0`` descending, ``U`` and ``Vh``
    orthogonal. With ``rotations=True``, ``det U = det Vh = +1`` and ``|S|`` descending, with
    only the last singular value possibly negative (it carries the sign of ``det A``): the
    form used for deformation gradients in simulation.

    Parameters
    ----------
    a : array_like, shape (..., n, n), n in {2, 3}
        The matrices.
    rotations : bool
        Return proper rotations with the sign on the smallest singular value.

    Returns
    -------
    SVDResult
        ``U`` (..., n, n), ``S`` (..., n), ``Vh`` (..., n, n), in the dtype of ``a`` (float32
        or float64).

    Notes
    -----
    Guaranteed for every finite input (ε the dtype's machine epsilon):
    ``‖U diag(S) Vh − A‖_F ≤ 100 ε ‖A‖_F``, ``‖UᵀU − I‖_max ≤ 100 ε``, and each singular
    value within ``100 ε σ₁`` of the exact one. Entries anywhere in the floating-point range
    are handled without overflow. A matrix with NaN or infinite entries gives NaN outputs.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> U, S, Vh = shapematch.svd(np.diag([1.0, -3.0]))
    >>> S
    array([3., 1.])
    >>> shapematch.svd(np.diag([1.0, -3.0]), rotations=True).S
    array([ 3., -1.])
    """
    stack, batch = _stack(a)
    u, s, vh = _core.svd(stack, rotations)
    n = stack.shape[-1]
    return SVDResult(u.reshape((*batch, n, n)), s.reshape((*batch, n)), vh.reshape((*batch, n, n)))


def eigh(a: ArrayLike) -> EighResult:
    """Eigendecomposition of a stack of symmetric 2x2 or 3x3 matrices.

    Only the lower triangle is read, as :func:`numpy.linalg.eigh` with ``UPLO='L'``.

    Returns
    -------
    EighResult
        ``eigenvalues`` (..., n) ascending and ``eigenvectors`` (..., n, n), orthonormal
        columns, column ``i`` belonging to ``eigenvalues[..., i]``.

    Notes
    -----
    ``‖A V − V Λ‖_F ≤ 100 ε ‖A‖_F``, ``‖VᵀV − I‖_max ≤ 100 ε`` and every eigenvalue within
    ``100 ε ‖A‖_F`` of the exact one.

    Examples
    --------
    >>> import shapematch
    >>> shapematch.eigh([[2.0, 1.0], [1.0, 2.0]]).eigenvalues
    array([1., 3.])
    """
    stack, batch = _stack(a)
    w, v = _core.eigh(stack)
    n = stack.shape[-1]
    return EighResult(w.reshape((*batch, n)), v.reshape((*batch, n, n)))


def polar(a: ArrayLike) -> PolarResult:
    """Right polar decomposition ``A = R S`` of a stack of 2x2 or 3x3 matrices.

    ``R`` is a proper rotation (``det R = +1``, also for reflections and inverted elements),
    ``S`` symmetric; ``S`` is positive semi-definite whenever ``det A >= 0``.

    Notes
    -----
    ``‖R S − A‖_F ≤ 100 ε ‖A‖_F`` and ``‖S − Sᵀ‖_F ≤ 100 ε ‖A‖_F``.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> R, S = shapematch.polar(np.array([[0.0, -2.0], [2.0, 0.0]]))
    >>> R
    array([[ 0., -1.],
           [ 1.,  0.]])
    """
    stack, batch = _stack(a)
    r, s = _core.polar(stack)
    n = stack.shape[-1]
    return PolarResult(r.reshape((*batch, n, n)), s.reshape((*batch, n, n)))


def det(a: ArrayLike) -> NDArray[np.floating]:
    """Determinants of a stack of 2x2 or 3x3 matrices, shape ``a.shape[:-2]``.

    Examples
    --------
    >>> import shapematch
    >>> float(shapematch.det([[1.0, 2.0], [3.0, 4.0]]))
    -2.0
    """
    stack, batch = _stack(a)
    return _core.det(stack).reshape(batch)


def inv(a: ArrayLike) -> NDArray[np.floating]:
    """Inverses of a stack of 2x2 or 3x3 matrices.

    Raises
    ------
    numpy.linalg.LinAlgError
        For the first item (in C order) that is exactly singular: its determinant, after
        scaling the matrix to unit largest entry, is zero. The message names its index.

    Examples
    --------
    >>> import shapematch
    >>> shapematch.inv([[2.0, 0.0], [0.0, 4.0]])
    array([[0.5 , 0.  ],
           [0.  , 0.25]])
    """
    stack, batch = _stack(a)
    try:
        out = _core.inv(stack)
    except np.linalg.LinAlgError as e:
        flat = e.args[1]
        where = tuple(int(i) for i in np.unravel_index(flat, batch)) if batch else ()
        raise np.linalg.LinAlgError(f"Singular matrix at index {where} of a") from None
    n = stack.shape[-1]
    return out.reshape((*batch, n, n))
