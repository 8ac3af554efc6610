"""The NumPy API's batched functions on dask arrays: each chunk of the batch one task that
runs the compiled kernel."""

from __future__ import annotations

import re
from typing import Any, NamedTuple

import numpy as np

import shapematch as sm
from shapematch._validate import flag

try:
    import dask.array as da
except ImportError:  # pragma: no cover - exercised only without the extra
    raise ImportError("shapematch.dask needs dask: pip install 'shapematch[dask]'") from None


class AlignmentArrays(NamedTuple):
    """The fields of :class:`shapematch.Alignment` as lazy dask arrays, from :func:`align`.

    Attributes
    ----------
    rotation : (B, d, d)
    translation : (B, d)
    scale : (B,)
    rmsd : (B,)
    rank : (B,)
        int64.

    Examples
    --------
    >>> import numpy as np, dask.array as da, shapematch.dask as smd
    >>> ref = np.random.default_rng(0).standard_normal((5, 3))
    >>> fits = smd.align(da.from_array(np.stack([ref + 1.0] * 4), chunks=2), ref)
    >>> fits.translation.compute().round(12) + 0.0
    array([[-1., -1., -1.],
           [-1., -1., -1.],
           [-1., -1., -1.],
           [-1., -1., -1.]])
    """

    rotation: Any
    translation: Any
    scale: Any
    rmsd: Any
    rank: Any


def _as_dask(a: Any) -> Any:
    """A dask array whose trailing two axes are single chunks (numpy input: one chunk)."""
    if isinstance(a, da.Array):
        if a.ndim < 2:
            raise ValueError(f"expected points (..., n, d), got shape {a.shape}")
        return a.rechunk({a.ndim - 1: -1, a.ndim - 2: -1})
    return None


def _pair(source: Any, target: Any) -> tuple[Any, np.ndarray | None, bool]:
    """The batched dask operand, the in-memory one (or None), and whether source is batched."""
    s, t = _as_dask(source), _as_dask(target)
    if s is not None and t is not None:
        if s.ndim != 3 or t.ndim != 3:
            raise ValueError(f"expected (B, n, d) arrays, got {s.shape} and {t.shape}")
        if s.shape != t.shape:
            raise ValueError(f"source {s.shape} and target {t.shape} differ")
        return da.stack([s, t.rechunk(s.chunks)], axis=1), None, True
    if s is None and t is None:
        raise TypeError("at least one of source and target must be a dask array")
    batched, other = (s, target) if s is not None else (t, source)
    other = np.asarray(other)
    if batched.ndim < 3 or other.shape != batched.shape[-2:]:
        raise ValueError(
            f"expected a (..., n, d) dask array and an (n, d) array, got {batched.shape} "
            f"and {other.shape}"
        )
    return batched, other, s is not None


def _result_dtype(*arrays: Any) -> np.dtype:
    f32 = all(np.dtype(a.dtype) == np.float32 for a in arrays)
    return np.dtype(np.float32) if f32 else np.dtype(np.float64)


def _operands(block, other, batched_source, stacked):
    """(source, target) of one chunk: split a stacked pair, or put the in-memory operand on
    its side."""
    if stacked:
        return block[:, 0], block[:, 1]
    return (block, other) if batched_source else (other, block)


def _align_block(block, other, batched_source, scale, reflection, stacked, block_info=None):
    src, tgt = _operands(block, other, batched_source, stacked)
    try:
        fit = sm.align(src, tgt, scale=scale, reflection=reflection)
    except ValueError as e:
        raise _global_error(e, block_info) from None
    batch, d = fit.rotation.shape[:-2], fit.rotation.shape[-1]
    return np.concatenate(
        [
            fit.rotation.reshape(*batch, d * d),
            fit.translation,
            fit.scale[..., None],
            fit.rmsd[..., None],
            fit.rank[..., None].astype(fit.rmsd.dtype),
        ],
        axis=-1,
    )


def align(
    source: Any, target: Any, *, scale: bool = False, reflection: bool = False
) -> AlignmentArrays:
    """:func:`shapematch.align` chunk by chunk.

    Parameters
    ----------
    source, target : dask or NumPy array
        A dask array ``(B, n, d)`` chunked along B and an ``(n, d)`` array (either way
        round), or two dask arrays of the same shape.
    scale : bool
        Also fit a uniform scale.
    reflection : bool
        Allow an improper orthogonal map where it fits better.

    Returns
    -------
    AlignmentArrays
        Lazy arrays of every field (``rank`` as int64).

    Examples
    --------
    >>> import numpy as np, dask.array as da, shapematch.dask as smd
    >>> ref = np.random.default_rng(0).standard_normal((5, 3))
    >>> frames = da.from_array(np.stack([ref, ref + 2.0]), chunks=1)
    >>> bool(smd.align(frames, ref).rmsd.max().compute() < 1e-12)
    True
    """
    scale, reflection = flag(scale, "scale"), flag(reflection, "reflection")
    batched, other, batched_source = _pair(source, target)
    stacked = other is None
    d = batched.shape[-1]
    dtype = _result_dtype(batched) if stacked else _result_dtype(batched, other)
    width = d * d + d + 3
    batch = batched.ndim - (3 if stacked else 2)
    packed = batched.map_blocks(
        _align_block,
        other,
        batched_source,
        scale,
        reflection,
        stacked,
        dtype=dtype,
        drop_axis=list(range(batch, batched.ndim)),
        new_axis=[batch],
        chunks=(*batched.chunks[:batch], (width,)),
        meta=np.empty((0,) * batch + (width,), dtype=dtype),
    )
    shape = batched.shape[:batch]
    return AlignmentArrays(
        packed[..., : d * d].reshape(*shape, d, d),
        packed[..., d * d : d * d + d],
        packed[..., d * d + d],
        packed[..., d * d + d + 1],
        packed[..., d * d + d + 2].astype(np.int64),
    )


def _global_error(exc: ValueError, block_info) -> ValueError:
    """The message of a chunk's error with its first index made an index of the whole
    array: ``source[3, 2]`` in a chunk starting at item 1000 is ``source[1003, 2]``."""
    start = block_info[0]["array-location"][0][0] if block_info else 0
    msg = re.sub(r"\[(\d+)", lambda m: f"[{int(m.group(1)) + start}", str(exc), count=1)
    return ValueError(msg)


def _rmsd_block(block, other, batched_source, superpose, stacked, block_info=None):
    src, tgt = _operands(block, other, batched_source, stacked)
    try:
        return sm.rmsd(src, tgt, superpose=superpose)
    except ValueError as e:
        raise _global_error(e, block_info) from None


def rmsd(source: Any, target: Any, *, superpose: bool = True) -> Any:
    """:func:`shapematch.rmsd` chunk by chunk.

    Parameters
    ----------
    source, target : dask or NumPy array
        As in :func:`align`.
    superpose : bool
        After the optimal superposition (the default), else of the coordinates as given.

    Returns
    -------
    dask array, shape (B,)
        Lazy.

    Examples
    --------
    >>> import numpy as np, dask.array as da, shapematch.dask as smd
    >>> ref = np.zeros((4, 3))
    >>> frames = da.from_array(np.stack([ref, ref + 1.0]), chunks=1)
    >>> smd.rmsd(frames, ref, superpose=False).compute()
    array([0.        , 1.73205081])
    """
    superpose = flag(superpose, "superpose")
    batched, other, batched_source = _pair(source, target)
    stacked = other is None
    dtype = _result_dtype(batched) if stacked else _result_dtype(batched, other)
    # Every axis before the points' two is a batch axis, as in the NumPy API.
    batch = batched.ndim - (3 if stacked else 2)
    return batched.map_blocks(
        _rmsd_block,
        other,
        batched_source,
        superpose,
        stacked,
        dtype=dtype,
        drop_axis=list(range(batch, batched.ndim)),
        chunks=batched.chunks[:batch],
        meta=np.empty((0,) * batch, dtype=dtype),
    )


def _stack_of_matrices(a: Any) -> Any:
    if not isinstance(a, da.Array):
        raise TypeError(f"expected a dask array, got {type(a).__name__}")
    if a.ndim != 3 or a.shape[1] != a.shape[2] or a.shape[1] not in (2, 3):
        raise ValueError(f"expected a (B, 2, 2) or (B, 3, 3) dask array, got {a.shape}")
    return a.rechunk({1: -1, 2: -1})


def _svd_block(block, rotations):
    u, s, vh = sm.svd(block, rotations=rotations)
    b, n = len(block), block.shape[-1]
    # Explicit widths: reshape(0, -1) of an empty chunk is ambiguous and fails.
    return np.concatenate([u.reshape(b, n * n), s, vh.reshape(b, n * n)], axis=1)


def svd(a: Any, *, rotations: bool = False) -> tuple[Any, Any, Any]:
    """:func:`shapematch.svd` chunk by chunk.

    Parameters
    ----------
    a : dask array, shape (B, n, n), n in {2, 3}
        The matrices, chunked along B.
    rotations : bool
        ``U`` and ``Vh`` proper rotations (the last singular value signed), as in
        :func:`shapematch.svd`.

    Returns
    -------
    tuple of dask arrays
        Lazy ``(U, S, Vh)``.

    Examples
    --------
    >>> import numpy as np, dask.array as da, shapematch.dask as smd
    >>> a = da.from_array(np.stack([np.diag([3.0, 1.0]), np.diag([1.0, 2.0])]), chunks=1)
    >>> smd.svd(a)[1].compute()
    array([[3., 1.],
           [2., 1.]])
    """
    rotations = flag(rotations, "rotations")
    a = _stack_of_matrices(a)
    n = a.shape[1]
    width = 2 * n * n + n
    dtype = _result_dtype(a) if a.dtype in (np.float32, np.float64) else np.dtype(np.float64)
    packed = a.map_blocks(
        _svd_block,
        rotations,
        dtype=dtype,
        drop_axis=[2],
        chunks=(a.chunks[0], (width,)),
        meta=np.empty((0, width), dtype=dtype),
    )
    b = a.shape[0]
    return (
        packed[:, : n * n].reshape(b, n, n),
        packed[:, n * n : n * n + n],
        packed[:, n * n + n :].reshape(b, n, n),
    )


def _polar_block(block):
    r, s = sm.polar(block)
    b, n = len(block), block.shape[-1]
    return np.concatenate([r.reshape(b, n * n), s.reshape(b, n * n)], axis=1)


def polar(a: Any) -> tuple[Any, Any]:
    """:func:`shapematch.polar` chunk by chunk.

    Parameters
    ----------
    a : dask array, shape (B, n, n), n in {2, 3}
        The matrices, chunked along B.

    Returns
    -------
    tuple of dask arrays
        Lazy ``(rotation, stretch)``.

    Examples
    --------
    >>> import numpy as np, dask.array as da, shapematch.dask as smd
    >>> a = da.from_array(np.stack([np.diag([2.0, 3.0])] * 2), chunks=1)
    >>> smd.polar(a)[1].compute()[0]
    array([[2., 0.],
           [0., 3.]])
    """
    a = _stack_of_matrices(a)
    n = a.shape[1]
    dtype = _result_dtype(a) if a.dtype in (np.float32, np.float64) else np.dtype(np.float64)
    packed = a.map_blocks(
        _polar_block,
        dtype=dtype,
        drop_axis=[2],
        chunks=(a.chunks[0], (2 * n * n,)),
        meta=np.empty((0, 2 * n * n), dtype=dtype),
    )
    b = a.shape[0]
    return packed[:, : n * n].reshape(b, n, n), packed[:, n * n :].reshape(b, n, n)
