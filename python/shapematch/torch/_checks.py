"""Validation of ``shapematch.torch``'s tensors, once per call, before any kernel runs.

The messages are the NumPy API's (``shapematch._validate``), in the caller's indices.
"""

from __future__ import annotations

import numpy as np
import torch

from shapematch._text import one_line

_LOW = (torch.float16, torch.bfloat16)
#: The dtypes the kernels compute in (and return for inputs all of one of them).
COMPUTED = (torch.float32, torch.float64)


def compute_dtype(*tensors: torch.Tensor | None) -> torch.dtype:
    """float32 or float64 by NumPy's promotion rule; float16 and bfloat16 compute in float32,
    integers in float64."""
    dtypes = [t.dtype for t in tensors if t is not None]
    if any(d == torch.float64 for d in dtypes):
        return torch.float64
    if all(d in (torch.float32, *_LOW) for d in dtypes):
        return torch.float32
    return torch.float64


def result_dtype(*tensors: torch.Tensor | None) -> torch.dtype:
    """The outputs' dtype: the computing one, or float16/bfloat16 where every input is."""
    dtypes = {t.dtype for t in tensors if t is not None}
    if len(dtypes) == 1 and next(iter(dtypes)) in _LOW:
        return next(iter(dtypes))
    return compute_dtype(*tensors)


def real_tensor(value: object, name: str) -> torch.Tensor:
    """A real tensor (array-likes are converted); complex or boolean is a ValueError."""
    t = value if isinstance(value, torch.Tensor) else torch.as_tensor(value)
    if t.is_complex() or t.dtype == torch.bool:
        raise ValueError(f"{name} must be real, got dtype {t.dtype}")
    return t


def same_device(**tensors: torch.Tensor | None) -> torch.device:
    given = {k: t for k, t in tensors.items() if t is not None}
    devices = [t.device for t in given.values()]
    if any(d != devices[0] for d in devices):
        listed = ", ".join(f"{k} on {t.device}" for k, t in given.items())
        raise ValueError(f"inputs must be on one device, got {listed}")
    return devices[0]


def finite(t: torch.Tensor, name: str, trailing: int, what: str) -> None:
    """ValueError naming the first non-finite item (the last ``trailing`` axes are one item:
    a point, a matrix, a weight) in the caller's indices."""
    bad = ~torch.isfinite(t)
    if trailing:
        bad = bad.flatten(-trailing).any(-1)
    if bool(bad.any()):
        index = [int(i) for i in torch.nonzero(bad)[0]] if bad.ndim else []
        raise ValueError(one_line(f"{name}{index}: {what} is NaN or infinite"))


def point_pairs(
    source: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None
) -> tuple[int, ...]:
    """Check the shapes of a pair of point sets ``(..., n, d)`` and weights ``(..., n)``;
    return the batch shape they broadcast to. Their values are :func:`pair_values`'s."""
    for name, t in (("source", source), ("target", target)):
        if t.ndim < 2 or t.shape[-1] not in (2, 3):
            raise ValueError(
                f"{name} must have shape (..., n, 2) or (..., n, 3), got shape {tuple(t.shape)}"
            )
    if source.shape[-2:] != target.shape[-2:]:
        raise ValueError(
            "source and target must have the same number of points and dimension, got "
            f"{source.shape[-2]} points of dimension {source.shape[-1]} and "
            f"{target.shape[-2]} of dimension {target.shape[-1]}"
        )
    if source.shape[-2] == 0:
        raise ValueError("source and target have no points")
    shapes = [tuple(source.shape[:-2]), tuple(target.shape[:-2])]
    if weights is not None:
        shapes.append(tuple(weights.shape[:-1]))
    try:
        # NumPy's rule, and a few times faster than torch.broadcast_shapes on a small call.
        batch = (
            shapes[0] if shapes.count(shapes[0]) == len(shapes) else np.broadcast_shapes(*shapes)
        )
    except ValueError:
        raise ValueError(
            "the batch shapes do not broadcast: source "
            f"{tuple(source.shape)}, target {tuple(target.shape)}"
            + ("" if weights is None else f", weights {tuple(weights.shape)}")
        ) from None
    if weights is not None and (weights.ndim < 1 or weights.shape[-1] != source.shape[-2]):
        raise ValueError(
            f"weights must have shape (..., {source.shape[-2]}), got shape {tuple(weights.shape)}"
        )
    return tuple(batch)


def pair_values(source: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None) -> None:
    """Finite points, finite non-negative weights not all zero in any item: checked inside
    the operators (data-dependent, so ``torch.compile`` leaves them to run time)."""
    finite(source, "source", 1, "point")
    finite(target, "target", 1, "point")
    if weights is not None:
        finite(weights, "weights", 0, "weight")
        negative = torch.nonzero(weights < 0)
        if len(negative):
            index = [int(i) for i in negative[0]]
            raise ValueError(f"weights{index} is negative; weights must be >= 0")
        zero = torch.nonzero(~(weights > 0).any(-1))
        if weights.ndim == 1 and len(zero):
            raise ValueError("weights are all zero; at least one weight must be positive")
        if len(zero):
            index = [int(i) for i in zero[0]]
            raise ValueError(f"weights{index} are all zero; at least one weight must be positive")


def square_stack(a: torch.Tensor, name: str = "a") -> None:
    if a.ndim < 2 or a.shape[-1] != a.shape[-2] or a.shape[-1] not in (2, 3):
        raise ValueError(
            f"{name} must have shape (..., 2, 2) or (..., 3, 3), got shape {tuple(a.shape)}"
        )
