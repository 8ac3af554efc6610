"""The start rotations of :func:`~shapematch.reorder`'s search: the changes between the
principal frames of source and target (sign combinations, and samples of what equal moments
leave undetermined: turns about a symmetric top's axis, a sphere of rotations for a
spherical top), and the caller's extra starts (given rotations, or a count of random ones).
"""

from __future__ import annotations

import math
import operator

import numpy as np
from numpy.typing import ArrayLike

from shapematch._pointsets import PrincipalAxes, principal_axes
from shapematch._validate import real_array

#: Principal moments closer than this (relative) leave the inertia frame undetermined;
DEGENERATE = 1e-3
#: so do moments closer than this many times their change between source and target: noise
#: splits equal moments about as much as it moves them (0.01 Å of noise splits adamantane's
#: by a few tenths of a percent, which the 1e-3 rule alone misses).
SPLIT = 10.0
#: Rotations tried about the unique axis of a symmetric top (and in a 2D circle): every 15°.
_TOP_ANGLES = 24
#: Rotations tried for a spherical top (every frame is an inertia frame), and the angle no
#: rotation is farther than from one of them (measured on 20,000 random rotations: 38.03°).
_SPHERE_ROTATIONS = 200
_SPHERE_COVER = math.radians(38.1)
#: Extra starts (``starts=``) at most: 10,000 take a few seconds on 1,000 atoms.
MAX_STARTS = 10_000
_SEED = 20261217


def _rotation_2d(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _quaternion_matrices(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def _sphere_rotations(count: int) -> np.ndarray:
    """A deterministic, nearly uniform set of rotations: the super-Fibonacci spiral of unit
    quaternions (Alexa 2022); 200 of them leave no rotation farther than about 38° away."""
    s = np.arange(count) + 0.5
    t = s / count
    psi = 1.533751168755204288118041  # the real root of ψ⁴ = ψ + 4
    a, b = 2 * np.pi * s / math.sqrt(2), 2 * np.pi * s / psi
    inner, outer = np.sqrt(t), np.sqrt(1 - t)
    q = np.column_stack(
        [inner * np.sin(a), inner * np.cos(a), outer * np.sin(b), outer * np.cos(b)]
    )
    return _quaternion_matrices(q)


def _sign_frames(d: int, reflection: bool) -> np.ndarray:
    """The sign combinations ``diag(±1, …)``: the proper ones first, the improper ones after
    them only with ``reflection``."""
    signs = np.array(np.meshgrid(*[[1.0, -1.0]] * d, indexing="ij")).reshape(d, -1).T
    proper = np.prod(signs, axis=1) > 0
    chosen = np.concatenate([signs[proper], signs[~proper]]) if reflection else signs[proper]
    return np.stack([np.diag(s) for s in chosen])


def close_moments(variances: np.ndarray, slack: float = 0.0) -> np.ndarray:
    """Which neighbouring pairs of the descending moments ``(2, d)`` of source and target are
    too close to order their axes, ``(d − 1,)``; also those no more than ``slack`` apart."""
    gap = np.min(variances[:, :-1] - variances[:, 1:], axis=0)
    change = np.abs(variances[0] - variances[1])
    top = variances[:, :-1].max(axis=0)
    close = (gap <= DEGENERATE * top) | (gap <= SPLIT * np.maximum(change[:-1], change[1:]))
    return close | (gap <= slack)


def covering(frames_x: PrincipalAxes, frames_y: PrincipalAxes, slack: float = 0.0) -> float:
    """The angle (radians) within which :func:`_degenerate_frames` puts a start of every
    rotation: none where the moments differ, half a step about a top's axis (or in 2D), and
    the largest gap of the sphere's samples."""
    close = close_moments(np.concatenate([frames_x.variances, frames_y.variances]), slack)
    if not close.any():
        return 0.0
    return _SPHERE_COVER if close.all() and len(close) == 2 else math.pi / _TOP_ANGLES


def _degenerate_frames(variances: np.ndarray, reflection: bool, slack: float = 0.0) -> np.ndarray:
    """Rotations of the principal frame sampling what the moments leave undetermined: about
    the unique axis of a symmetric top (both ends of it), anything for a spherical top (and
    a 2D set with equal moments); none when the moments differ. ``variances`` holds the
    descending moments of source and target, ``(2, d)``."""
    d = variances.shape[1]
    close = close_moments(variances, slack)
    mirror = np.diag([-1.0] + [1.0] * (d - 1))
    if not close.any():
        return np.zeros((0, d, d))
    if d == 2:
        frames = np.stack([_rotation_2d(2 * np.pi * k / _TOP_ANGLES) for k in range(_TOP_ANGLES)])
    elif close.all():
        frames = _sphere_rotations(_SPHERE_ROTATIONS)
    else:
        # The unique axis u is the one outside the close pair; turn about it, and flip it by a
        # half turn about one of the other two.
        u = 2 if close[0] else 0
        a, b = [k for k in range(3) if k != u]
        turns = []
        for k in range(_TOP_ANGLES):
            angle = 2 * np.pi * k / _TOP_ANGLES
            r = np.eye(3)
            r[np.ix_([a, b], [a, b])] = _rotation_2d(angle)
            flip = np.eye(3)
            flip[u, u] = flip[b, b] = -1.0
            turns += [r, r @ flip]
        frames = np.stack(turns)
    if reflection:
        frames = np.concatenate([frames, frames @ mirror])
    return frames


def _random_rotations(count: int, d: int, reflection: bool) -> np.ndarray:
    """``count`` orthogonal matrices, uniformly distributed (Haar) over rotations, or over
    all orthogonal matrices with ``reflection``, from a fixed seed: the first k are the same
    for every count >= k."""
    g = np.random.default_rng(_SEED).standard_normal((count, d, d))
    q, r = np.linalg.qr(g)
    q = q * np.sign(np.diagonal(r, axis1=-2, axis2=-1))[:, None, :]
    if not reflection:
        q[np.linalg.det(q) < 0, :, 0] *= -1
    return q


def element_frames(x: np.ndarray, y: np.ndarray, groups) -> tuple[PrincipalAxes, PrincipalAxes]:
    """The principal axes of centred ``(items, n, d)`` sources and targets, each element
    weighing the same (every atom 1/its element's count): a rare element's atoms, placed
    unevenly, give frames where the shape alone has none."""
    wx, wy = np.empty(x.shape[1]), np.empty(y.shape[1])
    for src_idx, tgt_idx in groups:
        wx[src_idx] = wy[tgt_idx] = 1 / len(src_idx)
    return principal_axes(x, weights=wx), principal_axes(y, weights=wy)


def rescaled(frames: PrincipalAxes, b: int, shift: int) -> PrincipalAxes:
    """Item ``b`` of ``frames`` for its points scaled by ``2**shift``."""
    return PrincipalAxes(
        frames.centroid[b : b + 1],
        frames.axes[b : b + 1],
        np.ldexp(frames.variances[b : b + 1], 2 * shift),
    )


def inertia_starts(
    frames_x: PrincipalAxes,
    frames_y: PrincipalAxes,
    bx: int,
    by: int,
    reflection: bool,
    slack: float = 0.0,
) -> np.ndarray:
    """The automatic start rotations of source item ``bx`` onto target item ``by``: each
    frame change Q in the principal bases (sign combinations, degenerate samples) is the
    rotation ``A_y Q A_xᵀ`` of the centred source."""
    ax, ay = frames_x.axes[bx], frames_y.axes[by]
    moments = np.stack([frames_x.variances[bx], frames_y.variances[by]])
    d = ax.shape[-1]
    samples = _degenerate_frames(moments, reflection, slack)
    changes = np.concatenate([_sign_frames(d, reflection), samples])
    return ay @ changes @ ax.T


def _given_starts(starts: ArrayLike, d: int, reflection: bool) -> np.ndarray:
    s = real_array(starts, "starts").astype(np.float64)
    if s.ndim != 3 or s.shape[1:] != (d, d):
        raise ValueError(f"starts must have shape (k, {d}, {d}), got shape {s.shape}")
    if len(s) > MAX_STARTS:
        raise ValueError(f"starts must hold at most {MAX_STARTS} rotations, got {len(s)}")
    if not np.all(np.isfinite(s)):
        raise ValueError("starts contain NaN or infinite entries")
    err = np.abs(np.swapaxes(s, 1, 2) @ s - np.eye(d)).max(axis=(1, 2), initial=0.0)
    if np.any(err > 1e-6):
        i = int(np.argmax(err > 1e-6))
        raise ValueError(f"starts[{i}] is not a rotation (RᵀR differs from I by {err[i]:.3g})")
    improper = np.linalg.det(s) < 0
    if improper.any() and not reflection:
        i = int(np.argmax(improper))
        raise ValueError(f"starts[{i}] is a reflection (det −1); pass reflection=True")
    return s


def extra_starts(starts: object, d: int, reflection: bool) -> np.ndarray:
    if starts is None:
        return np.zeros((0, d, d))
    if isinstance(starts, (bool, np.bool_)):
        raise TypeError("starts must be None, a count or an array of rotations, got a bool")
    try:
        count = operator.index(starts)  # type: ignore[arg-type]
    except TypeError:
        return _given_starts(starts, d, reflection)  # type: ignore[arg-type]
    if not 0 <= count <= MAX_STARTS:
        raise ValueError(f"starts must be from 0 to {MAX_STARTS} when a count, got {count}")
    return _random_rotations(count, d, reflection)
