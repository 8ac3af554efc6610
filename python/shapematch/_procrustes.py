"""Generalized Procrustes analysis (GPA) of many landmark configurations at once.

Built on the batched :func:`shapematch.align`: every iteration is one batched call that
aligns all K shapes onto the current consensus, then one matrix product that averages the
aligned shapes without forming them; there is no loop over shapes. The iteration itself is
:func:`gpa`, which also takes the reference to start from: with ``scale=False`` and a
reference frame it is the iterative average structure of molecular dynamics (superpose every
frame onto the reference, average, superpose onto the average, ...), the same code. The loop
is :func:`iterate`, whatever holds the shapes: :func:`gpa` gives it the shapes in memory,
:func:`shapematch.md.rmsf` a trajectory streamed chunk by chunk.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shapematch._align import Alignment, align, rmsd
from shapematch._shape_space import (
    centre_size,
    check_finite,
    check_sizes,
    distance_kind,
    shape_distance,
    shapes_array,
)
from shapematch._validate import (
    c_aligned,
    check_weights,
    count,
    flag,
    tolerance,
)

__all__ = ["ProcrustesResult", "procrustes"]

#: The largest ``max_iter``: far beyond any iteration that converges (tens of passes), and
#: a bound on the work of one that does not.
MAX_ITER = 1_000_000


class ProcrustesResult(NamedTuple):
    """The result of :func:`procrustes` on K shapes of n landmarks in d dimensions.

    Attributes
    ----------
    consensus : (n, d)
        The mean shape, centred at the origin (the weighted centroid with ``weights``), of unit
        centroid size when ``scale=True``. Its orientation is a convention: it is turned
        about the origin so that it best superposes (rigidly) onto the first shape.
    aligned : (K, n, d)
        Each shape after its fit: ``fits.apply(shapes)`` (computed from the centred shapes,
        which far from the origin saves ε times the offset). With ``scale=True`` these are the
        full Procrustes fits (shape k has centroid size cos ρₖ, as ktch's aligned shapes).
    fits : Alignment
        Batched over the K shapes: the similarity (``scale=True``) or rigid transform moving
        each original shape onto the consensus.
    distances : (K,)
        The Procrustes distance of each shape to the consensus: the full distance sin ρₖ by
        default (``distance=`` asks for the partial or Riemannian one); with ``scale=False``
        the size-and-shape distance ``√(Σᵢ wᵢ ‖alignedₖᵢ − consensusᵢ‖²)``.
    centroid_sizes : (K,)
        ``√(Σᵢ wᵢ ‖xᵢ − x̄‖²)`` of each original shape (x̄ the weighted centroid).
    iterations : int
        Alignment passes made (each one batched call over every shape).

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    >>> result = shapematch.procrustes(np.stack([square, 2 * square + 5]))
    >>> result.consensus.shape, bool(result.distances.max() < 1e-12)
    ((4, 2), True)
    """

    consensus: NDArray[np.floating]
    aligned: NDArray[np.floating]
    fits: Alignment
    distances: NDArray[np.floating]
    centroid_sizes: NDArray[np.floating]
    iterations: int


#: When :func:`iterate` stops: ``"objective"`` when the objective changed by at most ``tol``
#: (ktch's and geomorph's test), ``"reference"`` when the new reference moved by less than
#: ``tol`` (the plain RMSD between consecutive references: MDAnalysis's ``iterative_average``).
CRITERIA = ("objective", "reference")


class GPA(NamedTuple):
    """What :func:`gpa` found: ``consensus`` (n, d) float64, centred (and, with ``orient``,
    turned onto the starting reference); ``fits`` of every shape onto it (in the shapes'
    dtype); the objective of every iteration; how far each new reference moved (with
    ``until="reference"``, else empty); whether the iteration met its criterion."""

    consensus: np.ndarray
    fits: Alignment
    objective: np.ndarray
    moves: np.ndarray
    converged: bool


class Pass(NamedTuple):
    """One pass of :func:`iterate`, every shape aligned onto the reference: ``rmsd`` of each
    fit (K,); ``mean()`` the mean of the aligned shapes (n, d) in float64, asked only when
    the iteration goes on; ``fits`` the fits themselves where the shapes are in memory."""

    rmsd: np.ndarray
    mean: Callable[[], np.ndarray]
    fits: Alignment | None = None


class Iteration(NamedTuple):
    """What :func:`iterate` found: the last ``reference`` (n, d) float64, centred; the
    ``last`` pass, onto it; ``mean`` its next reference (the mean of that pass, centred)
    where it was computed, else None; ``objective``, ``moves`` and ``converged`` as in
    :class:`GPA`."""

    reference: np.ndarray
    last: Pass
    mean: np.ndarray | None
    objective: np.ndarray
    moves: np.ndarray
    converged: bool


def _one_blas_thread(size: int):
    """A context with BLAS on one thread for large batches (where BLAS would start its own
    threads): the threads it leaves spinning after each mean take the cores from the next
    batched alignment (measured in benchmarks/README.md). Uses threadpoolctl where it is
    installed; otherwise changes nothing."""
    if size < 1 << 18:
        return contextlib.nullcontext()
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(1, user_api="blas")


def _normalised(x: np.ndarray, weights: np.ndarray | None, scale: bool) -> np.ndarray:
    """``x`` (n, d) in float64, centred and, with ``scale``, of unit centroid size."""
    centre, size = centre_size(x, weights)
    y = x.astype(np.float64) - centre
    return y / size if scale else y


def iterate(
    step: Callable[[np.ndarray], Pass],
    start: np.ndarray,
    *,
    scale: bool,
    weights: np.ndarray | None,
    tol: float,
    max_iter: int,
    until: str = "objective",
) -> Iteration:
    """The Procrustes iteration, whatever holds the shapes: ``step(m)`` aligns every shape
    onto the reference ``m`` (n, d) and returns the :class:`Pass`.

    The reference starts as ``start`` centred (and, with ``scale``, of unit size); each pass
    records the objective ``Σₖ ‖alignedₖ − M‖² / ‖M‖²`` (weighted norms; infinite for a
    reference of size 0, a single atom), and the mean of the aligned shapes, normalised as
    the start, becomes the next reference. ``until`` picks the stopping rule of
    :data:`CRITERIA`: the objective changed by at most ``tol``, or the new reference moved by
    less than ``tol`` (then the last reference is the one before it: the one the last fits
    are onto). At most ``max_iter`` passes; ``converged`` says whether the rule was met.
    """
    total = float(len(start) if weights is None else weights.sum())
    m = _normalised(start, weights, scale)
    history: list[float] = []
    moves: list[float] = []
    new = None
    converged = False
    for it in range(max_iter):
        last = step(m)
        m_size = float(centre_size(m, weights)[1])
        # Ratios before squaring: no overflow for coordinates near the largest float.
        ratio = last.rmsd.astype(np.float64) / m_size if m_size > 0 else np.inf
        history.append(total * float(np.sum(ratio**2)))
        if until == "objective":
            converged = len(history) >= 2 and abs(history[-2] - history[-1]) <= tol
            if converged or it + 1 == max_iter:
                break
        new = _normalised(last.mean(), weights, scale)
        if until == "reference":
            moves.append(float(rmsd(new, m, weights=weights, superpose=False)))
            converged = moves[-1] < tol
            if converged or it + 1 == max_iter:
                break
        m = new
    if until == "objective":
        new = None
    return Iteration(m, last, new, np.array(history), np.array(moves), converged)


def gpa(
    x: np.ndarray,
    *,
    scale: bool,
    reflection: bool,
    weights: np.ndarray | None,
    tol: float,
    max_iter: int,
    init: np.ndarray | None = None,
    until: str = "objective",
    orient: bool = True,
) -> GPA:
    """Generalized Procrustes iteration (:func:`iterate`) on validated input in memory.

    ``x`` is ``(K, n, d)``, C-ordered float32 or float64 with finite coordinates; ``weights``
    None or ``(n,)`` float64 as :func:`_weights` gives; ``init`` the ``(n, d)`` reference to
    start from (default the first shape), of nonzero size where ``scale`` or
    ``until="objective"``. Each pass is one batched alignment of every shape onto the
    reference M (similarity with ``scale``, else rigid) and one matrix product for their
    mean. With ``scale`` the objective is exactly ktch's and geomorph's sum of squared full
    Procrustes distances. Both objectives are non-increasing: with ``scale`` each mean is a
    power-iteration step on Σ yₖyₖᵀ (yₖ the unit-size fits), without it the mean only grows
    in size while the residuals only shrink.

    With ``orient`` the consensus returned is the last reference turned about the origin by
    the rotation (improper too, with ``reflection``) that best superposes it onto the
    centred start, and the fits are onto it; without, the last reference as it is.
    """
    k, n, d = x.shape
    dtype = x.dtype
    w_fit = None if weights is None else c_aligned(weights, dtype)
    start = x[0] if init is None else init
    shift = 0
    if scale:
        # The core's similarity fit loses its residual when the source is more than about
        # 2⁵⁰⁰ times the target's size (or less than 2⁻⁵⁰⁰): such shapes are fitted scaled
        # by a power of two (exact), and the fits' scales scaled back.
        shift = int(np.round(np.log2(float(centre_size(start, weights)[1]))))
        if abs(shift) > 256:
            x = x * np.asarray(2.0**-shift, dtype=dtype)
        else:
            shift = 0
    # (d·K, n): coordinate b of every shape as one block of rows, so that the mean of the
    # aligned shapes is one matrix product, Σₖ cₖRₖxₖ = [cR as (d, d·K)] @ stacked.
    stacked = None

    def step(m: np.ndarray) -> Pass:
        fit = align(x, m.astype(dtype), weights=w_fit, scale=scale, reflection=reflection)

        def mean() -> np.ndarray:
            nonlocal stacked
            if stacked is None:
                stacked = np.ascontiguousarray(x.transpose(2, 0, 1), dtype=np.float64)
                stacked = stacked.reshape(d * k, n)
            linear = fit.rotation.astype(np.float64) * fit.scale.astype(np.float64)[:, None, None]
            total = (linear.transpose(1, 2, 0).reshape(d, d * k) @ stacked).T / k
            return total + fit.translation.astype(np.float64).mean(axis=0)

        return Pass(fit.rmsd, mean, fit)

    with _one_blas_thread(x.size):
        run = iterate(
            step, start, scale=scale, weights=weights, tol=tol, max_iter=max_iter, until=until
        )
    m, fits = run.reference, run.last.fits
    assert fits is not None  # every pass of step has its fits
    if orient:
        reference = _normalised(start, weights, scale)
        turn = align(m, reference, weights=weights, reflection=reflection).rotation
        m = m @ turn.T
        t = turn.astype(dtype)
        fits = fits._replace(rotation=t @ fits.rotation, translation=fits.translation @ t.T)
    if shift:
        fits = fits._replace(scale=fits.scale * np.asarray(2.0**-shift, dtype=dtype))
    return GPA(m, fits, run.objective, run.moves, run.converged)


def procrustes(
    shapes: ArrayLike,
    *,
    scale: bool = True,
    reflection: bool = False,
    weights: ArrayLike | None = None,
    tol: float = 1e-7,
    max_iter: int = 2000,
    distance: str | None = None,
) -> ProcrustesResult:
    """Generalized Procrustes analysis: superpose K landmark configurations onto their
    consensus (Gower 1975).

    ``scale=True`` is full GPA with unit centroid size, as geomorph's ``gpagen`` and ktch's
    ``GeneralizedProcrustesAnalysis`` do: the consensus M (unit size) minimises
    Σₖ sin² ρₖ, ρₖ the Procrustes angle between shape k and M, and each shape is moved onto
    it by its full Procrustes fit (translation, rotation and the scale cos ρₖ / size).
    ``scale=False`` is GPA without scaling (size-and-shape): rigid fits, M their mean, which
    is the iterative average structure of molecular dynamics.

    Parameters
    ----------
    shapes : array_like, shape (K, n, d), d in {2, 3}
        K ≥ 2 configurations of the same n ≥ 2 corresponding landmarks.
    scale : bool
        Remove size (shape analysis); False keeps it (size-and-shape).
    reflection : bool
        Allow improper fits (mirror images count as the same shape).
    weights : array_like, shape (n,), optional
        Non-negative landmark weights, not all zero: they weight the fits, the centroids,
        the centroid sizes and the distances.
    tol : float
        Stop when the objective Σₖ ‖alignedₖ − M‖² / ‖M‖² (with ``scale=True`` the sum of
        squared full Procrustes distances, ktch's criterion) changes by at most ``tol``
        between iterations: finite and >= 0 (0 waits for no change at all, or
        ``max_iter``; anything past the objective's own size stops after two passes).
    max_iter : int
        At most this many alignment passes, 1 to 10⁶; reaching it warns
        (``RuntimeWarning``).
    distance : {"full", "partial", "riemannian"}, optional
        With ``scale=True``, which Procrustes distance ``distances`` holds: full sin ρ (the
        default), partial 2 sin(ρ/2), or the Riemannian ρ. Not allowed with ``scale=False``,
        whose distances are size-and-shape distances.

    Returns
    -------
    ProcrustesResult
        ``consensus``, ``aligned``, ``fits``, ``distances``, ``centroid_sizes``,
        ``iterations`` (see :class:`ProcrustesResult`); float32 for float32 input, else
        float64. The iteration starts from the first shape, and the consensus is turned
        to best superpose onto it (one rotation of every output: the orientation is a
        convention).

    Raises
    ------
    ValueError
        Not (K, n, 2) or (K, n, 3), fewer than 2 shapes or landmarks, NaN/Inf points or a
        shape of centroid size 0 (naming the first), bad weights, bad options.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    >>> turn = np.array([[0.0, -1.0], [1.0, 0.0]])
    >>> result = shapematch.procrustes(np.stack([square, 3 * square @ turn.T + 5]))
    >>> bool(np.all(result.distances < 1e-15))
    True
    >>> float(np.round(result.centroid_sizes[1] / result.centroid_sizes[0], 12))
    3.0
    """
    scale, reflection = flag(scale, "scale"), flag(reflection, "reflection")
    tol = tolerance(tol, "tol")
    max_iter = count(max_iter, "max_iter")
    if max_iter > MAX_ITER:
        raise ValueError(f"max_iter must be <= {MAX_ITER:,}, got {max_iter:,}")
    kind = distance_kind(distance, scale)
    x = shapes_array(shapes)
    k, n, _ = x.shape
    if k < 2:
        raise ValueError(f"procrustes needs at least 2 shapes, got {k}")
    if n < 2:
        raise ValueError(f"shapes need at least 2 landmarks each, got {n}")
    w = check_weights(weights, n)
    check_finite(x, "shapes")
    centres, sizes = centre_size(x, w)
    check_sizes(x, sizes, "shapes")
    dtype = x.dtype
    # GPA on the centred shapes: far from the origin, each pass's mean of the aligned shapes
    # (c R x + t) would cancel ε times the offset; x − centre is exact there (Sterbenz).
    xc = (x.astype(np.float64) - centres[:, None, :]).astype(dtype)
    run = gpa(xc, scale=scale, reflection=reflection, weights=w, tol=tol, max_iter=max_iter)
    if not run.converged:
        last = run.objective[-2:]
        change = (
            f"; last change of the objective {abs(last[1] - last[0]):.3g}" if len(last) == 2 else ""
        )
        warnings.warn(
            f"procrustes did not converge in {max_iter} iterations (tol {tol:g}{change}); "
            "raise max_iter or tol",
            RuntimeWarning,
            stacklevel=2,
        )
    fits = run.fits
    aligned = fits.apply(xc)
    # The fits of the shapes themselves: y = c R (x − centre) + t.
    moved = np.einsum("kij,kj->ki", fits.rotation.astype(np.float64), centres)
    shift = fits.scale.astype(np.float64)[:, None] * moved
    fits = fits._replace(translation=(fits.translation - shift).astype(dtype))
    total = float(n if w is None else w.sum())
    m_size = float(centre_size(run.consensus, w)[1])
    if kind is None:
        distances = fits.rmsd.astype(np.float64) * math.sqrt(total)
    else:
        distances = shape_distance(fits.rmsd, fits.scale, total, sizes, m_size, kind)
    return ProcrustesResult(
        run.consensus.astype(dtype),
        aligned,
        fits,
        distances.astype(dtype),
        sizes.astype(dtype),
        len(run.objective),
    )
