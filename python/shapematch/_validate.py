"""Input validation shared by every public function: arrays, dtypes, layouts and options.

Arrays of any memory layout are accepted (C or Fortran order, strided, negative or zero
strides, unaligned, read-only, either byte order): the compiled kernels then get a native,
C-ordered, aligned copy where the input is not one already, so every layout gives the same
bits as a C-contiguous copy of the same values.
"""

from __future__ import annotations

import math
import operator
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "atom_indices",
    "c_aligned",
    "choice",
    "count",
    "flag",
    "nonfinite_point",
    "real_array",
    "tolerance",
]

#: Items of the first axis checked for NaN and infinity at a time (the boolean temporary).
_FINITE_BLOCK = 4096


def real_array(a: ArrayLike, name: str) -> np.ndarray:
    """``a`` as a float32 or float64 array in native byte order; other real dtypes become
    float64. Complex and non-numeric input raise ``TypeError`` naming ``name``."""
    arr = np.asarray(a)
    if arr.dtype.kind == "c":
        raise TypeError(f"{name} must be real, got complex dtype {arr.dtype}")
    if arr.dtype.kind not in "fiub":
        raise TypeError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    if not arr.dtype.isnative:
        arr = arr.astype(arr.dtype.newbyteorder("="))
    if arr.dtype != np.float32 and arr.dtype != np.float64:
        arr = arr.astype(np.float64)
    return arr


def c_aligned(a: np.ndarray, dtype=None) -> np.ndarray:
    """``a`` C-contiguous and aligned (the compiled kernels borrow it as a slice; arrays
    deserialised from a network buffer can be unaligned), copying only if needed."""
    return np.require(a, dtype=dtype, requirements=("C", "A"))


def flag(value: object, name: str) -> bool:
    """A boolean option: ``bool``, ``numpy.bool_`` or the integers 0 and 1 (anything with
    ``__index__``); anything else raises ``TypeError`` naming the option."""
    if value is True or value is False:
        return value  # type: ignore[return-value]
    if isinstance(value, np.bool_):
        return bool(value)
    try:
        i = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise TypeError(f"{name} must be a bool (or 0 or 1), got {type(value).__name__}") from None
    if i not in (0, 1):
        raise TypeError(f"{name} must be a bool (or 0 or 1), got {i}")
    return bool(i)


def count(value: object, name: str, minimum: int = 1) -> int:
    """An integer option of at least ``minimum`` (anything with ``__index__``; not a bool)."""
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    try:
        i = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}") from None
    if i < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {i}")
    return i


def tolerance(value: object, name: str) -> float:
    """A finite, non-negative real option (a tolerance)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    if isinstance(value, np.complexfloating):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    x = float(value)
    if not math.isfinite(x) or x < 0:
        raise ValueError(f"{name} must be finite and >= 0, got {x}")
    return x


def choice(value: object, name: str, options: tuple[str, ...]) -> str:
    """One of the strings ``options``."""
    if not isinstance(value, str) or value not in options:
        listed = ", ".join(repr(o) for o in options)
        raise ValueError(f"{name} must be one of {listed}, got {value!r}")
    return value


def atom_indices(atoms: ArrayLike | None, n: int, name: str) -> np.ndarray | None:
    """Atoms picked by ``atoms`` among ``n``: integer indices (negative ones count from the
    end, each atom at most once) or a boolean mask of length ``n``; ``None`` (all atoms)
    stays ``None``. Returns the indices as ``intp``, in the order given."""
    if atoms is None:
        return None
    a = np.asarray(atoms)
    if a.size == 0 and a.ndim == 1:
        # Before the dtype: an empty list is float64 to NumPy, yet it selects nothing.
        raise ValueError(f"{name} selects no atoms")
    if a.dtype == np.bool_:
        if a.shape != (n,):
            raise ValueError(f"{name} as a boolean mask must have shape ({n},), got {a.shape}")
        idx = np.flatnonzero(a)
    elif a.dtype.kind in "iu":
        if a.ndim != 1:
            raise ValueError(f"{name} must be 1-d atom indices, got shape {a.shape}")
        idx = a.astype(np.intp)
        bad = np.flatnonzero((idx < -n) | (idx >= n))
        if len(bad):
            raise ValueError(f"{name}[{bad[0]}] = {a[bad[0]]} is out of range for {n} atoms")
        idx = np.where(idx < 0, idx + n, idx)
        if len(np.unique(idx)) != len(idx):
            raise ValueError(f"{name} names an atom more than once")
    else:
        raise TypeError(f"{name} must be atom indices or a boolean mask, got dtype {a.dtype}")
    if not len(idx):
        raise ValueError(f"{name} selects no atoms")
    return idx


def nonfinite_point(a: np.ndarray) -> tuple[int, ...] | None:
    """The index (every axis but the last, the coordinates') of the first point of ``a``
    with a NaN or infinite coordinate, or None. Checked before any arithmetic on ``a`` (which
    would warn on infinities), a block of the first axis at a time."""
    for start in range(0, len(a), _FINITE_BLOCK):
        bad = np.argwhere(~np.isfinite(a[start : start + _FINITE_BLOCK]).all(axis=-1))
        if len(bad):
            return (start + int(bad[0][0]), *map(int, bad[0][1:]))
    return None


def check_weights(
    value: ArrayLike | None, n: int, per: str = "landmark", dtype=np.float64
) -> np.ndarray | None:
    """Weights ``(n,)``, one ``per`` landmark (or fit atom), checked as :func:`align` checks
    them (finite, non-negative, not all zero), C-contiguous in ``dtype``; None stays None."""
    if value is None:
        return None
    w = real_array(value, "weights")
    if w.shape != (n,):
        raise ValueError(f"weights must have shape ({n},), one per {per}, got {w.shape}")
    bad = np.flatnonzero(~np.isfinite(w))
    if len(bad):
        raise ValueError(f"weights[{bad[0]}]: weight is NaN or infinite")
    negative = np.flatnonzero(w < 0)
    if len(negative):
        raise ValueError(f"weights[{negative[0]}] is negative; weights must be >= 0")
    if not np.any(w > 0):
        raise ValueError("weights are all zero; at least one weight must be positive")
    return c_aligned(w, dtype)


def positive(value: object, name: str) -> float:
    """A positive, finite real option."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}") from None
    if not (v > 0 and math.isfinite(v)):
        raise ValueError(f"{name} must be positive and finite, got {value}")
    return v


# --- point-set pairs: the align family's inputs, broadcast and flattened for the core ---


class Prepared(NamedTuple):
    source: np.ndarray
    target: np.ndarray
    weights: np.ndarray | None
    batch: tuple[int, ...]
    own: dict[str, tuple[int, ...]]


def flat_batch(
    a: np.ndarray, own: tuple[int, ...], batch: tuple[int, ...], tail: tuple[int, ...], dtype
):
    """``a`` as a C-ordered ``(1 or B, *tail)`` array: a single item stays single (the core
    broadcasts it), a partially broadcast one is expanded."""
    if math.prod(own) == 1:
        out = a.reshape((1, *tail))
    elif own == batch:
        out = a.reshape((-1, *tail))
    else:
        out = np.broadcast_to(a, (*batch, *tail)).reshape((-1, *tail))
    return c_aligned(out, dtype)


def prepare_pairs(source: ArrayLike, target: ArrayLike, weights: ArrayLike | None) -> Prepared:
    src = real_array(source, "source")
    tgt = real_array(target, "target")
    for name, a in (("source", src), ("target", tgt)):
        if a.ndim < 2 or a.shape[-1] not in (2, 3):
            raise ValueError(
                f"{name} must have shape (..., n, 2) or (..., n, 3), got shape {a.shape}"
            )
    if src.shape[-2:] != tgt.shape[-2:]:
        raise ValueError(
            f"source and target must have the same number of points and dimension, got "
            f"{src.shape[-2]} points of dimension {src.shape[-1]} and {tgt.shape[-2]} of "
            f"dimension {tgt.shape[-1]}"
        )
    n, d = src.shape[-2:]
    if n == 0:
        raise ValueError("source and target have no points")
    dtype = np.float32 if src.dtype == np.float32 and tgt.dtype == np.float32 else np.float64
    own = {"source": src.shape[:-2], "target": tgt.shape[:-2]}
    w = None
    if weights is not None:
        w = real_array(weights, "weights")
        if w.ndim < 1 or w.shape[-1] != n:
            raise ValueError(f"weights must have shape (..., {n}), got shape {w.shape}")
        own["weights"] = w.shape[:-1]
    try:
        batch = np.broadcast_shapes(*own.values())
    except ValueError:
        shapes = ", ".join(f"{k} {v}" for k, v in own.items())
        raise ValueError(f"batch shapes do not broadcast: {shapes}") from None
    return Prepared(
        flat_batch(src, own["source"], batch, (n, d), dtype),
        flat_batch(tgt, own["target"], batch, (n, d), dtype),
        None if w is None else flat_batch(w, own["weights"], batch, (n,), dtype),
        batch,
        own,
    )


def empty_results(prep: Prepared, *tails: tuple[int, ...], rank: bool = True) -> list[np.ndarray]:
    """Empty results of a zero-size batch: one array of shape ``(*batch, *tail)`` per tail in
    the input's dtype, then the int64 ``rank``."""
    out = [np.zeros((*prep.batch, *tail), dtype=prep.source.dtype) for tail in tails]
    if rank:
        out.append(np.zeros(prep.batch, dtype=np.int64))
    return out


def single_pair(source: np.ndarray, target: np.ndarray) -> Prepared:
    return Prepared(source, target, None, (), {"source": (), "target": ()})


def input_error(e: ValueError, prep: Prepared) -> ValueError:
    """The core's refusal of an input's values (its ``kind``, ``argument``, flat ``item`` and
    ``point``, -1 for none) as a message with the index in the caller's own array; any other
    error as it is."""
    kind = getattr(e, "kind", None)
    if kind is None:
        return e
    arg, item, point = e.argument, e.item, e.point  # type: ignore[attr-defined]
    own = prep.own.get(arg, ())
    idx: tuple[int, ...] = ()
    if math.prod(own) > 1 and item >= 0:
        idx = tuple(int(i) for i in np.unravel_index(item, prep.batch))[
            len(prep.batch) - len(own) :
        ]
    if point >= 0:
        idx = (*idx, int(point))
    where = f"[{', '.join(map(str, idx))}]" if idx else ""
    if kind == "non_finite":
        what = "point" if arg != "weights" else "weight"
        return ValueError(f"{arg}{where}: {what} is NaN or infinite")
    if kind == "negative_weight":
        return ValueError(f"weights{where} is negative; weights must be >= 0")
    return ValueError(f"weights{where} are all zero; at least one weight must be positive")
