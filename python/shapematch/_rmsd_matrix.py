"""The all-vs-all RMSD matrix of a set of frames, or of two sets against each other.

float32 frames go to the core's tiled kernel (``shapematch::pairwise``: each frame centred
once, the pairs' cross sums from tiles of frames as in a matrix product, the RMSD from
``E₀ − 2λ`` by QCP), which reports progress after each band of rows.
Other dtypes keep the guarantees of float64 :func:`shapematch.rmsd`: one batched call per
row (row ``i`` against frames ``i + 1, …``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shapematch import _core
from shapematch._align import rmsd
from shapematch._validate import (
    atom_indices,
    c_aligned,
    check_weights,
    flag,
    nonfinite_point,
    real_array,
)

__all__ = [
    "check_finite",
    "compute",
    "condensed_start",
    "gigabytes",
    "rmsd_matrix",
]


def _stack(a: ArrayLike, name: str) -> np.ndarray:
    f = real_array(a, name)
    if f.ndim != 3 or f.shape[-1] not in (2, 3):
        raise ValueError(f"{name} must have shape (frames, n, 2|3), got shape {f.shape}")
    if f.shape[1] == 0:
        raise ValueError(f"{name} has no atoms")
    return f


def check_finite(frames: np.ndarray, name: str, atoms: np.ndarray | None = None) -> None:
    """Raise ``ValueError`` naming the first frame (and atom) of ``frames`` with a NaN or
    infinite coordinate; ``atoms`` maps the columns back to the caller's atom indices."""
    bad = nonfinite_point(frames)
    if bad is not None:
        f, k = bad
        atom = int(k if atoms is None else atoms[k])
        raise ValueError(f"{name}[{f}] (frame {f}, atom {atom}) is NaN or infinite")


def gigabytes(nbytes: int) -> str:
    """A size for a message: ``37.3 GB``."""
    return f"{nbytes / 1e9:.3g} GB"


def condensed_start(i: int, count: int) -> int:
    """Where row ``i``'s pairs ``(i, i + 1), …, (i, count − 1)`` begin in the condensed
    (``scipy.spatial.distance.pdist``) order."""
    return i * (2 * count - i - 1) // 2


def _check_out(out: object, shape: tuple[int, ...], dtype, inputs: tuple) -> np.ndarray:
    if not isinstance(out, np.ndarray):
        raise TypeError(f"out must be a NumPy array, got {type(out).__name__}")
    if out.dtype != dtype:
        raise TypeError(f"out must have dtype {np.dtype(dtype)}, got {out.dtype}")
    if out.shape != shape:
        raise ValueError(f"out must have shape {shape}, got {out.shape}")
    if not out.flags.writeable:
        raise ValueError("out is read-only")
    if any(isinstance(x, np.ndarray) and np.may_share_memory(out, x) for x in inputs):
        raise ValueError("out overlaps an input")
    return out


def rmsd_matrix(
    a: ArrayLike,
    b: ArrayLike | None = None,
    *,
    weights: ArrayLike | None = None,
    atoms: ArrayLike | None = None,
    condensed: bool | None = None,
    out: np.ndarray | None = None,
) -> NDArray[np.floating]:
    """The RMSD after optimal superposition of every pair of frames.

    ``b=None`` gives the pairs within ``a``: by default condensed, in the order of
    ``scipy.spatial.distance.pdist`` (``(0, 1), (0, 2), …, (1, 2), …``), which
    ``scipy.spatial.distance.squareform`` and ``scipy.cluster.hierarchy.linkage`` take;
    ``condensed=False`` gives the square ``(len(a), len(a))`` matrix. With ``b``, the full
    ``(len(a), len(b))`` block ``M[i, j] = rmsd(b[j], a[i])``.

    Parameters
    ----------
    a, b : array_like, shape (frames, n, d), d in {2, 3}
        Frames whose atoms correspond by index (the same ``n`` and ``d`` in both).
    weights : array_like, shape (k,), optional
        One non-negative weight per atom of ``atoms`` (all ``n`` by default), not all zero.
    atoms : array_like of int or bool, optional
        The atoms fitted and measured (indices or a mask over the ``n`` atoms); all by
        default.
    condensed : bool, optional
        Condensed (the default without ``b``) or square; ``True`` with ``b`` is an error.
    out : ndarray, optional
        Where to write the result: the result's shape and dtype, writeable, overlapping no
        input.

    Returns
    -------
    ndarray
        float32 when every input is float32, else float64 (sums in float64 in any case).
        The square form's diagonal is exactly 0 and it is exactly symmetric: each pair is
        computed once and written to both places.

    Raises
    ------
    ValueError
        Shapes that differ or are not ``(frames, n, 2|3)``, a NaN or infinite frame (naming
        the array, frame and atom, before any pair is computed), bad weights, ``condensed``
        with ``b``, an ``out`` of the wrong shape, read-only or overlapping an input.
    TypeError
        ``out`` not a NumPy array or of another dtype, ``condensed`` not a bool, non-numeric
        frames.
    MemoryError
        The result cannot be allocated (the message gives its size).

    Notes
    -----
    Each pair's error is that of :func:`shapematch.rmsd` (README, "Guarantees of
    alignment"): ``|rmsd − exact| ≤ 100ε·ρ``, ρ the pair's RMS size about its centroids and ε
    the output's epsilon, at any offset from the origin; identical frames give exactly 0.
    For float32 this implies the tiled kernel's target, ``1e-4 Å + 1e-5·rmsd``, where
    ``100ε·ρ ≤ 1e-4 Å`` (ρ up to about 8 Å); beyond that the target is measured, not
    promised: the one-pass float32 values are kept only where their own bound is within
    ``16ε·ρ`` (else the pair is recomputed the two-pass way), and
    ``tests/test_rmsd_matrix.py`` checks the target on 214-atom sets within 1,000 Å of the
    origin.

    float32 frames take the core's tiled kernel (``shapematch::pairwise``: the RMSD from
    ``E₀ − 2λ``, λ by QCP, with a rounding bound checked per pair and the two-pass
    alignment where it could exceed ``16ε·ρ``); the AVX2 and baseline levels may differ in
    the last bits there, one level gives the same bits for a pair in any tile, block or
    thread count. Other dtypes make one batched :func:`shapematch.rmsd` call per row.

    Memory: the output (a ``MemoryError`` saying its size where it cannot be allocated),
    one copy of the frames where they need one (another dtype or layout, an ``atoms``
    selection) and one tile's buffers per thread.

    Examples
    --------
    >>> import numpy as np, shapematch as sm
    >>> base = np.random.default_rng(0).standard_normal((10, 3))
    >>> frames = np.stack([base, base + 1.0, base * 2.0])
    >>> m = sm.rmsd_matrix(frames)
    >>> m.shape, bool(m[0] < 1e-12)
    ((3,), True)
    """
    return compute(a, b, weights, atoms, condensed, out)


def compute(
    a: ArrayLike,
    b: ArrayLike | None,
    weights: ArrayLike | None,
    atoms: ArrayLike | None,
    condensed: bool | None,
    out: np.ndarray | None,
    progress: Callable[[int], None] | None = None,
) -> NDArray[np.floating]:
    """:func:`rmsd_matrix`, calling ``progress(pairs)`` after each row (the command line's
    progress bar)."""
    fa = _stack(a, "a")
    fb = None if b is None else _stack(b, "b")
    n, d = fa.shape[1:]
    if fb is not None and fb.shape[1:] != (n, d):
        raise ValueError(
            f"a and b must have the same atoms and dimension, got {fa.shape[1:]} and {fb.shape[1:]}"
        )
    if condensed is None:
        condensed = b is None
    else:
        condensed = flag(condensed, "condensed")
        if condensed and b is not None:
            raise ValueError("condensed=True needs b=None: pairs across a and b form a block")
    idx = atom_indices(atoms, n, "atoms")
    f32 = fa.dtype == np.float32 and (fb is None or fb.dtype == np.float32)
    dtype = np.float32 if f32 else np.float64
    sets = [("a", fa)] + ([] if fb is None else [("b", fb)])
    for k, (name, f) in enumerate(sets):
        if idx is not None:
            f = f[:, idx]
        sets[k] = (name, c_aligned(f, dtype))
    k = n if idx is None else len(idx)
    w = check_weights(weights, k, "fitted atom", dtype)
    for name, f in sets:
        check_finite(f, name, idx)
    fa = sets[0][1]
    count = len(fa)
    if fb is not None:
        fb = sets[1][1]
        shape: tuple[int, ...] = (count, len(fb))
    elif condensed:
        shape = (count * (count - 1) // 2,)
    else:
        shape = (count, count)
    if out is None:
        try:
            out = np.empty(shape, dtype=dtype)
        except MemoryError:
            need = math.prod(shape) * np.dtype(dtype).itemsize
            raise MemoryError(
                f"rmsd_matrix: the {shape} {np.dtype(dtype)} result needs {gigabytes(need)}, "
                "more than can be allocated (shapematch.dask.rmsd_matrix writes it to Zarr "
                "block by block)"
            ) from None
    else:
        out = _check_out(out, shape, dtype, (a, b, weights))
    if f32:
        return _tiled(fa, fb, w, condensed, out, progress)
    if fb is not None:
        for i in range(count):
            out[i] = rmsd(fb, fa[i], weights=w)
            if progress is not None:
                progress(len(fb))
        return out
    if not condensed:
        np.fill_diagonal(out, 0)
    for i in range(count - 1):
        row = rmsd(fa[i + 1 :], fa[i], weights=w)
        if condensed:
            start = condensed_start(i, count)
            out[start : start + len(row)] = row
        else:
            out[i, i + 1 :] = row
            out[i + 1 :, i] = row
        if progress is not None:
            progress(len(row))
    return out


def _tiled(
    fa: np.ndarray,
    fb: np.ndarray | None,
    w: np.ndarray | None,
    condensed: bool,
    out: np.ndarray,
    progress: Callable[[int], None] | None,
) -> np.ndarray:
    """float32 frames (C-contiguous, finite) through the core's tiled kernel, which calls
    ``progress`` after each band of rows. An ``out`` the core cannot write in place goes
    through a C-contiguous copy, but for a Fortran-ordered square, whose transpose is the
    same symmetric matrix in C order."""
    layout = "block" if fb is not None else "condensed" if condensed else "square"
    target, copy = out, False
    if not (out.flags.c_contiguous and out.flags.aligned):
        if layout == "square" and out.T.flags.c_contiguous and out.T.flags.aligned:
            target = out.T
        else:
            target, copy = np.empty(out.shape, dtype=np.float32), True
    _core.rmsd_matrix(fa, fb, w, layout, target, progress)
    if copy:
        out[...] = target
    return out
