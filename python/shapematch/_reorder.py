"""Atom reordering: the matching and the alignment of two point sets listed in different
orders (two conformers of a molecule written by different programs).

``reorder(source, target)`` finds a permutation ``p`` and the rigid transform that moves
``source`` onto ``target[p]``: by fitting every permutation within elements where they are
few, else trying several starting rotations: from each start it alternates an optimal
assignment (``scipy.optimize.linear_sum_assignment``, per element) with a Kabsch fit of the
assigned pairs until the assignment repeats, and keeps the assignment of lowest RMSD.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shapematch._align import Alignment, align
from shapematch._linalg import polar, svd
from shapematch._reorder_starts import (
    close_moments,
    covering,
    element_frames,
    extra_starts,
    inertia_starts,
    rescaled,
)
from shapematch._validate import empty_results, flag, prepare_pairs, real_array

__all__ = ["Reordering", "reorder"]

#: Assignment and Kabsch rounds per start, at most.
MAX_ITERATIONS = 50
#: A start whose atoms are farther from their nearest partners than this many times the
#: best RMSD found so far is given up, between rounds; so is one this many times as far on
#: its outermost atoms as given, before it is refined.
PRUNE = 4.0
PRUNE_START = 20.0
#: Unless the starts times the outermost atoms number more than this, no start that may lie
#: within the sampling's reach of the best rotation is given up before it is refined.
REFINE_ALL = 2**11
#: The share of each element's atoms, the outermost (at least :data:`OUTER_MIN`), on which
#: every start is first refined.
OUTER = 0.1
OUTER_MIN = 8
#: Nearest-partner Kabsch rounds on the outermost atoms, at most, before any assignment.
REFINE_ROUNDS = 10
#: Where the matchings within elements number at most this many (8!: methane's 24, SF6's
#: 720), every one is fitted and the best kept, the exact optimum, instead of the search.
EXHAUSTIVE = math.factorial(8)
#: Points fitted in one batched :func:`~shapematch.align` call of that enumeration.
_ENUMERATE_POINTS = 2**20


class Reordering(NamedTuple):
    """The matching found by :func:`reorder`: ``target[..., permutation[..., i], :]`` is
    matched to ``source[..., i, :]``.

    Attributes
    ----------
    permutation : (..., n) int64
        Indices into the target's atoms, one per source atom, so that ``source`` aligns
        onto ``target[permutation]``.
    alignment : Alignment
        :func:`~shapematch.align` of ``source`` onto ``target[permutation]``.

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> points = np.random.default_rng(0).standard_normal((6, 3))
    >>> order = np.array([3, 0, 5, 1, 4, 2])
    >>> found = shapematch.reorder(points[order], points)
    >>> found.permutation
    array([3, 0, 5, 1, 4, 2])
    """

    permutation: NDArray[np.int64]
    alignment: Alignment


def _centred(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each ``(items, n, d)`` set centred, in float64, and scaled by a power of two to a
    largest coordinate in [1/2, 1), with the exponents that undo it: squared distances
    neither overflow (coordinates near 1e160) nor underflow (near 1e-170), and a set far
    from the origin (1e6 times its size) is centred on its first point before its mean,
    differences that lose nothing where the points lie within a factor two of each other."""
    p = points.astype(np.float64)
    _, e = np.frexp(np.abs(p).max(axis=(1, 2)))
    p = np.ldexp(p, -e[:, None, None])  # |p| < 1: the differences below cannot overflow
    p = p - p[:, :1]
    p = p - p.mean(axis=1, keepdims=True)
    _, f = np.frexp(np.abs(p).max(axis=(1, 2)))
    return np.ldexp(p, -f[:, None, None]), (e + f).astype(np.int64)


def _element_keys(elements: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Source and target elements as arrays of one kind (strings or integers), checked to be
    the same multiset."""
    try:
        src_el, tgt_el = elements
    except (TypeError, ValueError):
        raise TypeError(
            "elements must be a pair (source elements, target elements), one per atom each"
        ) from None
    keys = []
    for name, e in (("source", src_el), ("target", tgt_el)):
        a = np.asarray(e)
        if a.dtype.kind == "O" and a.size and all(isinstance(x, str) for x in a.flat):
            a = a.astype(str)
        if a.dtype.kind == "S":
            a = np.char.decode(a, "ascii")
        if a.dtype.kind not in "Uiu":
            raise TypeError(f"{name} elements must be strings or integers, got dtype {a.dtype}")
        if a.shape != (n,):
            raise ValueError(f"{name} elements must have shape ({n},), got shape {a.shape}")
        keys.append(a.astype(np.int64) if a.dtype.kind in "iu" else a.astype(str))
    if (keys[0].dtype.kind == "U") != (keys[1].dtype.kind == "U"):
        raise TypeError("source and target elements must both be strings or both integers")
    values_s, counts_s = np.unique(keys[0], return_counts=True)
    values_t, counts_t = np.unique(keys[1], return_counts=True)
    count_s = dict(zip(values_s.tolist(), counts_s.tolist()))
    count_t = dict(zip(values_t.tolist(), counts_t.tolist()))
    for el in sorted(set(count_s) | set(count_t)):
        if count_s.get(el, 0) != count_t.get(el, 0):
            raise ValueError(
                f"elements differ: {el!r} is the element of {count_s.get(el, 0)} source atoms "
                f"and {count_t.get(el, 0)} target atoms"
            )
    return keys[0], keys[1]


def _groups(elements: Any, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(source indices, target indices) of each element, in sorted element order."""
    if elements is None:
        everything = np.arange(n)
        return [(everything, everything)]
    src_el, tgt_el = _element_keys(elements, n)
    return [
        (np.flatnonzero(src_el == el), np.flatnonzero(tgt_el == el)) for el in np.unique(src_el)
    ]


def _check_finite(a: np.ndarray, name: str) -> None:
    bad = ~np.isfinite(a).all(axis=-1)
    if bad.any():
        where = ", ".join(str(int(i)) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name}[{where}]: point is NaN or infinite")


def _nearest(source: np.ndarray, rotations: np.ndarray, trees, groups) -> tuple:
    """Each atom's nearest partner of its element in the target, for every start rotation
    at once (one k-d tree query per element, ``(k·n_el)`` points): the summed squared
    distances ``(k,)``, which no assignment undercuts, and the partners ``(k, n)``, already
    the optimal assignment of an element where no two atoms share one. Against a distance
    matrix per start (the search's whole cost on a spherical top), a tenth of the time."""
    k, n, d = len(rotations), len(source), source.shape[1]
    sums = np.zeros(k)
    partners = np.empty((k, n), dtype=np.int64)
    turned = np.swapaxes(rotations, 1, 2)
    for tree, (src_idx, tgt_idx) in zip(trees, groups):
        dist, idx = tree.query((source[src_idx] @ turned).reshape(-1, d))
        sums += np.square(dist).reshape(k, len(src_idx)).sum(axis=1)
        partners[:, src_idx] = tgt_idx[idx.reshape(k, len(src_idx))]
    return sums, partners


def _outermost(source: np.ndarray, groups) -> list[tuple[np.ndarray, np.ndarray]]:
    """The groups cut to their :data:`OUTER` share of source atoms farthest from the centre
    (at least :data:`OUTER_MIN`, or all; the first listed on a tie), against the same
    targets."""
    radius = np.square(source).sum(axis=1)
    cut = []
    for src_idx, tgt_idx in groups:
        keep = max(math.ceil(OUTER * len(src_idx)), min(OUTER_MIN, len(src_idx)))
        cut.append((src_idx[np.argsort(-radius[src_idx], kind="stable")[:keep]], tgt_idx))
    return cut


def _kabsch_about_origin(points: np.ndarray, matched: np.ndarray, reflection: bool) -> np.ndarray:
    """The rotations ``(k, d, d)`` best turning ``points`` ``(m, d)`` about the origin onto
    each ``matched[j]`` ``(m, d)``: pairs of nearest partners, not a permutation, so their
    centroids differ and a fit with translation would turn about the wrong point."""
    h = np.swapaxes(matched, 1, 2) @ points
    if not reflection:
        return polar(h).rotation
    u, _, vt = svd(h)
    return u @ vt


def _refine(
    source: np.ndarray, rotations: np.ndarray, target: np.ndarray, trees, outer, reflection
):
    """Every start turned, all at once, by nearest-partner Kabsch rounds (ICP) on its
    outermost atoms until their partners repeat: a start a few degrees off a good matching
    lands on it before anything is solved, so its bound says how good it is."""
    rotations = rotations.copy()
    idx = np.concatenate([src_idx for src_idx, _ in outer])
    points = source[idx]
    active = np.arange(len(rotations))
    last = None
    for _ in range(REFINE_ROUNDS):
        _, partners = _nearest(source, rotations[active], trees, outer)
        partners = partners[:, idx]
        if last is not None:
            moved = (partners != last).any(axis=1)
            active, partners = active[moved], partners[moved]
            if not len(active):
                break
        rotations[active] = _kabsch_about_origin(points, target[partners], reflection)
        last = partners
    return rotations


def _assign(
    moved: np.ndarray, target: np.ndarray, partners: np.ndarray, groups, scipy
) -> tuple[np.ndarray, float]:
    """The optimal matching within each element group (``perm[i]``: source atom i's target
    atom) and its summed squared distance. An element whose atoms all have distinct nearest
    partners reaches the lower bound, so those partners are optimal and no solver runs (the
    common case once a start has converged); the others are solved on their squared
    distances (scipy's ``cdist``: differences squared, no cancellation)."""
    lsa, cdist, _ = scipy
    perm = partners.copy()
    shared = np.bincount(partners, minlength=len(partners)) > 1
    for src_idx, tgt_idx in groups:
        if shared[tgt_idx].any():
            rows, cols = lsa(cdist(moved[src_idx], target[tgt_idx], "sqeuclidean"))
            perm[src_idx[rows]] = tgt_idx[cols]
    return perm, float(np.square(moved - target[perm]).sum())


def _matchings(groups) -> int:
    """How many permutations keep every atom within its element."""
    return math.prod(math.factorial(len(src_idx)) for src_idx, _ in groups)


def _permutations(m: int) -> np.ndarray:
    """All ``m!`` permutations of ``range(m)``, ``(m!, m)``: every permutation of
    ``range(m − 1)`` with ``m − 1`` put in each place (a tenth of the time of
    ``itertools.permutations`` at 8!)."""
    table = np.zeros((1, 0), dtype=np.int64)
    for k in range(m):
        grown = np.empty((len(table), k + 1, k + 1), dtype=np.int64)
        for j in range(k + 1):
            grown[:, j, :j], grown[:, j, j], grown[:, j, j + 1 :] = table[:, :j], k, table[:, j:]
        table = grown.reshape(-1, k + 1)
    return table


def _choices(groups) -> list[np.ndarray]:
    """Each element's permutations of its target atoms, ``(m!, m)``."""
    return [tgt_idx[_permutations(len(tgt_idx))] for _, tgt_idx in groups]


def _enumerate(source: np.ndarray, target: np.ndarray, groups, choices, reflection: bool):
    """The permutation of least RMSD among all within-element ones (:func:`_choices`, at
    most :data:`EXHAUSTIVE`), each fitted by a batched :func:`~shapematch.align`; the first
    listed on a tie."""
    n = len(source)
    sizes = [len(c) for c in choices]
    total = math.prod(sizes)
    chunk = max(1, _ENUMERATE_POINTS // n)
    best, best_perm = np.inf, None
    for lo in range(0, total, chunk):
        digits = np.unravel_index(np.arange(lo, min(lo + chunk, total)), sizes)
        perms = np.empty((len(digits[0]), n), dtype=np.int64)
        for (src_idx, _), c, digit in zip(groups, choices, digits):
            perms[:, src_idx] = c[digit]
        rmsd = align(source, target[perms], reflection=reflection).rmsd
        i = int(np.argmin(rmsd))
        if rmsd[i] < best:
            best, best_perm = rmsd[i], perms[i]
    return best_perm  # type: ignore[return-value]


def _search(
    source: np.ndarray,
    target: np.ndarray,
    rotations: np.ndarray,
    cover: float,
    groups,
    reflection: bool,
    scipy,
) -> tuple[np.ndarray, float]:
    """The best permutation for one centred float64 pair from each start rotation: assignment
    and Kabsch in turn until the assignment repeats; the lowest RMSD any assignment met
    wins, the first met on a tie; with its RMSD (an upper bound, within rounding).

    Coarse to fine: every start is first refined by nearest-partner Kabsch on its outermost
    atoms (:func:`_refine`, all starts at once), then bounded by its atoms' nearest partners
    (one k-d tree query per element for all starts), which no assignment at that rotation
    undercuts. The starts are followed one at a time from the lowest bound; one whose bound
    is not below the best RMSD found so far is dropped, and so are the rest, higher still.
    Within a start's descent, an assignment another start already reached means the same
    future, and a bound above :data:`PRUNE` times the best RMSD ends it."""
    n = len(source)
    cKDTree = scipy[2]
    trees = [cKDTree(target[tgt_idx]) for _, tgt_idx in groups]
    outer = _outermost(source, groups)
    seen: set[bytes] = set()
    # The lowest RMSD any assignment met reaches (at the rotation it was solved at, or its
    # own fit, lower still) and that assignment: a descent cut short may have met the best
    # one before it was cut (an exact copy's, met at once, ties at rounding level with what
    # follows).
    best, best_perm = np.inf, None

    def met(rmsd: float, perm: np.ndarray) -> None:
        nonlocal best, best_perm
        if rmsd < best:
            best, best_perm = rmsd, perm

    def descend(rotation: np.ndarray, near: np.ndarray) -> None:
        last = None
        for _ in range(MAX_ITERATIONS):
            perm, total = _assign(source @ rotation.T, target, near, groups, scipy)
            met(math.sqrt(total / n), perm)
            if last is not None and np.array_equal(perm, last):
                return  # converged: the last fit is of this very assignment
            key = perm.tobytes()
            if key in seen:
                return  # another start's path from here on
            seen.add(key)
            last = perm
            fit = align(source, target[perm], reflection=reflection)
            rotation = fit.rotation
            met(float(fit.rmsd), perm)
            (bound,), (near,) = _nearest(source, rotation[None], trees, groups)
            if math.sqrt(bound / n) > PRUNE * best:
                return

    def follow(order: np.ndarray, partial: np.ndarray) -> None:
        """Follow the starts ``order`` (rotations refined), lowest partial bound first."""
        ranked = np.lexsort((order, partial))
        for i, low in zip(order[ranked], partial[ranked]):
            if math.sqrt(low / n) >= best:
                return  # the outermost atoms alone already reach the best: so do the rest
            (bound,), (near,) = _nearest(source, rotations[i][None], trees, groups)
            if math.sqrt(bound / n) < best:
                descend(rotations[i], near)

    # The start lowest on the outermost atoms goes first and sets the bar for the rest;
    # those far from it as given (:data:`PRUNE_START` times its RMSD) are not refined.
    rough, _ = _nearest(source, rotations, trees, outer)
    first = np.array([np.argmin(rough)])
    rotations[first] = _refine(source, rotations[first], target, trees, outer, reflection)
    follow(first, np.zeros(1))
    others = np.delete(np.arange(len(rotations)), first)
    # A start within ``cover`` of the best rotation moves each outermost atom at most
    # 2 sin(cover/2) times its radius from where that rotation puts it, whose own distances
    # reach at most the best RMSD: at the noise level of a small near-symmetric set, 20
    # times it drops the starts nearest a matching the sampling only comes within tens of
    # degrees of (SO4). Where that is cheap, none of those is dropped.
    limit = PRUNE_START * best
    idx = np.concatenate([src_idx for src_idx, _ in outer])
    if len(others) * len(idx) <= REFINE_ALL:
        limit = max(
            limit, 2 * math.sin(cover / 2) * math.sqrt(np.square(source[idx]).sum() / n) + best
        )
    others = others[np.sqrt(rough[others] / n) <= limit]
    rotations[others] = _refine(source, rotations[others], target, trees, outer, reflection)
    follow(others, _nearest(source, rotations[others], trees, outer)[0])
    return best_perm, best  # type: ignore[return-value]


def _moment_slack(rmsd: float, groups, variances: np.ndarray) -> float:
    """How far a displacement of RMS ``rmsd`` can move any principal moment (Weyl: by the
    norm of the covariance's change) of sets whose largest is ``variances.max()``: with
    each atom weighing 1/its element's count, the weighted RMS displacement is at most
    ``rmsd · √(n / (fewest · elements))``, and the covariance changes by at most
    ``2 √λ₁ ε + ε²`` for a weighted RMS displacement ε."""
    n = sum(len(src_idx) for src_idx, _ in groups)
    fewest = min(len(src_idx) for src_idx, _ in groups)
    eps = rmsd * math.sqrt(n / (fewest * len(groups)))
    return 2 * math.sqrt(float(variances.max())) * eps + eps * eps


def reorder(
    source: ArrayLike,
    target: ArrayLike,
    *,
    elements: tuple[ArrayLike, ArrayLike] | None = None,
    reflection: bool = False,
    starts: int | ArrayLike | None = None,
) -> Reordering:
    """Match the atoms of ``source`` to those of ``target`` (listed in another order) and
    align them.

    Where the matchings within elements number at most :data:`EXHAUSTIVE` (8!: every
    element's atoms few, as in methane, SF6, sulfate), every one is fitted (batched
    :func:`~shapematch.align`) and the lowest RMSD kept, the first listed on a tie: the exact
    optimum, ``starts`` unused. Otherwise it searches, trying starting rotations of the
    centred source: the inertia (principal-axes) frames of
    both, each element weighing the same, put on each other with every proper sign
    combination of the axes (the improper ones too with ``reflection=True``); where two
    principal moments of either set are within a relative 1e-3 of each other, or closer
    than ten times their change from source to target (noise splits equal moments), so that
    the frames are not unique, also rotations sampling the freedom left (every 15° about the
    unique axis of a symmetric top, both ends of it; 200 nearly uniform rotations for a
    spherical top; every 15° in 2D). Where the displacement of the matching found could
    have moved two moments past each other (Weyl's bound; noise on both sets splits equal
    moments without changing them much), it searches again with that class's samples and
    keeps the better. From each start it alternates an optimal assignment on
    squared distances within each element (``scipy.optimize.linear_sum_assignment``,
    skipped when every atom's nearest partner is already a one-to-one matching) with a
    Kabsch fit of the assigned pairs, until the assignment repeats (at most
    :data:`MAX_ITERATIONS` rounds). The assignment of lowest RMSD met wins, the first met on
    a tie, so the result is deterministic. Every start is first refined by nearest-partner
    Kabsch rounds on its outermost tenth of atoms (``scipy.spatial.cKDTree``, all starts at
    once); the one lowest there goes first, and the others are followed from the lowest
    bound, each dropped when its atoms lie, on root-mean-square, no nearer their nearest
    partners than the best RMSD found so far (or 20 times farther on its outermost atoms
    before refining, unless the set is small and the sampling may have put it near the best
    rotation; 4 times after a fit): a heuristic, like
    the search itself, which finds the best of these local optima, not necessarily the
    global one.

    Both run on the two sets centred and scaled by one power of two (the search in float64),
    so any coordinates :func:`~shapematch.align` takes are fine (a size of 1e-300 or 1e300,
    1e6 times the size from the origin), and scaling both by a power of two gives the same
    permutation.

    Parameters
    ----------
    source, target : array_like, shape (..., n, d), d in {2, 3}
        The two point sets; leading dimensions broadcast (one reference against a
        ``(B, n, d)`` stack of conformers, or the reverse).
    elements : pair of array_like, shape (n,), optional
        ``(source elements, target elements)``: strings or integers, one per atom, the
        same multiset on both sides; atoms are matched only to atoms of the same element.
        A batch shares them.
    reflection : bool
        Allow an improper (mirror) alignment, as :func:`~shapematch.align` does.
    starts : None, int or array_like (k, d, d)
        Starts beyond the automatic ones (None: those only): a count of random rotations
        (uniform, from a fixed seed; with ``reflection`` random orthogonal matrices), or the
        rotations themselves, each applied to the centred source as a first guess; at
        most :data:`MAX_STARTS` (10,000, a few seconds on 1,000 atoms).

    Returns
    -------
    Reordering
        ``permutation`` (``(..., n)`` int64, ``target[..., permutation[..., i], :]`` is
        matched to ``source[..., i, :]``) and ``alignment``, the :class:`Alignment` of
        ``source`` onto ``target[permutation]`` (float32 when both are float32). The search
        itself runs in float64.

    Raises
    ------
    ValueError
        Mismatched shapes, d not 2 or 3, no points, NaN/Inf coordinates (naming the first bad
        index), elements of the wrong length or different multisets (naming the element),
        starts that are not rotations or more than :data:`MAX_STARTS` of them.
    ImportError
        scipy is missing (the extra ``shapematch[apps]``).

    Examples
    --------
    >>> import numpy as np, shapematch
    >>> kite = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 1.0], [0.0, 2.0]])
    >>> found = shapematch.reorder(kite, kite[[2, 0, 3, 1]] + 5.0)
    >>> found.permutation
    array([1, 3, 0, 2])
    >>> float(found.alignment.rmsd) < 1e-12
    True
    """
    try:
        from scipy.optimize import linear_sum_assignment
        from scipy.spatial import cKDTree
        from scipy.spatial.distance import cdist
    except ImportError:
        raise ImportError("reorder needs scipy: pip install 'shapematch[apps]'") from None
    if reflection.__class__ is not bool:
        reflection = flag(reflection, "reflection")
    src, tgt = real_array(source, "source"), real_array(target, "target")
    prep = prepare_pairs(src, tgt, None)
    n, d = prep.source.shape[-2:]
    _check_finite(src, "source")
    _check_finite(tgt, "target")
    groups = _groups(elements, n)
    extra = extra_starts(starts, d, reflection)
    items = math.prod(prep.batch)
    if items == 0:
        empty = np.zeros((*prep.batch, n), dtype=np.int64)
        return Reordering(empty, Alignment(*empty_results(prep, (d, d), (d,), (), ())))
    (x, ex), (y, ey) = _centred(prep.source), _centred(prep.target)
    frames_x, frames_y = element_frames(x, y, groups)
    scipy = (linear_sum_assignment, cdist, cKDTree)
    perms = np.empty((items, n), dtype=np.int64)
    choices = _choices(groups) if _matchings(groups) <= EXHAUSTIVE else None
    for b in range(items):
        bx, by = min(b, len(x) - 1), min(b, len(y) - 1)
        # Both in the units of the wider one, a power of two: exact, so every scale of a pair
        # by a power of two is searched on the very same numbers.
        top = max(ex[bx], ey[by])
        fx, fy = (
            rescaled(f, i, e - top) for f, i, e in ((frames_x, bx, ex[bx]), (frames_y, by, ey[by]))
        )
        xs, ys = np.ldexp(x[bx], ex[bx] - top), np.ldexp(y[by], ey[by] - top)
        if choices is not None:
            perms[b] = _enumerate(xs, ys, groups, choices, reflection)
            continue
        rotations = np.concatenate([inertia_starts(fx, fy, 0, 0, reflection), extra])
        perms[b], rmsd = _search(xs, ys, rotations, covering(fx, fy), groups, reflection, scipy)
        # Moments the found matching's displacement could have swapped leave the frames
        # no more certain than equal moments do: search again with that class's samples.
        moments = np.concatenate([fx.variances, fy.variances])
        slack = _moment_slack(rmsd, groups, moments)
        if close_moments(moments, slack).sum() > close_moments(moments).sum():
            again = inertia_starts(fx, fy, 0, 0, reflection, slack)
            perm, rmsd_again = _search(
                xs, ys, again, covering(fx, fy, slack), groups, reflection, scipy
            )
            if rmsd_again < rmsd:
                perms[b] = perm
    # The input dtype's alignment of the chosen matchings, every item in one call.
    tgt_items = prep.target[np.minimum(np.arange(items), len(prep.target) - 1)]
    matched = np.take_along_axis(tgt_items, perms[..., None], axis=1)
    fit = align(prep.source, matched, reflection=reflection)
    shape = prep.batch
    alignment = Alignment(
        fit.rotation.reshape((*shape, d, d)),
        fit.translation.reshape((*shape, d)),
        fit.scale.reshape(shape),
        fit.rmsd.reshape(shape),
        fit.rank.reshape(shape),
    )
    return Reordering(perms.reshape((*shape, n)), alignment)
