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
from shapematch._validate import (
    c_aligned,
    check_weights,
    choice,
    count,
    flag,
    nonfinite_point,
    real_array,
    tolerance,
)

__all__ = ["ProcrustesResult", "procrustes", "procrustes_distance", "procrustes_tangent"]

#: The shape distances: full (sin ρ), partial (2 sin(ρ/2)) and Riemannian (ρ), for the
#: Procrustes angle ρ between two shapes (Dryden & Mardia 2016, §3.3).
DISTANCES = ("full", "partial", "riemannian")

#: The largest ``max_iter``: far beyond any iteration that converges (tens of passes), and
#: a bound on the work of one that does not.
MAX_ITER = 1_000_000

#: Squared sizes below this (or non-finite) are recomputed from a power-of-two rescaled copy.
_TINY = 2.0**-900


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


def centre_size(x: np.ndarray, w: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Weighted centroids ``(..., d)`` and centroid sizes ``(...)`` of ``(..., n, d)`` point
    sets, in float64; sizes that over- or underflow are recomputed from a copy scaled by a
    power of two (exact), so every finite input has a finite size."""
    x = x.astype(np.float64, copy=False)

    def mean(x: np.ndarray) -> np.ndarray:
        if w is None:
            return x.mean(axis=-2)
        return np.einsum("...n,...nd->...d", w, x) / w.sum(axis=-1)[..., None]

    # Far from the origin the mean is off by up to an ulp of the offset, δ, and the size by
    # about (δ / spread)²: the centred points' own mean, taken off them, leaves δ at an ulp
    # of the spread (the centroid itself cannot be nearer than an ulp of the offset).
    c = mean(x)
    y = x - c[..., None, :]
    shift = mean(y)
    y = y - shift[..., None, :]
    c = c + shift

    def sums(y: np.ndarray) -> np.ndarray:
        sq = np.einsum("...nd,...nd->...n", y, y)
        return sq.sum(axis=-1) if w is None else np.einsum("...n,...n->...", w, sq)

    s2 = sums(y)
    odd = ~np.isfinite(s2) | (s2 < _TINY)
    if np.any(odd):
        big = np.abs(y).max(axis=(-2, -1))
        ok = np.isfinite(big) & (big > 0)
        e = np.where(ok, np.exp2(-np.floor(np.log2(np.where(ok, big, 1.0)))), 1.0)
        rescaled = np.sqrt(sums(y * e[..., None, None])) / e
        return c, np.where(odd, rescaled, np.sqrt(s2))
    return c, np.sqrt(s2)


def _check_finite(x: np.ndarray, name: str) -> None:
    """A NaN or infinite point is an error naming the first, before any arithmetic (which
    would warn on it)."""
    bad = nonfinite_point(x)
    if bad is not None:
        raise ValueError(f"{name}[{', '.join(map(str, bad))}]: point is NaN or infinite")


def _check_sizes(x: np.ndarray, sizes: np.ndarray, name: str) -> None:
    """Configurations (of finite points) of size 0 or whose size overflows are errors
    naming the first."""
    if not np.all(np.isfinite(sizes)):
        where = ", ".join(map(str, np.argwhere(~np.isfinite(sizes))[0]))
        raise ValueError(f"{name}[{where}]: centroid size overflows (weights too large)")
    zero = np.argwhere(sizes == 0)
    if len(zero):
        where = ", ".join(map(str, zero[0]))
        at = f"{name}[{where}]" if where else name
        raise ValueError(
            f"{at} has centroid size 0: its landmarks (those of positive weight) coincide"
        )


def _shapes(shapes: ArrayLike, name: str = "shapes") -> np.ndarray:
    x = real_array(shapes, name)
    if x.ndim != 3 or x.shape[-1] not in (2, 3):
        raise ValueError(f"{name} must have shape (K, n, 2) or (K, n, 3), got shape {x.shape}")
    return c_aligned(x)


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


def _distance_kind(distance: str | None, scale: bool) -> str | None:
    if distance is None:
        return "full" if scale else None
    kind = choice(distance, "distance", DISTANCES)
    if not scale:
        raise ValueError(
            f"distance={kind!r} is a shape distance and needs scale=True; scale=False gives "
            "size-and-shape distances (leave distance unset)"
        )
    return kind


def _shape_distance(
    rmsd: np.ndarray, fit_scale: np.ndarray, total, source_size, target_size, kind: str
) -> np.ndarray:
    """The distance between two shapes from the similarity fit of one onto the other:
    sin ρ = residual / target size (from the residuals themselves, so exact fits give 0),
    cos ρ = c · source size / target size (Umeyama's scale c)."""
    sin = rmsd.astype(np.float64) * np.sqrt(total) / target_size
    if kind == "full":
        return sin
    rho = np.arctan2(sin, fit_scale.astype(np.float64) * source_size / target_size)
    return rho if kind == "riemannian" else 2 * np.sin(rho / 2)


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
    kind = _distance_kind(distance, scale)
    x = _shapes(shapes)
    k, n, _ = x.shape
    if k < 2:
        raise ValueError(f"procrustes needs at least 2 shapes, got {k}")
    if n < 2:
        raise ValueError(f"shapes need at least 2 landmarks each, got {n}")
    w = check_weights(weights, n)
    _check_finite(x, "shapes")
    centres, sizes = centre_size(x, w)
    _check_sizes(x, sizes, "shapes")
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
        distances = _shape_distance(fits.rmsd, fits.scale, total, sizes, m_size, kind)
    return ProcrustesResult(
        run.consensus.astype(dtype),
        aligned,
        fits,
        distances.astype(dtype),
        sizes.astype(dtype),
        len(run.objective),
    )


def procrustes_distance(
    a: ArrayLike,
    b: ArrayLike,
    *,
    distance: str = "full",
    reflection: bool = False,
    weights: ArrayLike | None = None,
) -> NDArray[np.floating]:
    """The Procrustes distance between the shapes of two configurations, batched.

    With ρ the Procrustes angle between ``a`` and ``b`` (cos ρ = Σσᵢ / (‖a‖ ‖b‖), σ the
    singular values of the centred cross-covariance, the last one negated when the best
    orthogonal fit is improper and ``reflection`` is False): ``"full"`` is sin ρ, the residual
    of the best similarity fit of one onto the other at unit size (the distance
    :func:`procrustes` reports), ``"partial"`` 2 sin(ρ/2), the residual of the best rotation
    at unit size, and ``"riemannian"`` ρ itself. Each lies in [0, 1], [0, √2], [0, π/2];
    all are symmetric and invariant to translating, rotating and scaling either shape.

    Parameters
    ----------
    a, b : array_like, shape (..., n, d), d in {2, 3}
        Corresponding landmarks; leading dimensions broadcast as in :func:`align`.
    distance : {"full", "partial", "riemannian"}
    reflection : bool
        Mirror images are the same shape.
    weights : array_like, shape (..., n), optional
        Non-negative landmark weights (as in :func:`align`).

    Returns
    -------
    ndarray, shape (...)
        float32 when both are float32, else float64.

    Raises
    ------
    ValueError
        What :func:`align` raises, and a configuration of centroid size 0 (naming it).

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    >>> turned = 2 * square @ np.array([[0.0, 1.0], [-1.0, 0.0]]) + 1
    >>> bool(shapematch.procrustes_distance(square, turned) < 1e-15)
    True
    >>> mirrored = square * [-1.0, 1.0]
    >>> bool(shapematch.procrustes_distance(square, mirrored, reflection=True) < 1e-15)
    True
    """
    kind = choice(distance, "distance", DISTANCES)
    reflection = flag(reflection, "reflection")
    src, tgt = c_aligned(real_array(a, "a")), c_aligned(real_array(b, "b"))
    for name, arr in (("a", src), ("b", tgt)):
        if arr.ndim >= 2:  # else align names the shape
            _check_finite(arr, name)
    fit = align(a, b, weights=weights, scale=True, reflection=reflection)
    w = None if weights is None else c_aligned(real_array(weights, "weights"), np.float64)
    sizes = []
    for name, arr in (("a", src), ("b", tgt)):
        size = centre_size(arr, w)[1]
        _check_sizes(arr, size, name)
        sizes.append(size)
    total = tgt.shape[-2] if w is None else w.sum(axis=-1)
    out = _shape_distance(fit.rmsd, fit.scale, total, sizes[0], sizes[1], kind)
    return np.asarray(out, dtype=fit.rmsd.dtype)


def procrustes_tangent(
    result: ProcrustesResult, *, weights: ArrayLike | None = None
) -> NDArray[np.floating]:
    """Procrustes tangent coordinates of a :func:`procrustes` result, for a PCA of shape
    variation: the orthogonal projection of each shape onto the tangent plane of shape space
    at the consensus (Dryden & Mardia 2016, §4.4; Rohlf 1999).

    With μ the consensus at unit size and zₖ aligned shape k at unit size (its partial
    Procrustes fit), ``vₖ = zₖ − ⟨zₖ, μ⟩ μ``: centred, orthogonal to μ, of length sin ρₖ
    (the full Procrustes distance). ``v.reshape(K, -1)`` is the data matrix of a PCA; adding
    μ gives geomorph's projected coordinates. A ``scale=False`` result gives the tangent
    coordinates of the shapes of its fits (size removed); for a size-and-shape PCA use
    ``result.aligned - result.consensus``.

    Parameters
    ----------
    result : ProcrustesResult
        Its ``aligned`` (K, n, d) and ``consensus`` (n, d) are used.
    weights : array_like, shape (n,), optional
        The landmark weights given to :func:`procrustes` (the inner product ⟨·,·⟩ weighs
        landmarks by them).

    Returns
    -------
    ndarray, shape (K, n, d)
        In the dtype of ``result.aligned``.
    """
    aligned = _shapes(result.aligned, "result.aligned")
    _, n, d = aligned.shape
    consensus = c_aligned(real_array(result.consensus, "result.consensus"))
    if consensus.shape != (n, d):
        raise ValueError(
            f"result.consensus must have shape ({n}, {d}) like each aligned shape, got "
            f"{consensus.shape}"
        )
    w = check_weights(weights, n)
    _check_finite(aligned, "result.aligned")
    _check_finite(consensus, "result.consensus")
    c_z, s_z = centre_size(aligned, w)
    _check_sizes(aligned, s_z, "result.aligned")
    c_m, s_m = centre_size(consensus, w)
    _check_sizes(consensus, s_m, "result.consensus")
    z = (aligned - c_z[:, None, :]) / s_z[:, None, None]
    mu = (consensus - c_m) / s_m
    zw = z if w is None else z * w[:, None]
    along = np.einsum("knd,nd->k", zw, mu)
    return (z - along[:, None, None] * mu).astype(aligned.dtype)
