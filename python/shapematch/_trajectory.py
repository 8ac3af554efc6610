"""Trajectories in memory: superposition onto a reference, RMSF and average structures.

Every function takes frames ``(..., n, d)`` whose atoms correspond by index, and picks its
fit atoms with ``fit_atoms=`` (an index array or a boolean mask over the ``n`` atoms); the
fit is :func:`shapematch.align` on those atoms, and the transform moves every atom.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shapematch import _core
from shapematch._align import Alignment, align, alignments
from shapematch._procrustes import gpa
from shapematch._shape_space import centre_size
from shapematch._validate import (
    atom_indices,
    c_aligned,
    check_weights,
    count,
    flag,
    input_error,
    positive,
    prepare_pairs,
    real_array,
)

__all__ = [
    "AverageStructure",
    "Superposition",
    "average_structure",
    "rmsf",
    "superpose",
]

#: Values a block of moved frames holds while their mean is summed (about 8 MB of float64),
#: so that averaging a trajectory needs no second trajectory-sized buffer.
_BLOCK_VALUES = 1 << 20


class Superposition(NamedTuple):
    """Frames moved onto a reference by :func:`superpose`.

    Attributes
    ----------
    coordinates : (..., n, d)
        Every atom of every frame, moved by its frame's fit.
    fit : Alignment
        The transform of each frame (batch shape ``...``); ``fit.rmsd`` is over the fit
        atoms.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> ref = np.random.default_rng(0).standard_normal((5, 3))
    >>> moved = shapematch.superpose(np.stack([ref + 1.0, ref - 2.0]), ref)
    >>> np.allclose(moved.coordinates, ref)
    True
    """

    coordinates: NDArray[np.floating]
    fit: Alignment


class AverageStructure(NamedTuple):
    """The mean structure of superposed frames, from :func:`average_structure`.

    Attributes
    ----------
    positions : (n, d)
        The mean of every atom over the superposed frames.
    fits : Alignment
        Each frame's transform onto the last reference (batch shape ``(frames,)``).
    iterations : int
        Superpose-and-average passes made: 1 unless ``iterative=True``.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> ref = np.random.default_rng(0).standard_normal((5, 3))
    >>> avg = shapematch.average_structure(np.stack([ref, ref + 1.0, ref + 2.0]))
    >>> np.allclose(avg.positions, ref), avg.iterations
    (True, 1)
    """

    positions: NDArray[np.floating]
    fits: Alignment
    iterations: int


#: :func:`average_structure`'s defaults (MDAnalysis's ``iterative_average``'s ``eps`` and
#: ``niter``), which :func:`rmsf` uses too.
AVERAGE_TOL = 1e-6
AVERAGE_MAX_ITER = 100


def _frames(frames: ArrayLike, name: str = "frames", stack: bool = False) -> np.ndarray:
    f = real_array(frames, name)
    if f.ndim < 2 or f.shape[-1] not in (2, 3) or (stack and f.ndim != 3):
        want = "(frames, n, 2|3)" if stack else "(..., n, 2) or (..., n, 3)"
        raise ValueError(f"{name} must have shape {want}, got shape {f.shape}")
    if f.shape[-2] == 0:
        raise ValueError(f"{name} have no atoms")
    if stack and f.shape[0] == 0:
        raise ValueError(f"{name} hold no frames")
    return c_aligned(f)


def _reference_fit(
    reference: ArrayLike,
    n: int,
    d: int,
    fit_idx: np.ndarray | None,
    ref_atoms: ArrayLike | None = None,
) -> np.ndarray:
    """The reference's fit atoms: ``reference[ref_atoms]`` when given, else the fit atoms of
    an all-atom reference ``(n, d)``, or a reference that holds the fit atoms only."""
    ref = real_array(reference, "reference")
    if ref.ndim != 2 or ref.shape[1] != d:
        raise ValueError(f"reference must have shape (m, {d}), got shape {ref.shape}")
    k = n if fit_idx is None else len(fit_idx)
    if ref_atoms is not None:
        r_idx = atom_indices(ref_atoms, len(ref), "ref_atoms")
        assert r_idx is not None  # ref_atoms is not None
        if len(r_idx) != k:
            raise ValueError(f"ref_atoms selects {len(r_idx)} atoms for {k} fit atoms")
        return ref[r_idx]
    if len(ref) == n:
        return ref if fit_idx is None else ref[fit_idx]
    if len(ref) == k:
        return ref
    raise ValueError(
        f"reference has {len(ref)} atoms: expected all {n} atoms of the frames or their "
        f"{k} fit atoms (or ref_atoms= to say which reference atoms are fitted)"
    )


def _fit_part(f: np.ndarray, idx: np.ndarray | None) -> np.ndarray:
    return f if idx is None else f[..., idx, :]


def apply_into(fit: Alignment, f: np.ndarray, out: np.ndarray, translate: bool = True) -> None:
    """``out[i] = fit[i].apply(f[i])``, ``out`` being ``f`` itself or sharing no memory with
    it; without ``translate``, the linear part only (velocities and forces). The core moves
    the points in one read and one write of the coordinates (in float64, rounded once)."""
    n, d = f.shape[-2:]
    lin = fit.rotation * np.asarray(fit.scale)[..., None, None]
    lin = np.ascontiguousarray(lin.reshape(-1, d, d), dtype=f.dtype)
    shift = np.asarray(fit.translation).reshape(-1, d) if translate else np.zeros((1, d))
    shift = np.ascontiguousarray(shift, dtype=f.dtype)
    src = np.ascontiguousarray(f).reshape(-1, n, d)
    dst = out if out.flags.c_contiguous and out.dtype == f.dtype else np.empty_like(src)
    view = dst.reshape(-1, n, d)
    if np.shares_memory(view, src):
        _core.transform(view, lin, shift)  # `out` is `f`: moved in place
    else:
        _core.transform(view, lin, shift, src)
    if dst is not out:
        out[...] = dst.reshape(out.shape)


def _mean_moved(fit: Alignment, f: np.ndarray) -> np.ndarray:
    """The mean over frames of every moved atom, accumulated in float64 block by block (the
    translations summed once: the mean of ``Rx + t`` is the mean of ``Rx`` plus that of ``t``)."""
    n, d = f.shape[-2:]
    lin = fit.rotation * np.asarray(fit.scale)[..., None, None]
    lin_t = np.swapaxes(lin, -1, -2)
    step = max(1, _BLOCK_VALUES // (n * d))
    total = np.zeros((n, d))
    for s in range(0, len(f), step):
        total += (f[s : s + step] @ lin_t[s : s + step]).sum(axis=0, dtype=np.float64)
    return (total + np.asarray(fit.translation).sum(axis=0, dtype=np.float64)) / len(f)


def _out(out: object, frames: object, f: np.ndarray) -> np.ndarray:
    """``out`` checked: ``frames`` itself (moved in place), or an array of the result's
    shape and dtype sharing no memory with ``frames``."""
    if not isinstance(out, np.ndarray):
        raise TypeError(f"out must be a NumPy array, got {type(out).__name__}")
    if out.dtype != f.dtype:
        raise TypeError(f"out must have dtype {f.dtype}, got {out.dtype}")
    if out.shape != f.shape:
        raise ValueError(f"out must have shape {f.shape}, got {out.shape}")
    if not (out.flags.c_contiguous and out.flags.aligned):
        raise ValueError("out must be C-contiguous and aligned")
    if not out.flags.writeable:
        raise ValueError("out is read-only")
    if out is not frames and np.may_share_memory(out, np.asarray(frames)):
        raise ValueError("out overlaps frames: pass out=frames itself to move them in place")
    return out


def superpose(
    frames: ArrayLike,
    reference: ArrayLike,
    *,
    fit_atoms: ArrayLike | None = None,
    ref_atoms: ArrayLike | None = None,
    weights: ArrayLike | None = None,
    scale: bool = False,
    out: np.ndarray | None = None,
) -> Superposition:
    """Move every frame onto ``reference`` by the fit of its ``fit_atoms``.

    Parameters
    ----------
    frames : array_like, shape (..., n, d), d in {2, 3}
        The frames (one structure ``(n, d)`` or any batch of them).
    reference : array_like, shape (n, d), (k, d) or (m, d)
        All ``n`` atoms of one structure, or only its ``k`` fit atoms; with ``ref_atoms``,
        any structure, ``reference[ref_atoms]`` being the fit atoms' counterparts.
    fit_atoms : array_like of int or bool, optional
        The atoms that decide the fit (indices or a mask over the ``n`` atoms); all by
        default.
    ref_atoms : array_like of int or bool, optional
        The reference's atoms matching ``fit_atoms``, in order.
    weights : array_like, shape (..., k), optional
        One non-negative weight per fit atom (masses, for a mass-weighted fit).
    scale : bool
        Also fit a uniform scale.
    out : ndarray, optional
        Where to write the coordinates: ``frames`` itself (the very same array) moves the
        frames in place; any other array must share no memory with ``frames``.

    Returns
    -------
    Superposition
        ``coordinates`` (the moved frames, float32 for float32 frames) and ``fit`` (each
        frame's :class:`Alignment`, its ``rmsd`` over the fit atoms).

    Examples
    --------
    >>> import numpy as np, shapematch as sm
    >>> ref = np.random.default_rng(0).standard_normal((5, 3))
    >>> frames = np.stack([ref + 1.0, ref - 2.0])
    >>> moved, fit = sm.superpose(frames, ref, fit_atoms=[0, 1, 2, 3])
    >>> bool(np.allclose(moved, ref))
    True
    """
    scale = flag(scale, "scale")
    f = _frames(frames)
    n, d = f.shape[-2:]
    fit_idx = atom_indices(fit_atoms, n, "fit_atoms")
    ref_fit = _reference_fit(reference, n, d, fit_idx, ref_atoms)
    result = np.empty(f.shape, f.dtype) if out is None else _out(out, frames, f)
    fit = None if fit_idx is not None else _fit_and_move(f, ref_fit, weights, scale, result)
    if fit is None:
        fit = align(_fit_part(f, fit_idx), ref_fit, weights=weights, scale=scale)
        if math.prod(f.shape[:-2]):
            apply_into(fit, f, result)
    return Superposition(result, fit)


def _fit_and_move(
    f: np.ndarray, ref: np.ndarray, weights: ArrayLike | None, scale: bool, result: np.ndarray
) -> Alignment | None:
    """Every atom fitted and moved by the core in one call (each group of frames moved
    while in cache), or ``None`` where the batch is not one of frames of ``f``'s dtype."""
    prep = prepare_pairs(f, ref, weights)
    b = f.shape[:-2]
    if prep.batch != b or not math.prod(b) or prep.source.dtype != f.dtype:
        return None
    n, d = f.shape[-2:]
    view = result.reshape(-1, n, d)
    src = None if np.shares_memory(view, prep.source) else prep.source
    try:
        columns = _core.superpose(view, prep.target, prep.weights, scale, src)
    except ValueError as exc:
        raise input_error(exc, prep) from None
    return alignments(columns, b)


def unconverged(moves: np.ndarray, tol: float, max_iter: int) -> RuntimeError:
    """The error of an iterative average that did not converge in ``max_iter`` passes."""
    return RuntimeError(
        f"average_structure: no convergence in {max_iter} iterations (the average last "
        f"moved by {moves[-1]:.3g}, tol {tol:.3g})"
    )


def average_structure(
    frames: ArrayLike,
    *,
    reference: ArrayLike | None = None,
    fit_atoms: ArrayLike | None = None,
    weights: ArrayLike | None = None,
    iterative: bool = False,
    tol: float = AVERAGE_TOL,
    max_iter: int = AVERAGE_MAX_ITER,
) -> AverageStructure:
    """The mean structure of ``frames`` superposed on their ``fit_atoms``.

    With ``iterative=False`` every frame is fitted onto ``reference`` (default: the first
    frame) and the moved frames are averaged. With ``iterative=True`` that average becomes
    the reference and the pass repeats until the average moves by less than ``tol`` (the
    plain RMSD between consecutive averages, over the fit atoms, weighted), at most
    ``max_iter`` passes; ``RuntimeError`` if it has not converged by then. This is
    MDAnalysis's ``align.iterative_average`` (its ``eps`` and ``niter``), computed as
    generalized Procrustes analysis without scaling from ``reference``
    (:func:`shapematch.procrustes`'s own iteration), with two differences: MDAnalysis
    compares the average with its previous one rounded to float32, which can keep the move
    above a ``tol`` near the float32 spacing of the coordinates, while here both are
    float64; and MDAnalysis needs convergence within ``niter - 1`` passes, here within
    ``max_iter``. The positions are the mean of the frames fitted onto the last reference,
    whose fit atoms have the centroid of ``reference``'s, as in MDAnalysis.

    Parameters
    ----------
    frames : array_like, shape (frames, n, d)
    reference : array_like, shape (n, d) or (k, d), optional
        All atoms, or the fit atoms only; the first frame by default.
    fit_atoms : array_like of int or bool, optional
        Indices or mask of the atoms that decide the fits; all by default.
    weights : array_like, shape (k,), optional
        One weight per fit atom (masses for a mass-weighted fit).
    iterative : bool
    tol : float
    max_iter : int

    Returns
    -------
    AverageStructure
        ``positions`` (n, d) of every atom, ``fits`` (each frame's transform) and
        ``iterations``.

    Examples
    --------
    >>> import numpy as np, shapematch as sm
    >>> rng = np.random.default_rng(0)
    >>> shape = rng.standard_normal((6, 3))
    >>> turns = sm.polar(rng.standard_normal((4, 3, 3))).rotation
    >>> frames = shape @ np.swapaxes(turns, -1, -2)
    >>> avg = sm.average_structure(frames, iterative=True)
    >>> float(sm.rmsd(avg.positions, shape)) < 1e-12, avg.iterations
    (True, 1)
    """
    iterative = flag(iterative, "iterative")
    tol, max_iter = positive(tol, "tol"), count(max_iter, "max_iter")
    f = _frames(frames, stack=True)
    n, d = f.shape[-2:]
    fit_idx = atom_indices(fit_atoms, n, "fit_atoms")
    ref = f[0] if reference is None else reference
    ref_fit = _reference_fit(ref, n, d, fit_idx)
    return _average(f, ref_fit, fit_idx, weights, iterative, tol, max_iter)


def _average(
    f: np.ndarray,
    ref_fit: np.ndarray,
    fit_idx: np.ndarray | None,
    weights: ArrayLike | None,
    iterative: bool,
    tol: float,
    max_iter: int,
) -> AverageStructure:
    """:func:`average_structure` of validated frames ``f`` onto their reference's fit atoms."""
    mobile = c_aligned(_fit_part(f, fit_idx))
    if iterative:
        w = check_weights(weights, len(ref_fit), "fit atom")
        run = gpa(
            mobile,
            scale=False,
            reflection=False,
            weights=w,
            tol=tol,
            max_iter=max_iter,
            init=ref_fit,
            until="reference",
            orient=False,
        )
        if not run.converged:
            raise unconverged(run.moves, tol, max_iter)
        # gpa's references are centred: back into the frame of the reference.
        centre = centre_size(ref_fit, w)[0].astype(run.fits.translation.dtype)
        fit = run.fits._replace(translation=run.fits.translation + centre)
        iterations = len(run.objective)
    else:
        fit = align(mobile, ref_fit, weights=weights)
        iterations = 1
    positions = _mean_moved(fit, f).astype(fit.rotation.dtype)
    return AverageStructure(positions, fit, iterations)


def rmsf(
    frames: ArrayLike,
    *,
    atoms: ArrayLike | None = None,
    weights: ArrayLike | None = None,
    superpose: bool = True,
    reference: ArrayLike | None = None,
) -> NDArray[np.floating]:
    """Root-mean-square fluctuation of each atom about its mean position over the frames,
    ``√(mean_t ‖x_t − x̄‖²)``.

    With ``superpose=False`` the frames are taken as given. With ``superpose=True`` (the
    default) they are first superposed on ``atoms``: onto ``reference`` when given, else
    onto their iterative average structure (:func:`average_structure` with
    ``iterative=True``).

    Parameters
    ----------
    frames : array_like, shape (frames, n, d)
    atoms : array_like of int or bool, optional
        The atoms fitted and reported (indices or a mask); all by default.
    weights : array_like, shape (k,), optional
        One weight per atom of ``atoms``, for the superposition (the fluctuation of each
        atom is its own).
    superpose : bool
    reference : array_like, shape (n, d) or (k, d), optional
        All atoms or the ``atoms`` only.

    Returns
    -------
    ndarray, shape (k,)
        One value per atom of ``atoms``, float32 for float32 frames; accumulated in float64.

    Examples
    --------
    >>> import numpy as np, shapematch as sm
    >>> frames = np.zeros((2, 4, 3)); frames[1, 0] = 2.0
    >>> sm.rmsf(frames, superpose=False)
    array([1.73205081, 0.        , 0.        , 0.        ])
    """
    superpose = flag(superpose, "superpose")
    f = _frames(frames, stack=True)
    n, d = f.shape[-2:]
    idx = atom_indices(atoms, n, "atoms")
    sel = _fit_part(f, idx)
    if superpose:
        if reference is None:
            # The frames are validated: the average's own steps, not its public checks.
            avg = _average(sel, sel[0], None, weights, True, AVERAGE_TOL, AVERAGE_MAX_ITER)
            ref = avg.positions
        else:
            ref = _reference_fit(reference, n, d, idx)
        fit = align(sel, ref, weights=weights)
        moved = np.empty_like(sel)
        apply_into(fit, sel, moved)
        sel = moved
    elif weights is not None:
        raise ValueError("weights weigh the superposition: they need superpose=True")
    # Two passes in float64: the mean, then the squared deviations from it, scaled by the
    # power of two nearest the largest (exact) so that their squares neither underflow
    # nor overflow at either end of the range.
    mean = sel.mean(axis=0, dtype=np.float64)
    dev = sel - mean
    top = float(np.max(np.abs(dev), initial=0.0))
    unit = np.ldexp(1.0, int(np.frexp(top)[1])) if 0 < top < np.inf else 1.0
    dev /= unit
    return (np.sqrt(np.einsum("fij,fij->i", dev, dev) / len(sel)) * unit).astype(f.dtype)
