"""The decompositions against float64 NumPy/LAPACK on every adversarial class."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import shapematch as sm
from reference import adversarial, scales, unit_det
from reference import unit as ref_unit

DTYPES = [np.float32, np.float64]


def eps(dtype) -> float:
    return float(np.finfo(dtype).eps)


def check_svd(a: np.ndarray, dtype, rotations: bool) -> None:
    """The SVD contract for a stack, against LAPACK in float64."""
    e = eps(dtype)
    a = np.asarray(a, dtype=dtype)
    a64 = a.astype(np.float64)
    # Compare in units of ‖A‖ so that 1e±300 inputs do not overflow the check itself.
    unit = ref_unit(a64)
    u, s, vh = sm.svd(a, rotations=rotations)
    assert u.dtype == s.dtype == vh.dtype == dtype
    u, s, vh = (x.astype(np.float64) for x in (u, s, vh))
    rec = u @ (s[..., :, None] / unit * vh)
    assert np.all(np.linalg.norm(rec - a64 / unit, axis=(-2, -1)) <= 100 * e)
    eye = np.eye(a.shape[-1])
    assert np.all(np.abs(np.swapaxes(u, -1, -2) @ u - eye) <= 100 * e)
    assert np.all(np.abs(vh @ np.swapaxes(vh, -1, -2) - eye) <= 100 * e)
    ref = np.linalg.svd(a64 / unit, compute_uv=False)
    assert np.all(np.abs(np.abs(s) / unit[..., 0] - ref) <= 100 * e * ref[..., :1])
    assert np.all(np.abs(s[..., :-1]) >= np.abs(s[..., 1:]))
    if rotations:
        assert np.all(s[..., :-1] >= 0)
        assert np.allclose(np.linalg.det(u), 1, atol=100 * e)
        assert np.allclose(np.linalg.det(vh), 1, atol=100 * e)
        d = unit_det(a64)
        clear = np.abs(d) > 1e3 * e
        assert np.all((s[..., -1] < 0)[clear] == (d < 0)[clear])
    else:
        assert np.all(s >= 0)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("rotations", [False, True])
def test_svd_adversarial(dtype, n, rotations):
    rng = np.random.default_rng(n)
    for scale in scales(dtype):
        cases = adversarial(n, eps(dtype), rng)
        stack = np.stack([a for _, a in cases]) * scale
        check_svd(stack, dtype, rotations)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("n", [2, 3])
def test_eigh_and_polar_adversarial(dtype, n):
    e = eps(dtype)
    rng = np.random.default_rng(10 + n)
    for scale in scales(dtype):
        a = (np.stack([m for _, m in adversarial(n, e, rng)]) * scale).astype(dtype)
        a64 = a.astype(np.float64)
        unit = ref_unit(a64)

        sym = np.tril(a) + np.swapaxes(np.tril(a, -1), -1, -2)
        w, v = sm.eigh(sym)
        assert w.dtype == v.dtype == dtype
        sym64 = sym.astype(np.float64) / unit
        w64, v64 = w.astype(np.float64) / unit[..., 0], v.astype(np.float64)
        assert np.all(
            np.linalg.norm(sym64 @ v64 - v64 * w64[..., None, :], axis=(-2, -1)) <= 100 * e
        )
        assert np.all(np.abs(w64 - np.linalg.eigvalsh(sym64)) <= 100 * e)
        assert np.all(np.diff(w64, axis=-1) >= 0)

        r, s = sm.polar(a)
        r64, s64 = r.astype(np.float64), s.astype(np.float64) / unit
        assert np.all(np.linalg.norm(r64 @ s64 - a64 / unit, axis=(-2, -1)) <= 100 * e)
        assert np.all(np.linalg.norm(s64 - np.swapaxes(s64, -1, -2), axis=(-2, -1)) <= 100 * e)
        assert np.allclose(np.linalg.det(r64), 1, atol=100 * e)
        psd = unit_det(a64) >= 0
        assert np.all(np.linalg.eigvalsh(s64)[psd][:, 0] >= -100 * e)


def test_polar_agrees_with_scipy():
    scipy_linalg = pytest.importorskip("scipy.linalg")
    rng = np.random.default_rng(5)
    a = rng.standard_normal((50, 3, 3))
    a[np.linalg.det(a) < 0] *= -1  # scipy's unitary factor is a rotation only for det > 0
    r, s = sm.polar(a)
    for i in range(len(a)):
        ur, ps = scipy_linalg.polar(a[i], side="right")
        np.testing.assert_allclose(r[i], ur, atol=1e-12)
        np.testing.assert_allclose(s[i], ps, atol=1e-12)


matrices = st.sampled_from([2, 3]).flatmap(
    lambda n: hnp.arrays(
        np.float64,
        (n, n),
        elements=st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, width=64),
    )
)


@settings(max_examples=300, deadline=None)
@given(matrices, st.sampled_from(DTYPES), st.booleans())
def test_svd_random(a, dtype, rotations):
    # The contract is for matrices with a normal largest entry: all-subnormal input has
    # fewer significant bits than the dtype, and so do its singular values.
    assume(
        np.abs(a.astype(dtype)).max() == 0 or np.abs(a.astype(dtype)).max() >= np.finfo(dtype).tiny
    )
    check_svd(a, dtype, rotations)


@settings(max_examples=200, deadline=None)
@given(matrices)
def test_det_inv_random(a):
    d = sm.det(a)
    np.testing.assert_allclose(
        d, np.linalg.det(a), atol=1e-12 * max(1.0, np.abs(a).max()) ** a.shape[0]
    )
    if abs(np.linalg.det(a)) > 1e-6 * max(np.abs(a).max(), 1e-300) ** a.shape[0]:
        cond = np.linalg.cond(a)
        if cond < 1e8:
            np.testing.assert_allclose(sm.inv(a) @ a, np.eye(a.shape[0]), atol=1e-14 * cond * 10)


# ---- values policy ----------------------------------------------------------------------


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("n", [2, 3])
def test_non_finite_items_are_nan_and_isolated(dtype, n):
    rng = np.random.default_rng(1)
    a = rng.standard_normal((6, n, n)).astype(dtype)
    a[1, 0, 0] = np.nan
    a[3, n - 1, 1] = np.inf
    a[4, 1, 0] = -np.inf
    bad = np.array([False, True, False, True, True, False])
    for out in (*sm.svd(a), *sm.svd(a, rotations=True), *sm.polar(a), *sm.eigh(a)):
        assert np.all(np.isnan(out[bad]))
        assert np.all(np.isfinite(out[~bad]))
    good = sm.svd(a[~bad]).S
    np.testing.assert_array_equal(sm.svd(a).S[~bad], good)
    assert np.all(np.isnan(sm.det(a)[[1]]))
    assert np.all(np.isnan(sm.inv(a)[bad]))


def test_inv_names_first_singular_item():
    a = np.tile(np.eye(3), (2, 3, 1, 1))
    a[1, 1] = [[1, 2, 3], [2, 4, 6], [0, 0, 1]]
    a[1, 2] = 0
    with pytest.raises(np.linalg.LinAlgError, match=r"index \(1, 1\)"):
        sm.inv(a)
    with pytest.raises(np.linalg.LinAlgError, match=r"index \(\)"):
        sm.inv(np.zeros((2, 2)))


def test_inv_matches_numpy_and_handles_extreme_scales():
    rng = np.random.default_rng(2)
    a = rng.standard_normal((100, 3, 3))
    np.testing.assert_allclose(sm.inv(a), np.linalg.inv(a), rtol=1e-9, atol=1e-9)
    tiny = np.eye(2, dtype=np.float32) * np.float32(1e-30)
    np.testing.assert_allclose(sm.inv(tiny), np.eye(2) * 1e30, rtol=1e-6)


# ---- shapes and dtypes ------------------------------------------------------------------


def test_batch_shapes_and_dtypes():
    rng = np.random.default_rng(3)
    a = rng.standard_normal((4, 5, 3, 3))
    u, s, vh = sm.svd(a)
    assert u.shape == (4, 5, 3, 3) and s.shape == (4, 5, 3) and vh.shape == (4, 5, 3, 3)
    assert sm.det(a).shape == (4, 5)
    assert sm.svd(a[0, 0]).S.shape == (3,)
    assert sm.svd(a.astype(np.float32)).S.dtype == np.float32
    ints = np.array([[2, 0], [0, 3]])
    assert sm.svd(ints).S.dtype == np.float64
    assert sm.eigh(ints.astype(np.float16)).eigenvalues.dtype == np.float64
    empty = sm.svd(np.zeros((0, 2, 2)))
    assert empty.U.shape == (0, 2, 2) and empty.S.shape == (0, 2)
    # Results unpack like tuples and carry names.
    _w, v = sm.eigh(a)
    assert sm.eigh(a).eigenvectors.shape == v.shape
    _r, st_ = sm.polar(a)
    assert sm.polar(a).stretch.shape == st_.shape


def test_non_contiguous_input():
    rng = np.random.default_rng(4)
    big = rng.standard_normal((10, 6, 6))
    view = big[::2, 1:4, ::2]  # (5, 3, 3), strided
    assert not view.flags.c_contiguous
    np.testing.assert_array_equal(sm.svd(view).S, sm.svd(np.ascontiguousarray(view)).S)
    np.testing.assert_allclose(sm.svd(view).S, np.linalg.svd(view, compute_uv=False), rtol=1e-13)
    fortran = np.asfortranarray(big[0, :3, :3])
    np.testing.assert_allclose(sm.det(fortran), np.linalg.det(fortran), rtol=1e-13)


@pytest.mark.parametrize("dtype", DTYPES)
def test_out_arrays_receive_the_results(dtype):
    rng = np.random.default_rng(5)
    for n in (2, 3):
        a = rng.standard_normal((4, 3, n, n)).astype(dtype)
        cases = [
            (sm.svd, {"rotations": True}, [(4, 3, n, n), (4, 3, n), (4, 3, n, n)]),
            (sm.eigh, {}, [(4, 3, n), (4, 3, n, n)]),
            (sm.polar, {}, [(4, 3, n, n), (4, 3, n, n)]),
        ]
        for f, kw, shapes in cases:
            fresh = f(a, **kw)
            # Stale contents (NaN) must all be overwritten, and twice gives the same.
            out = tuple(np.full(s, np.nan, dtype) for s in shapes)
            for _ in range(2):
                got = f(a, **kw, out=out)
                assert type(got) is type(fresh)
                assert all(g is o for g, o in zip(got, out))
                for g, r in zip(got, fresh):
                    np.testing.assert_array_equal(g, r)
    # Integers are computed in float64, so out is float64 too.
    ints = np.array([[2, 0], [0, 3]])
    got = sm.polar(ints, out=(np.empty((2, 2)), np.empty((2, 2))))
    np.testing.assert_array_equal(got.stretch, [[2.0, 0.0], [0.0, 3.0]])


def test_bad_out_arrays_raise_and_write_nothing():
    a = np.random.default_rng(6).standard_normal((5, 3, 3))
    good = np.zeros((5, 3, 3))
    readonly = np.zeros((5, 3, 3))
    readonly.flags.writeable = False
    strided = np.zeros((5, 3, 6))[..., ::2]
    cases = [
        ((good,), TypeError, "tuple of 2 arrays"),
        ([good, good.copy()], TypeError, "tuple of 2 arrays"),
        ((good, [[0.0]]), TypeError, r"out\[1\] must be a NumPy array"),
        ((good, good.astype(np.float32)), TypeError, r"out\[1\] must have dtype float64"),
        ((good, np.zeros((5, 3))), ValueError, r"out\[1\] must have shape \(5, 3, 3\)"),
        ((good, strided), ValueError, r"out\[1\] must be C-contiguous"),
        ((good, readonly), ValueError, r"out\[1\] is read-only"),
        ((good, good), ValueError, r"out\[1\] overlaps"),
        ((a, good), ValueError, r"out\[0\] overlaps the input"),
    ]
    before = a.copy()
    for out, exc, pattern in cases:
        with pytest.raises(exc, match=pattern):
            sm.polar(a, out=out)
        assert not good.any()
        np.testing.assert_array_equal(a, before)


def test_core_refuses_bad_out_arrays():
    """The binding checks again what the Python layer checks: it must never write into the
    wrong place, whoever calls it."""
    from shapematch import _core

    a = np.random.default_rng(7).standard_normal((5, 3, 3))
    with pytest.raises(ValueError, match=r"out\[1\] must have shape \[5, 3\]"):
        _core.svd(a, False, (np.zeros((5, 3, 3)), np.zeros((5, 2)), np.zeros((5, 3, 3))))
    with pytest.raises(TypeError, match=r"out\[0\] must be a NumPy array of the input's dtype"):
        _core.polar(a, (np.zeros((5, 3, 3), np.float32), np.zeros((5, 3, 3))))
    with pytest.raises(ValueError, match=r"out\[0\] overlaps the input"):
        _core.polar(a, (a, np.zeros((5, 3, 3))))
    with pytest.raises(ValueError, match="out must be a tuple of 2 arrays"):
        _core.eigh(a, (np.zeros((5, 3)),))


@pytest.mark.parametrize(
    "bad, exc, pattern",
    [
        (np.zeros((3, 2)), ValueError, r"a must have shape .*\(3, 2\)"),
        (np.zeros((4, 4)), ValueError, r"got shape \(4, 4\)"),
        (np.zeros(3), ValueError, r"got shape \(3,\)"),
        (np.zeros((2, 2), dtype=complex), TypeError, "complex"),
        (np.array([["a", "b"], ["c", "d"]]), TypeError, "dtype"),
    ],
)
def test_bad_input_raises(bad, exc, pattern):
    for f in (sm.svd, sm.eigh, sm.polar, sm.det, sm.inv):
        with pytest.raises(exc, match=pattern):
            f(bad)


def test_seed_regressions():
    # The seed's 2x2 SVD returns unsorted singular values for diag(1, 3) ...
    np.testing.assert_array_equal(sm.svd(np.diag([1.0, 3.0])).S, [3.0, 1.0])
    # ... divides by zero on a zero column ...
    u, s, _vh = sm.svd(np.array([[1.0, 0.0], [2.0, 0.0]]))
    assert np.all(np.isfinite(u))
    np.testing.assert_allclose(s, [np.sqrt(5), 0], atol=1e-15)
    # ... and lets a reflection pass for a rotation.
    r, _ = sm.polar(np.diag([1.0, -1.0]))
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_threads_and_simd_controls():
    before = sm.num_threads()
    sm.set_num_threads(1)
    assert sm.num_threads() == 1
    a = np.random.default_rng(8).standard_normal((20_000, 3, 3)).astype(np.float32)
    one = sm.svd(a).S
    sm.set_num_threads(before)
    np.testing.assert_array_equal(sm.svd(a).S, one)
    for bad in (0, 1025):
        with pytest.raises(ValueError, match="from 1 to 1024"):
            sm.set_num_threads(bad)
    assert sm.simd_level() in ("avx512", "avx2", "baseline")


@pytest.mark.parametrize("level", ["baseline", "avx2"])
def test_lower_simd_levels_give_identical_results(level):
    import subprocess
    import sys

    code = (
        "import numpy as np, shapematch as sm;"
        "a = np.random.default_rng(3).standard_normal((5000, 3, 3)).astype(np.float32);"
        "r = sm.svd(a); p = sm.polar(a.astype(np.float64));"
        "print(sm.simd_level(), (r.S.tobytes() + r.U.tobytes() + p.rotation.tobytes()).hex())"
    )
    env = {**__import__("os").environ, "SHAPEMATCH_SIMD": level, "SHAPEMATCH_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    got_level, digest = out.stdout.split()
    # The level is capped, never raised: a CPU without AVX2 runs the baseline either way.
    assert got_level == level or (got_level == "baseline" and sm.simd_level() == "baseline")
    a = np.random.default_rng(3).standard_normal((5000, 3, 3)).astype(np.float32)
    r, p = sm.svd(a), sm.polar(a.astype(np.float64))
    assert (r.S.tobytes() + r.U.tobytes() + p.rotation.tobytes()).hex() == digest
