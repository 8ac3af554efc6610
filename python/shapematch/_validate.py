"""Input validation shared by every public function: arrays, dtypes, layouts and options.

Arrays of any memory layout are accepted (C or Fortran order, strided, negative or zero
strides, unaligned, read-only, either byte order): the compiled kernels then get a native,
C-ordered, aligned copy where the input is not one already, so every layout gives the same
bits as a C-contiguous copy of the same values.
"""

from __future__ import annotations

import math
import operator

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
