"""Generalized Procrustes analysis against ktch on its own landmark data, closed forms and
independent float64 references (NumPy SVD), and the invariants of the iteration."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import shapematch as sm
from reference import rotation, umeyama
from shapematch._procrustes import gpa

ktch = pytest.importorskip("ktch")
from ktch.datasets import load_landmark_mosquito_wings, load_landmark_trilobite_cephala  # noqa: E402
from ktch.landmark import GeneralizedProcrustesAnalysis, centroid_size  # noqa: E402


def _trilobites() -> np.ndarray:
    """The complete trilobite cephala: 16 landmarks and the 72 points of their 4 curves
    (as plain landmarks: ktch's GPA without sliding treats them so too)."""
    data = load_landmark_trilobite_cephala()
    x = np.array([np.vstack([lm, *curves]) for lm, curves in zip(data.landmarks, data.curves)])
    return x[np.isfinite(x).all(axis=(1, 2))]


DATASETS = {
    "mosquito": lambda: load_landmark_mosquito_wings().coords,
    "trilobite-landmarks": lambda: _trilobites()[:, :16],
    "trilobite-all": _trilobites,
}


def best_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The proper rotation Q minimising ‖a Qᵀ − b‖ over every point of a and b (NumPy SVD)."""
    d = a.shape[-1]
    u, _, vt = np.linalg.svd(b.reshape(-1, d).T @ a.reshape(-1, d))
    fix = np.eye(d)
    fix[-1, -1] = np.sign(np.linalg.det(u @ vt))
    return u @ fix @ vt


def wsize(x: np.ndarray, w=None) -> np.ndarray:
    """Weighted centroid size of (..., n, d), independently of the package."""
    w = np.ones(x.shape[-2]) if w is None else np.asarray(w, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    c = (w[:, None] * x).sum(-2) / w.sum()
    return np.sqrt((w * ((x - c[..., None, :]) ** 2).sum(-1)).sum(-1))


def sin_rho(x: np.ndarray, m: np.ndarray, w=None, reflection=False) -> float:
    """The full Procrustes distance sin ρ between two configurations: the residual of the
    best similarity fit of x onto m at unit size (NumPy SVD), which is √(1 − cos²ρ) with
    cos ρ = Σσᵢ / (‖x‖ ‖m‖) without that formula's cancellation near 0."""
    w = np.ones(len(x)) if w is None else np.asarray(w, dtype=np.float64)
    m = np.asarray(m, np.float64) / wsize(m, w)
    return float(umeyama(x, m, w=w, scale=True, reflection=reflection)[3] * np.sqrt(w.sum()))


def cos_rho(x: np.ndarray, m: np.ndarray) -> float:
    """cos ρ from the singular values of the centred cross-covariance (closed form)."""
    xc, mc = x - x.mean(0), m - m.mean(0)
    u, s, vt = np.linalg.svd(mc.T @ xc)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        s[-1] = -s[-1]
    return float(s.sum() / (wsize(x) * wsize(m)))


def sample(k=30, n=12, d=3, spread=0.08, seed=0, dtype=np.float64) -> np.ndarray:
    """K noisy copies of one shape, each turned, scaled and moved at random."""
    rng = np.random.default_rng(seed)
    base = rng.standard_normal((n, d))
    out = []
    for _ in range(k):
        noisy = base + spread * rng.standard_normal((n, d))
        out.append(rng.uniform(0.5, 3) * noisy @ rotation(d, rng).T + rng.normal(0, 5, d))
    return np.array(out).astype(dtype)


@pytest.fixture(scope="module", params=list(DATASETS))
def dataset(request):
    return request.param, np.asarray(DATASETS[request.param](), dtype=np.float64)


@pytest.mark.parametrize("scale", [True, False])
def test_same_as_ktch_up_to_one_rotation(dataset, scale):
    _, x = dataset
    peer = GeneralizedProcrustesAnalysis(tol=0.0, max_iter=60, scaling=scale)
    with warnings.catch_warnings():
        # tol=0: ktch iterates until its objective repeats exactly (or warns at max_iter).
        warnings.simplefilter("ignore")
        theirs = peer.fit_transform(x.reshape(len(x), -1)).reshape(x.shape)
    ours = sm.procrustes(x, scale=scale, tol=1e-15, max_iter=200)
    q = best_rotation(ours.consensus, peer.mu_)
    # 1e-8 of the shapes' size: unit size with scaling, the data's units (trilobite landmarks
    # run to ~150) without.
    atol = 1e-8 * max(1.0, float(np.sqrt((theirs**2).sum(-1).mean())))
    np.testing.assert_allclose(ours.consensus @ q.T, peer.mu_, rtol=0, atol=atol)
    np.testing.assert_allclose(ours.aligned @ q.T, theirs, rtol=0, atol=atol)
    # ktch fits by orthogonal_procrustes, which allows mirror images: here none fits better.
    again = sm.procrustes(x, scale=scale, reflection=True, tol=1e-15, max_iter=200)
    np.testing.assert_allclose(again.aligned, ours.aligned, rtol=0, atol=1e-8)
    # The distances are ktch's residuals √Σ‖aligned − mean‖² (sin ρ when scale=True).
    np.testing.assert_allclose(
        ours.distances, np.sqrt(((theirs - peer.mu_) ** 2).sum(axis=(1, 2))), rtol=0, atol=1e-8
    )
    sizes = [centroid_size(s) for s in x]
    np.testing.assert_allclose(ours.centroid_sizes, sizes, rtol=1e-14)


def test_orientation_is_that_of_the_first_shape():
    x = sample(d=3)
    for scale in (True, False):
        result = sm.procrustes(x, scale=scale)
        r, _, _, _ = umeyama(result.consensus, x[0])
        np.testing.assert_allclose(r, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("scale", [True, False])
@pytest.mark.parametrize("weighted", [False, True])
def test_invariants(dtype, d, scale, weighted):
    x = sample(k=25, n=10, d=d, seed=d, dtype=dtype)
    w = np.random.default_rng(1).uniform(0.2, 2.0, 10) if weighted else None
    result = sm.procrustes(x, scale=scale, weights=w, tol=1e-12)
    eps = float(np.finfo(dtype).eps)
    tol = 200 * eps
    for field in (result.consensus, result.aligned, result.distances, result.centroid_sizes):
        assert field.dtype == dtype
    m = result.consensus.astype(np.float64)
    wt = np.ones(10) if w is None else w
    np.testing.assert_allclose(wt @ m / wt.sum(), 0, atol=tol)
    if scale:
        assert abs(wsize(m, w) - 1) < tol
    np.testing.assert_allclose(result.centroid_sizes, wsize(x, w), rtol=tol)
    np.testing.assert_allclose(result.fits.apply(x), result.aligned, rtol=0, atol=tol)
    for k in range(len(x)):
        # Each aligned shape is a similarity (rigid without scale) image of its original.
        r, _, c, res = umeyama(x[k], result.aligned[k], w=w, scale=True)
        assert res < tol * wsize(x[k], w) and c > 0 and np.linalg.det(r) > 0
        if not scale:
            assert abs(c - 1) < tol * 10
        # ... and the best one onto the consensus: its residual is the closed form's.
        if scale:
            want = sin_rho(x[k], m, w)
        else:
            want = np.sqrt(wt @ ((result.aligned[k] - m) ** 2).sum(-1))
            assert umeyama(x[k], m, w=w)[3] * np.sqrt(wt.sum()) == pytest.approx(want, rel=tol)
        assert result.distances[k] == pytest.approx(want, rel=1e3 * eps, abs=tol)
    # The consensus is the mean of the aligned shapes (at unit size), to the tolerance.
    mean = result.aligned.astype(np.float64).mean(0)
    if scale:
        mean /= wsize(mean, w)
    np.testing.assert_allclose(mean, m, atol=1e-4 if dtype == np.float32 else 1e-9)


def _objective(result, w=None) -> float:
    wt = np.ones(result.consensus.shape[0]) if w is None else w
    res = (wt * ((result.aligned - result.consensus) ** 2).sum(-1)).sum()
    return float(res / wsize(result.consensus, w) ** 2)


@pytest.mark.parametrize("scale", [True, False])
def test_objective_never_increases(scale):
    """Rerun with max_iter = 1, 2, ...: the objective of the fits after each pass, computed
    here from what is returned, never goes up, and each pass's consensus is the mean of the
    previous pass's aligned shapes (up to the orientation fixed at the end)."""
    x = sample(k=40, n=8, d=2, spread=0.6, seed=3)
    w = np.random.default_rng(4).uniform(0.5, 1.5, 8)
    values, previous = [], None
    for k in range(1, 9):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            result = sm.procrustes(x, scale=scale, weights=w, tol=0.0, max_iter=k)
        assert result.iterations == k
        values.append(_objective(result, w))
        if previous is not None:
            mean = previous.aligned.mean(0)
            mean -= w @ mean / w.sum()
            if scale:
                mean /= wsize(mean, w)
            q = best_rotation(mean, result.consensus)
            np.testing.assert_allclose(mean @ q.T, result.consensus, atol=1e-12)
        previous = result
    assert values[-1] < values[0]
    assert all(b <= a * (1 + 1e-13) for a, b in zip(values, values[1:])), values


def test_warns_when_not_converged():
    with pytest.warns(RuntimeWarning, match="did not converge in 1 iterations"):
        sm.procrustes(sample(), max_iter=1)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("d", [2, 3])
def test_similarity_images_are_at_distance_zero(dtype, d):
    rng = np.random.default_rng(d)
    base = rng.standard_normal((15, d))
    # Moved by a few times their size: a copy's coordinates round to their dtype alike.
    scales = 10.0 ** rng.uniform(-3, 3, 20)
    x = np.array([c * (base @ rotation(d, rng).T + rng.normal(0, 3, d)) for c in scales]).astype(
        dtype
    )
    eps = float(np.finfo(dtype).eps)
    for kind in ("full", "partial", "riemannian"):
        result = sm.procrustes(x, distance=kind)
        assert np.all(result.distances <= 100 * eps), (kind, result.distances.max())
    # The consensus is the shape itself, in the pose of the first copy, at unit size.
    first = x[0].astype(np.float64) - x[0].astype(np.float64).mean(0)
    np.testing.assert_allclose(result.consensus, first / wsize(first), atol=1e3 * eps)
    assert result.iterations == 2
    np.testing.assert_allclose(sm.procrustes_distance(x[1:], x[0]), 0, atol=100 * eps)


def test_distances_and_sizes_over_the_range():
    x = sample(k=10, n=9, d=3, seed=5)
    want = sm.procrustes(x)
    for factor in (2.0**-700, 1e-150, 1e150, 2.0**700):
        got = sm.procrustes(x * factor)
        np.testing.assert_allclose(got.consensus, want.consensus, atol=1e-12)
        np.testing.assert_allclose(got.distances, want.distances, rtol=1e-10)
        np.testing.assert_allclose(got.centroid_sizes / factor, want.centroid_sizes, rtol=1e-13)
        np.testing.assert_allclose(got.aligned, want.aligned, atol=1e-12)


def test_kinds_of_distance():
    result = sm.procrustes(sample(spread=0.5))
    full = result.distances
    rho = sm.procrustes(sample(spread=0.5), distance="riemannian").distances
    partial = sm.procrustes(sample(spread=0.5), distance="partial").distances
    np.testing.assert_allclose(full, np.sin(rho), rtol=1e-12)
    np.testing.assert_allclose(partial, 2 * np.sin(rho / 2), rtol=1e-12)
    with pytest.raises(ValueError, match="needs scale=True"):
        sm.procrustes(sample(), scale=False, distance="full")


def test_procrustes_distance_closed_form():
    rng = np.random.default_rng(7)
    for d in (2, 3):
        a, b = rng.standard_normal((2, 11, d))
        w = rng.uniform(0.1, 1, 11)
        full = sin_rho(a, b, w)
        rho = np.arcsin(full)
        closed = np.sqrt(1 - cos_rho(a, b) ** 2)
        assert sm.procrustes_distance(a, b) == pytest.approx(closed, rel=1e-12)
        for kind, want in (("full", full), ("partial", 2 * np.sin(rho / 2)), ("riemannian", rho)):
            got = sm.procrustes_distance(a, b, distance=kind, weights=w)
            assert got == pytest.approx(want, rel=1e-12)
            # Symmetric, and blind to translation, rotation and scale of either.
            moved = 7 * b @ rotation(d, rng).T + 3
            assert sm.procrustes_distance(moved, a, distance=kind, weights=w) == pytest.approx(
                want, rel=1e-12
            )
        mirror = a * np.r_[-1.0, np.ones(d - 1)]
        assert sm.procrustes_distance(a, mirror, reflection=True) < 1e-14
        assert sm.procrustes_distance(a, mirror) == pytest.approx(sin_rho(a, mirror), rel=1e-12)
    # Batched and broadcast like align.
    many = rng.standard_normal((4, 11, 3))
    got = sm.procrustes_distance(many, many[0])
    want = [sin_rho(m, many[0]) for m in many]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match=r"b\[2\] has centroid size 0"):
        sm.procrustes_distance(many[0], np.concatenate([many[:2], np.ones((1, 11, 3))]))
    with pytest.raises(ValueError, match="distance must be one of"):
        sm.procrustes_distance(a, b, distance="euclid")


@pytest.mark.parametrize("weighted", [False, True])
def test_tangent_coordinates(weighted):
    x = sample(k=30, n=10, d=3, spread=0.2)
    w = np.random.default_rng(2).uniform(0.5, 2.0, 10) if weighted else None
    result = sm.procrustes(x, weights=w, tol=1e-14)
    v = sm.procrustes_tangent(result, weights=w)
    assert v.shape == x.shape
    wt = np.ones(10) if w is None else w
    # geomorph's orthogonal projection, written with the (nd × nd) projection matrix.
    sq = np.sqrt(np.repeat(wt, 3))
    z = result.aligned / wsize(result.aligned, w)[:, None, None]
    mu = (result.consensus / wsize(result.consensus, w)).reshape(-1) * sq
    proj = np.eye(30) - np.outer(mu, mu)
    want = (z.reshape(len(x), -1) * sq) @ proj / sq
    np.testing.assert_allclose(v.reshape(len(x), -1), want, atol=1e-13)
    # Orthogonal to the consensus, centred, of length the full Procrustes distance.
    np.testing.assert_allclose((v.reshape(len(x), -1) * sq) @ mu, 0, atol=1e-13)
    np.testing.assert_allclose(wt @ v / wt.sum(), 0, atol=1e-13)
    np.testing.assert_allclose(wsize(v, w), result.distances, rtol=1e-10)


def test_kernel_is_the_iterative_average_structure():
    """``gpa(scale=False, init=reference)`` is MD's iterative average: superpose every frame
    onto the reference, average, superpose onto the average, ... (here a plain loop over
    frames with the NumPy reference fit), the average turned back onto the reference."""
    frames = sample(k=12, n=20, d=3, spread=0.3, seed=9)[:, :, :] / 1.0
    frames = np.array([f / wsize(f) * 4 for f in frames])  # one size: MD frames are rigid
    masses = np.random.default_rng(3).uniform(1, 16, 20)
    ref = frames[5] + 0.1
    avg = ref - masses @ ref / masses.sum()
    start = avg
    for _ in range(4):
        moved = []
        for f in frames:
            r, t, _, _ = umeyama(f, avg, w=masses)
            moved.append(f @ r.T + t)
        avg = np.mean(moved, axis=0)
        avg -= masses @ avg / masses.sum()
    turn = umeyama(avg, start, w=masses)[0]
    run = gpa(
        frames,
        scale=False,
        reflection=False,
        weights=masses,
        tol=0.0,
        max_iter=5,
        init=ref,
    )
    np.testing.assert_allclose(run.consensus, avg @ turn.T, atol=1e-12)
    assert len(run.objective) == 5 and not run.converged


def test_kernel_stops_when_the_reference_stops_moving():
    """``until="reference"``, MDAnalysis's rule: the plain loop stops at the first average
    that moved from its reference by less than ``tol`` (plain weighted RMSD); the consensus
    is that last reference, not turned (``orient=False``), and the fits are onto it."""
    frames = sample(k=12, n=20, d=3, spread=0.3, seed=9)
    frames = np.array([f / wsize(f) * 4 for f in frames])
    masses = np.random.default_rng(3).uniform(1, 16, 20)
    ref = frames[5] + 0.1
    avg = ref - masses @ ref / masses.sum()
    tol, moves = 1e-9, []
    while not moves or moves[-1] >= tol:
        moved = []
        for f in frames:
            r, t, _, _ = umeyama(f, avg, w=masses)
            moved.append(f @ r.T + t)
        new = np.mean(moved, axis=0)
        new -= masses @ new / masses.sum()
        moves.append(np.sqrt(masses @ ((new - avg) ** 2).sum(-1) / masses.sum()))
        last, avg = avg, new
    run = gpa(frames, scale=False, reflection=False, weights=masses, tol=tol, max_iter=100,
              init=ref, until="reference", orient=False)  # fmt: skip
    assert run.converged and len(run.objective) == len(moves) > 2
    np.testing.assert_allclose(run.moves, moves, rtol=1e-6, atol=1e-14)
    np.testing.assert_allclose(run.consensus, last, atol=1e-12)
    np.testing.assert_allclose(run.fits.apply(frames), moved, atol=1e-12)
    short = gpa(frames, scale=False, reflection=False, weights=masses, tol=tol, max_iter=2,
                init=ref, until="reference", orient=False)  # fmt: skip
    assert not short.converged and len(short.objective) == len(short.moves) == 2


def test_bad_input():
    x = sample(k=5, n=6, d=3)
    cases = [
        (x[0], ValueError, r"shapes must have shape \(K, n, 2\) or \(K, n, 3\)"),
        (np.zeros((3, 6, 4)), ValueError, "got shape"),
        (x[:1], ValueError, "at least 2 shapes, got 1"),
        (x[:, :1], ValueError, "at least 2 landmarks each, got 1"),
        (x.astype(complex), TypeError, "shapes must be real"),
    ]
    nan = x.copy()
    nan[3, 4, 1] = np.nan
    cases.append((nan, ValueError, r"shapes\[3, 4\]: point is NaN or infinite"))
    flat = x.copy()
    flat[2] = 1.5
    cases.append((flat, ValueError, r"shapes\[2\] has centroid size 0"))
    for shapes, error, pattern in cases:
        with pytest.raises(error, match=pattern):
            sm.procrustes(shapes)
    for kw, error, pattern in [
        ({"weights": np.ones(5)}, ValueError, r"weights must have shape \(6,\)"),
        ({"weights": -np.ones(6)}, ValueError, r"weights\[0\] is negative"),
        ({"weights": np.r_[1, 1, np.nan, 1, 1, 1]}, ValueError, r"weights\[2\]: weight is NaN"),
        ({"weights": np.zeros(6)}, ValueError, "all zero"),
        ({"weights": np.r_[1.0, 0, 0, 0, 0, 0]}, ValueError, r"shapes\[0\] has centroid size 0"),
        ({"tol": -1}, ValueError, "tol must be finite and >= 0"),
        ({"tol": np.nan}, ValueError, "tol"),
        ({"tol": "small"}, TypeError, "tol"),
        ({"max_iter": 0}, ValueError, "max_iter must be >= 1"),
        ({"max_iter": 2.5}, TypeError, "max_iter must be an integer"),
        ({"max_iter": True}, TypeError, "max_iter"),
        ({"scale": "yes"}, TypeError, "scale"),
        ({"reflection": 2}, TypeError, "reflection"),
        ({"distance": "procrustes"}, ValueError, "distance must be one of"),
    ]:
        with pytest.raises(error, match=pattern):
            sm.procrustes(x, **kw)
    result = sm.procrustes(x)
    with pytest.raises(ValueError, match=r"result\.consensus must have shape"):
        sm.procrustes_tangent(result._replace(consensus=result.consensus[:5]))


@pytest.mark.parametrize("bad", [np.inf, -np.inf, np.nan])
def test_non_finite_input_raises_before_any_warning(bad):
    x = sample(k=5, n=6, d=3)
    x[3, 4, 1] = bad
    result = sm.procrustes(sample(k=5, n=6, d=3))
    calls = [
        (lambda: sm.procrustes(x), r"shapes\[3, 4\]: point is NaN or infinite"),
        (lambda: sm.procrustes(x, scale=False), r"shapes\[3, 4\]"),
        (lambda: sm.procrustes_distance(x, x[0]), r"a\[3, 4\]: point is NaN or infinite"),
        (lambda: sm.procrustes_distance(x[0], x), r"b\[3, 4\]: point is NaN or infinite"),
        (lambda: sm.procrustes_tangent(result._replace(aligned=x)), r"result\.aligned\[3, 4\]"),
    ]
    for call, pattern in calls:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a NumPy RuntimeWarning would fail here
            with pytest.raises(ValueError, match=pattern):
                call()


#: Options that bound procrustes' work, at 0, 1, their documented largest value and beyond:
#: (keyword, value, what happens: None returns, else the ValueError's message).
BOUNDS = [
    ("max_iter", 0, "max_iter must be >= 1"),
    ("max_iter", 1, None),
    ("max_iter", 1_000_000, None),
    ("max_iter", 1_000_001, r"max_iter must be <= 1,000,000"),
    ("max_iter", 2**70, r"max_iter must be <= 1,000,000"),
    ("tol", 0.0, None),
    ("tol", 1.0, None),
    ("tol", float(np.finfo(np.float64).max), None),
    ("tol", np.inf, "tol must be finite"),
]


@pytest.mark.parametrize(("key", "value", "error"), BOUNDS)
def test_work_bounds(key, value, error):
    x = sample(k=20, n=10, d=3, seed=9)
    if error is not None:
        with pytest.raises(ValueError, match=error):
            sm.procrustes(x, **{key: value})
        return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # max_iter=1 does not converge
        got = sm.procrustes(x, **{key: value})
    assert 1 <= got.iterations <= (value if key == "max_iter" else 2000)
    # Whatever the bound, the distances are those of the consensus it stopped at.
    want = [sin_rho(s, got.consensus) for s in x]
    np.testing.assert_allclose(got.distances, want, rtol=1e-9, atol=1e-12)


def _reference_gpa(x: np.ndarray, passes: int = 200) -> np.ndarray:
    """Full GPA in float64 by NumPy's SVD (reference.py's Umeyama), independent of the
    package: the distances sin ρₖ of the shapes to their consensus."""
    m = x[0] - x[0].mean(0)
    m = m / wsize(m)
    for _ in range(passes):
        fits = [umeyama(s, m, scale=True) for s in x]
        mean = np.mean([f[2] * s @ f[0].T + f[1] for f, s in zip(fits, x)], axis=0)
        m = (mean - mean.mean(0)) / wsize(mean - mean.mean(0))
    return np.array([sin_rho(s, m) for s in x])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("d", [2, 3])
def test_numeric_classes_against_float64_references(dtype, d):
    """procrustes and procrustes_distance over tests/test_ranges.py's classes (offsets to
    2⁴⁰, 2¹⁶ in float32, scales over the dtype's range): the distances are those of the
    unscaled, unmoved shapes by independent float64 references (exact for the pairs), as
    the distances do not depend on position or size."""
    from test_rmsd_matrix import range_classes

    ranges = pytest.importorskip("test_ranges")
    eps = ranges.EPS[dtype]
    classes = dict(range_classes(dtype, d))
    want_gpa = _reference_gpa(classes["scale 2^0"].astype(np.float64))
    # The objective is quadratic about its minimum: stopping where it no longer changes in
    # the dtype (tol=0) leaves the consensus, and so the distances, within about √ε of it.
    gpa_tol = np.sqrt(ranges.BOUND * eps)
    for label, x in classes.items():
        got = sm.procrustes(x, tol=0.0, max_iter=1000)
        assert got.distances.dtype == dtype, label
        err = np.abs(got.distances.astype(np.float64) - want_gpa).max()
        assert err <= gpa_tol, f"{label}: GPA distances off by {err:.3g}"
        # Pairs: sin ρ = exact similarity residual / target RMS size (ρ of test_ranges' fit).
        dist = sm.procrustes_distance(x[1:], x[0])
        for k in range(1, len(x)):
            fit = ranges.exact_fit(x[k], x[0], None, scale=True)
            exact = fit[3] / fit[5]
            err = abs(float(dist[k - 1]) - exact)
            assert err <= ranges.BOUND * eps, f"{label} pair {k}: off by {err / eps:.3g} ε"


def test_cli_max_iter_bound(tmp_path):
    import subprocess
    import sys

    np.save(tmp_path / "s.npy", sample(k=5, n=6, d=3))
    for value, code in (("0", 2), ("1000001", 2), ("1000000", 0)):
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "shapematch",
                "procrustes",
                tmp_path / "s.npy",
                "--max-iter",
                value,
            ],
            capture_output=True,
            text=True,
        )
        assert p.returncode == code, p.stderr
        assert "Traceback" not in p.stderr
