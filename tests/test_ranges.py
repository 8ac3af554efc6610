"""Alignment over the whole numeric range, against an exact reference.

Inputs are exactly representable in their dtype; the reference takes their exact values
(``fractions.Fraction``), centres them exactly, and solves the 3x3 (or 2x2) problem in
60-digit ``mpmath`` arithmetic, so it suffers none of the cancellation being tested. The
guarantees (docs/reference/guarantees.md, "Alignment"), for every input whose exact outputs are
finite, with ε the dtype's epsilon, ρ = max(c·RMS(s'), RMS(t')) the RMS of the centred
inputs (the source's after scaling), κ = σ₁ / (σ_{d−1} + σ_d) of H (the condition of R):

- |rmsd − exact| ≤ 100 ε ρ;
- ‖R − R_exact‖_max ≤ 100 ε κ, where R is unique (rank ≥ d − 1);
- |c − c_exact| ≤ 100 ε κ c_exact;
- |t − t_exact| ≤ 100 ε (|t̄| + c |s̄| + κ c RMS(s')) · √d, the offsets' own rounding plus
  that of R.

Classes: offsets from 2⁰ to 2⁴⁰ times the spread, scales over the dtype's range, weights
over the dtype's range, collinear, antiparallel collinear, coplanar and nearly degenerate
sets; each pair alone and inside a batch (the batch aligns pairs in groups of eight).
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

import shapematch as sm

mpmath = pytest.importorskip("mpmath")
mp = mpmath.mp
mp.dps = 60

EPS = {np.float32: float(np.finfo(np.float32).eps), np.float64: float(np.finfo(np.float64).eps)}
BOUND = 100


def exact_fit(src, tgt, w, scale: bool):
    """(R, t, c, rmsd, κ, ρ, |s̄|, |t̄|, RMS(s')) of the exact optimum, as floats."""
    n, d = src.shape
    s = [[Fraction(float(x)) for x in row] for row in src]
    t = [[Fraction(float(x)) for x in row] for row in tgt]
    wf = [Fraction(1)] * n if w is None else [Fraction(float(x)) for x in w]
    total = sum(wf)
    cs = [sum(wf[i] * s[i][k] for i in range(n)) / total for k in range(d)]
    ct = [sum(wf[i] * t[i][k] for i in range(n)) / total for k in range(d)]
    ds = [[s[i][k] - cs[k] for k in range(d)] for i in range(n)]
    dt = [[t[i][k] - ct[k] for k in range(d)] for i in range(n)]
    h = [[sum(wf[i] * ds[i][a] * dt[i][b] for i in range(n)) for b in range(d)] for a in range(d)]
    var_s = sum(wf[i] * sum(x * x for x in ds[i]) for i in range(n))
    var_t = sum(wf[i] * sum(x * x for x in dt[i]) for i in range(n))
    mpf = lambda q: mp.mpf(q.numerator) / q.denominator  # noqa: E731
    hm = mp.matrix([[mpf(x) for x in row] for row in h])
    u, sig, vt = mp.svd_r(hm)
    v, ut = vt.T, u.T
    sign = mp.sign(mp.det(v * ut)) or 1
    fix = mp.eye(d)
    fix[d - 1, d - 1] = sign
    r = v * fix * ut
    sig = [sig[k] for k in range(d)]
    trace = sum(sig[:-1]) + sign * sig[-1]
    total_m, var_sm, var_tm = mpf(total), mpf(var_s), mpf(var_t)
    c = trace / var_sm if scale and var_sm > 0 else mp.mpf(1)
    e = var_tm + c * c * var_sm - 2 * c * trace
    rmsd = mp.sqrt(max(e, 0) / total_m)
    csm = mp.matrix([mpf(x) for x in cs])
    ctm = mp.matrix([mpf(x) for x in ct])
    tr = ctm - c * (r * csm)
    gap = sig[-2] + sig[-1] * sign if d > 1 else sig[0]
    kappa = float(sig[0] / gap) if gap > 0 else np.inf
    rms_s = float(mp.sqrt(var_sm / total_m))
    rho = max(float(c) * rms_s, float(mp.sqrt(var_tm / total_m)))
    return (
        np.array([[float(r[i, j]) for j in range(d)] for i in range(d)]),
        np.array([float(tr[k]) for k in range(d)]),
        float(c),
        float(rmsd),
        kappa,
        rho,
        float(mp.norm(csm)),
        float(mp.norm(ctm)),
        rms_s,
    )


def check(src, tgt, w=None, scale=False, label=""):
    dtype = src.dtype.type
    eps = EPS[dtype]
    r_ex, t_ex, c_ex, rmsd_ex, kappa, rho, ns, nt, rms_s = exact_fit(src, tgt, w, scale)
    fits = [sm.align(src, tgt, weights=w, scale=scale)]
    # The same pair inside a batch, where pairs go through the eight-lane group path: frames
    # against one broadcast reference (float32 frames take the one-pass sums), and a batch of
    # distinct pairs.
    batch = np.stack([src] * 9)
    fb = sm.align(batch, tgt, weights=w, scale=scale)
    fits.append(sm.Alignment(*(np.asarray(f)[4] for f in fb)))
    pairs = sm.align(batch, np.stack([tgt] * 9), weights=w, scale=scale)
    fits.append(sm.Alignment(*(np.asarray(f)[4] for f in pairs)))
    rmsds = [float(sm.rmsd(src, tgt, weights=w))] if not scale else []
    if not scale:
        rmsds.append(float(sm.rmsd(batch, tgt, weights=w)[4]))
        # The reference as the source: the frames are the targets.
        rmsds.append(float(sm.rmsd(src, np.stack([tgt] * 9), weights=w)[4]))
    for fit in fits:
        rmsds.append(float(fit.rmsd))
        assert fit.rotation.dtype == dtype
        assert np.all(np.isfinite(fit.rotation)) and np.isfinite(fit.translation).all()
        unique = np.isfinite(kappa) and int(fit.rank) >= src.shape[1] - 1
        if unique:
            r_err = np.abs(fit.rotation.astype(np.float64) - r_ex).max()
            assert r_err <= BOUND * eps * kappa, (
                f"{label}: R error {r_err / eps:.3g} ε, κ={kappa:.3g}"
            )
            if scale:
                c_err = abs(float(fit.scale) - c_ex)
                assert c_err <= BOUND * eps * kappa * c_ex, (
                    f"{label}: c error {c_err / eps / c_ex:.3g} ε"
                )
            t_tol = BOUND * eps * (nt + c_ex * ns + kappa * c_ex * rms_s) * np.sqrt(src.shape[1])
            t_err = np.abs(fit.translation.astype(np.float64) - t_ex).max()
            assert t_err <= t_tol, f"{label}: t error {t_err:.3g} > {t_tol:.3g}"
    for got in rmsds:
        err = abs(got - rmsd_ex)
        assert err <= BOUND * eps * rho, f"{label}: rmsd error {err / (eps * rho):.3g} ε·ρ"


def grid_points(rng, n, d, bits=5):
    """Points on the grid of spacing 2⁻ᵇⁱᵗˢ in [−1, 1]: exact in either dtype."""
    return rng.integers(-(2**bits), 2**bits + 1, (n, d)) / 2.0**bits


def quarter_turn(d):
    """An exact rotation: a quarter turn about the last axis."""
    r = np.eye(d)
    r[:2, :2] = [[0.0, -1.0], [1.0, 0.0]]
    return r


DTYPES = [np.float32, np.float64]
MAX_OFFSET_EXP = {np.float32: 16, np.float64: 40}  # 5-bit data must fit beside the offset


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("perfect", [True, False])
def test_offsets(dtype, d, perfect):
    rng = np.random.default_rng(d)
    base = grid_points(rng, 12, d)
    if perfect:
        moved = base @ quarter_turn(d).T
    else:
        # A rotation by 0.3 rad rounded onto the grid: exact data, a genuinely noisy fit.
        r = sm.polar(np.eye(d) + 0.3 * np.eye(d, k=1) - 0.3 * np.eye(d, k=-1)).rotation
        moved = np.round(base @ r.T * 32) / 32
    for k in range(0, MAX_OFFSET_EXP[dtype] + 1, 4):
        off_s = 2.0**k * np.array([1.0, -1.0, 0.5][:d])
        off_t = 2.0**k * np.array([-0.5, 1.0, 1.0][:d])
        src = (base + off_s).astype(dtype)
        tgt = (moved + off_t).astype(dtype)
        assert np.array_equal(src.astype(np.float64) - off_s, base)  # exactly representable
        for scale in (False, True):
            check(src, tgt, scale=scale, label=f"offset 2^{k} scale={scale}")


SCALE_EXPS = {
    np.float32: [-99, -60, -20, 0, 20, 60, 99],
    np.float64: [-996, -600, -300, -160, -120, 0, 120, 160, 300, 600, 996],
}


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("d", [2, 3])
def test_scales(dtype, d):
    rng = np.random.default_rng(10 + d)
    base = grid_points(rng, 10, d)
    other = grid_points(rng, 10, d)
    for k in SCALE_EXPS[dtype]:
        f = 2.0**k
        for tgt in (base @ quarter_turn(d).T, other):
            src, t = (base * f).astype(dtype), (tgt * f).astype(dtype)
            for scale in (False, True):
                check(src, t, scale=scale, label=f"scale 2^{k} scale={scale}")
        # Source and target at opposite ends of the range, with and without fitting a scale
        # (which maps the source to the target's size: the residual must not be taken in
        # the source's units, where the target underflows).
        if abs(k) >= (300 if dtype == np.float64 else 60):
            s, t = (base * f).astype(dtype), (other / f).astype(dtype)
            # The scale, about 2^-2k, is finite in the dtype only up to |k| of 500 (60).
            finite_scale = 2 * abs(k) < (1000 if dtype == np.float64 else 120)
            for scale in (False, True) if finite_scale else (False,):
                check(s, t, scale=scale, label=f"2^{k} vs 2^{-k} scale={scale}")


@pytest.mark.parametrize("dtype", DTYPES)
def test_weights_over_the_range(dtype):
    rng = np.random.default_rng(20)
    base = grid_points(rng, 9, 3)
    other = grid_points(rng, 9, 3)
    top = 1000 if dtype == np.float64 else 120
    for k in (-top, -top // 2, 0, top // 2, top):
        w = (2.0**k * rng.integers(1, 8, 9)).astype(dtype)
        check(base.astype(dtype), other.astype(dtype), w=w, label=f"weights 2^{k}")
    mixed = (2.0 ** rng.integers(-top // 2, top // 2, 9)).astype(dtype)
    check(base.astype(dtype), other.astype(dtype), w=mixed, label="mixed weights")


@pytest.mark.parametrize("dtype", DTYPES)
def test_degenerate_sets(dtype):
    t = np.linspace(-1, 1, 11)
    x = np.array([1.0, 0.0, 0.0])
    cases = {
        "collinear": (t[:, None] * x, t[:, None] * np.array([0.0, 0.6, 0.8])),
        "coplanar": (grid_points(np.random.default_rng(1), 8, 2), None),
    }
    for delta in (0.0, 2.0**-24, 2.0**-40, 1e-7, 0.5):
        tgt = -t[:, None] * np.array([np.cos(delta), np.sin(delta), 0.0])
        cases[f"antiparallel δ={delta:g}"] = (t[:, None] * x, tgt)
    for name, (src, tgt) in cases.items():
        if tgt is None:
            src = np.hstack([src, np.zeros((len(src), 1))])
            tgt = src @ quarter_turn(3).T + 0.25
        src, tgt = src.astype(dtype), tgt.astype(dtype)
        for scale in (False, True):
            check(src, tgt, scale=scale, label=f"{name} scale={scale}")
    # Nearly degenerate: a flat set with one point lifted by 2⁻²⁰.
    src = np.hstack([grid_points(np.random.default_rng(2), 8, 2), np.zeros((8, 1))])
    src[0, 2] = 2.0**-20
    check(src.astype(dtype), (src @ quarter_turn(3).T).astype(dtype), label="nearly flat")


def test_antiparallel_regression():
    """The reported case: a half turn mapping a onto −a instead of onto the target."""
    t = np.linspace(-1, 1, 11)
    d = 1e-7
    src = t[:, None] * np.array([1.0, 0.0, 0.0])
    tgt = -t[:, None] * np.array([np.cos(d), np.sin(d), 0.0])
    fit = sm.align(src, tgt)
    assert float(fit.rmsd) < 1e-15
    np.testing.assert_allclose(fit.apply(src), tgt, atol=1e-15)
    assert abs(np.linalg.det(fit.rotation) - 1) < 1e-14


def test_extreme_scale_regressions():
    rng = np.random.default_rng(3)
    a, b = rng.standard_normal((2, 10, 3))
    for f in (1e-200, 1e160):
        fit = sm.align(a * f, b * f)
        ref = sm.align(a, b)
        assert int(fit.rank) == 3
        np.testing.assert_allclose(fit.rotation, ref.rotation, atol=1e-13)
        np.testing.assert_allclose(float(fit.rmsd) / f, float(ref.rmsd), rtol=1e-13)
    w = np.full(10, 1e308)
    np.testing.assert_allclose(float(sm.align(a, b, weights=w).rmsd), float(ref.rmsd), rtol=1e-13)


def test_decompositions_without_overflow():
    s = sm.polar(np.diag([1e308, 1.0])).stretch
    np.testing.assert_array_equal(s, np.diag([1e308, 1.0]))
    s32 = sm.polar(np.diag([2e38, 1.0]).astype(np.float32)).stretch
    np.testing.assert_array_equal(s32, np.diag([2e38, 1.0]).astype(np.float32))
    r = np.array([[0.6, -0.8], [0.8, 0.6]])
    a = r @ np.diag([1e308, 1e307])
    rot, st = sm.polar(a)
    assert np.isfinite(st).all()
    assert np.abs(rot @ st - a).max() <= 100 * np.finfo(float).eps * 1e308
    # det of entries whose products overflow although the determinant does not.
    big = np.array([[1e200, 1e200], [1e200, 2e200]])
    np.testing.assert_allclose(sm.det(big / 1e100), 1e200, rtol=1e-14)
    assert np.isinf(sm.det(big))
    assert sm.det(np.array([[1e300, 2e300], [2e300, 4e300]])) == 0.0


def test_coordinates_near_the_largest_float():
    """Differences of coordinates overflow (±1.5e308 apart): the item is recomputed scaled,
    halving before it subtracts."""
    src = np.array([[-1.5e308, 0, 0], [1.5e308, 0, 0], [0, 1e308, 0], [0, 0, 1e308], [0, 0, 0]])
    for tgt in (src @ quarter_turn(3).T, src[::-1].copy()):
        check(src, tgt, label="near max")
