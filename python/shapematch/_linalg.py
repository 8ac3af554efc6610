"""Batched decompositions of 2x2 and 3x3 matrices (the Python face of ``shapematch._core``).

Values policy: ``svd``, ``eigh``, ``polar`` and ``det`` never raise because of values; an item
with a NaN or infinite entry gives NaN outputs for that item only. ``inv`` raises
``numpy.linalg.LinAlgError`` naming the first exactly singular item, as NumPy does. Shape and
dtype problems raise ``ValueError`` / ``TypeError`` naming the argument.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shapematch import _core
from shapematch._validate import c_aligned, flag, real_array

__all__ = ["EighResult", "PolarResult", "SVDResult", "det", "eigh", "inv", "polar", "svd"]


class SVDResult(NamedTuple):
    """``A = U @ (S[..., None] * Vh)``, as returned by :func:`svd`.

    Attributes
    ----------
    U : (..., n, n)
        The left singular vectors as columns.
    S : (..., n)
        The singular values, descending.
    Vh : (..., n, n)
        The right singular vectors as rows.

    Examples
    --------
    >>> import shapematch
    >>> shapematch.svd([[3.0, 0.0], [0.0, -4.0]]).S
    array([4., 3.])
    """

    U: NDArray[np.floating]
    S: NDArray[np.floating]
    Vh: NDArray[np.floating]


class EighResult(NamedTuple):
    """``A @ eigenvectors = eigenvectors * eigenvalues[..., None, :]``, from :func:`eigh`.

    Attributes
    ----------
    eigenvalues : (..., n)
        Ascending.
    eigenvectors : (..., n, n)
        Orthonormal columns, one per eigenvalue.

    Examples
    --------
    >>> import shapematch
    >>> shapematch.eigh([[2.0, 0.0], [0.0, 1.0]]).eigenvalues
    array([1., 2.])
    """

    eigenvalues: NDArray[np.floating]
    eigenvectors: NDArray[np.floating]


class PolarResult(NamedTuple):
    """``A = rotation @ stretch``, from :func:`polar`.

    Attributes
    ----------
    rotation : (..., n, n)
        A proper rotation.
    stretch : (..., n, n)
        Symmetric.

    Examples
    --------
    >>> import shapematch
    >>> shapematch.polar([[2.0, 0.0], [0.0, 3.0]]).stretch
    array([[2., 0.],
           [0., 3.]])
    """

    rotation: NDArray[np.floating]
    stretch: NDArray[np.floating]


def _stack(a: ArrayLike, name: str = "a") -> tuple[np.ndarray, tuple[int, ...]]:
    """Validate a ``(..., n, n)`` stack, n in {2, 3}; return it as ``(B, n, n)`` C-ordered."""
    arr = real_array(a, name)
    if arr.ndim < 2 or arr.shape[-1] != arr.shape[-2] or arr.shape[-1] not in (2, 3):
        raise ValueError(
            f"{name} must have shape (..., 2, 2) or (..., 3, 3), got shape {arr.shape}"
        )
    n = arr.shape[-1]
    batch = arr.shape[:-2]
    return c_aligned(arr.reshape((-1, n, n))), batch


def _outputs(
    out: tuple[np.ndarray, ...] | None,
    shapes: Sequence[tuple[tuple[int, ...], tuple[int, ...]]],
    stack: np.ndarray,
) -> tuple[np.ndarray, ...] | None:
    """``out`` checked against the results' ``(shape, kernel shape)`` pairs and the dtype of
    ``stack``: the kernel-shaped views of the arrays, or ``None`` without ``out``."""
    if out is None:
        return None
    if not isinstance(out, tuple) or len(out) != len(shapes):
        raise TypeError(f"out must be a tuple of {len(shapes)} arrays")
    views = []
    for k, (o, (shape, kernel_shape)) in enumerate(zip(out, shapes)):
        if not isinstance(o, np.ndarray):
            raise TypeError(f"out[{k}] must be a NumPy array, got {type(o).__name__}")
        if o.dtype != stack.dtype:
            raise TypeError(f"out[{k}] must have dtype {stack.dtype}, got {o.dtype}")
        if o.shape != shape:
            raise ValueError(f"out[{k}] must have shape {shape}, got {o.shape}")
        if not (o.flags.c_contiguous and o.flags.aligned):
            raise ValueError(f"out[{k}] must be C-contiguous and aligned")
        if not o.flags.writeable:
            raise ValueError(f"out[{k}] is read-only")
        if any(np.may_share_memory(o, x) for x in (stack, *out[:k])):
            raise ValueError(f"out[{k}] overlaps the input or another output")
        views.append(o.reshape(kernel_shape))
    return tuple(views)


def svd(
    a: ArrayLike, *, rotations: bool = False, out: tuple[np.ndarray, ...] | None = None
) -> SVDResult:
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
    out : tuple of ndarray, optional
        Arrays to write ``(U, S, Vh)`` into, of the result shapes and the dtype ``a`` is
        computed in (float32 or float64), C-contiguous, writeable and not overlapping ``a``
        or each other; they are returned. Reusing them across calls (a simulation loop)
        saves allocating and first touching fresh memory, a large part of the time for
        big batches.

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
    b, n = stack.shape[0], stack.shape[-1]
    shapes = [((*batch, n, n), (b, n, n)), ((*batch, n), (b, n)), ((*batch, n, n), (b, n, n))]
    u, s, vh = _core.svd(stack, flag(rotations, "rotations"), _outputs(out, shapes, stack))
    if out is not None:
        return SVDResult(*out)
    return SVDResult(u.reshape((*batch, n, n)), s.reshape((*batch, n)), vh.reshape((*batch, n, n)))


def eigh(a: ArrayLike, *, out: tuple[np.ndarray, ...] | None = None) -> EighResult:
    """Eigendecomposition of a stack of symmetric 2x2 or 3x3 matrices.

    Only the lower triangle is read, as :func:`numpy.linalg.eigh` with ``UPLO='L'``: values
    above the diagonal, NaN and infinities included, are ignored.

    Parameters
    ----------
    a : array_like, shape (..., n, n), n in {2, 3}
        The matrices.
    out : tuple of ndarray, optional
        Arrays to write ``(eigenvalues, eigenvectors)`` into, as for :func:`svd`.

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
    b, n = stack.shape[0], stack.shape[-1]
    shapes = [((*batch, n), (b, n)), ((*batch, n, n), (b, n, n))]
    w, v = _core.eigh(stack, _outputs(out, shapes, stack))
    if out is not None:
        return EighResult(*out)
    return EighResult(w.reshape((*batch, n)), v.reshape((*batch, n, n)))


def polar(a: ArrayLike, *, out: tuple[np.ndarray, ...] | None = None) -> PolarResult:
    """Right polar decomposition ``A = R S`` of a stack of 2x2 or 3x3 matrices.

    ``R`` is a proper rotation (``det R = +1``, also for reflections and inverted elements),
    ``S`` symmetric; ``S`` is positive semi-definite whenever ``det A >= 0``.

    Parameters
    ----------
    a : array_like, shape (..., n, n), n in {2, 3}
        The matrices.
    out : tuple of ndarray, optional
        Arrays to write ``(rotation, stretch)`` into, as for :func:`svd`.

    Returns
    -------
    PolarResult
        ``rotation`` and ``stretch``, each ``(..., n, n)`` in the dtype of the matrices.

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
    b, n = stack.shape[0], stack.shape[-1]
    shapes = [((*batch, n, n), (b, n, n))] * 2
    r, s = _core.polar(stack, _outputs(out, shapes, stack))
    if out is not None:
        return PolarResult(*out)
    return PolarResult(r.reshape((*batch, n, n)), s.reshape((*batch, n, n)))


def det(a: ArrayLike) -> NDArray[np.floating]:
    """Determinants of a stack of 2x2 or 3x3 matrices, shape ``a.shape[:-2]``.

    Parameters
    ----------
    a : array_like, shape (..., n, n), n in {2, 3}
        The matrices, float32 or float64 (other real dtypes are taken as float64).

    Returns
    -------
    ndarray, shape (...)
        In the dtype of the matrices.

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

    Parameters
    ----------
    a : array_like, shape (..., n, n), n in {2, 3}
        The matrices, float32 or float64 (other real dtypes are taken as float64).

    Returns
    -------
    ndarray, shape (..., n, n)
        In the dtype of the matrices.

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
