"""The values policy (docs/reference/values.md), row by row, and no panic reaching Python."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

import shapematch as sm

FLOATS = [np.float32, np.float64]


@pytest.mark.parametrize("dtype", FLOATS)
@pytest.mark.parametrize("n", [2, 3])
def test_non_finite_items_give_nan_in_every_decomposition(dtype, n):
    good = np.eye(n, dtype=dtype) * 2
    for bad_value in (np.nan, np.inf, -np.inf):
        bad = good.copy()
        bad[0, 0] = bad_value  # on the diagonal, which eigh reads too
        a = np.stack([good, bad, good])
        d = sm.det(a)
        assert np.isnan(d[1]) and np.all(d[[0, 2]] == 2.0**n)
        for result in (sm.svd(a), sm.svd(a, rotations=True), sm.eigh(a), sm.polar(a)):
            for x in result:
                assert np.isnan(x[1]).all()
                assert np.isfinite(x[[0, 2]]).all()
        assert np.isnan(sm.inv(a)[1]).all()


@pytest.mark.parametrize("dtype", FLOATS)
def test_eigh_ignores_the_upper_triangle(dtype):
    a = np.array([[2.0, np.nan, np.inf], [1.0, 3.0, -np.inf], [0.5, 0.25, 1.0]], dtype=dtype)
    lower = np.tril(a.astype(np.float64)) + np.tril(a.astype(np.float64), -1).T
    w = sm.eigh(a).eigenvalues
    np.testing.assert_allclose(
        w, np.linalg.eigvalsh(lower), rtol=1e-5 if dtype == np.float32 else 1e-12
    )


@pytest.mark.parametrize("dtype", FLOATS)
@pytest.mark.parametrize("d", [2, 3])
def test_zero_size_batches_give_empty_results(dtype, d):
    src = np.zeros((0, 5, d), dtype=dtype)
    ref = np.ones((5, d), dtype=dtype)
    for s, t in ((src, ref), (ref, src), (src, src), (np.zeros((2, 0, 5, d), dtype=dtype), ref)):
        batch = np.broadcast_shapes(s.shape[:-2], t.shape[:-2])
        fit = sm.align(s, t, scale=True)
        shapes = [(*batch, d, d), (*batch, d), batch, batch, batch]
        assert [f.shape for f in fit] == shapes
        assert [f.dtype for f in fit[:4]] == [np.dtype(dtype)] * 4 and fit.rank.dtype == np.int64
        r = sm.rmsd(s, t)
        assert r.shape == batch and r.dtype == dtype
        w = np.ones(5, dtype=dtype)
        assert sm.rmsd(s, t, weights=w, superpose=False).shape == batch
        aff = sm.align_affine(s, t)
        assert aff.matrix.shape == (*batch, d + 1, d + 1) and aff.rank.shape == batch
    for f in (sm.svd, sm.eigh, sm.polar):
        out = f(np.zeros((0, d, d), dtype=dtype))
        assert all(x.shape[0] == 0 for x in out)
    assert sm.det(np.zeros((0, d, d), dtype=dtype)).shape == (0,)


def test_zero_size_batches_in_dask():
    dask = pytest.importorskip("shapematch.dask")
    da = pytest.importorskip("dask.array")
    frames = da.zeros((0, 5, 3), chunks=(10, 5, 3))
    ref = np.ones((5, 3))
    fit = dask.align(frames, ref)
    assert fit.rotation.compute().shape == (0, 3, 3)
    assert dask.rmsd(frames, ref).compute().shape == (0,)


def test_core_errors_keep_their_own_message():
    with pytest.raises(ValueError, match="no points"):
        sm.align(np.zeros((2, 0, 3)), np.zeros((2, 0, 3)))
    with pytest.raises(ValueError, match="all zero"):
        sm.align(np.ones((4, 3)), np.ones((4, 3)), weights=np.zeros(4))
    with pytest.raises(ValueError, match="must be C-contiguous"):
        sm._core.align(np.zeros((1, 4, 3))[:, ::2], np.zeros((1, 2, 3)), None, False, False)
    with pytest.raises(ValueError, match="must be C-contiguous"):
        sm._core.svd(np.asfortranarray(np.zeros((2, 3, 3))), False)


BOOL_OPTIONS = [
    (sm.align, "scale"),
    (sm.align, "reflection"),
    (sm.rmsd, "superpose"),
]


@pytest.mark.parametrize(
    "f, option", BOOL_OPTIONS, ids=[f"{f.__name__}-{o}" for f, o in BOOL_OPTIONS]
)
def test_boolean_options(f, option):
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((2, 6, 3))
    for ok, as_bool in (
        (True, True),
        (False, False),
        (np.True_, True),
        (np.False_, False),
        (1, True),
        (0, False),
        (np.int64(1), True),
    ):
        want = f(a, b, **{option: as_bool})
        got = f(a, b, **{option: ok})
        as_tuple = lambda r: r if isinstance(r, tuple) else (r,)  # noqa: E731
        for x, y in zip(as_tuple(want), as_tuple(got)):
            np.testing.assert_array_equal(x, y)
    for bad in (2, -1, 1.0, "yes", None, [True]):
        with pytest.raises(TypeError, match=option):
            f(a, b, **{option: bad})


def test_boolean_options_of_svd_and_dask():
    m = np.eye(3)
    np.testing.assert_array_equal(sm.svd(m, rotations=1).S, sm.svd(m, rotations=True).S)
    with pytest.raises(TypeError, match="rotations"):
        sm.svd(m, rotations="no")
    dask = pytest.importorskip("shapematch.dask")
    da = pytest.importorskip("dask.array")
    frames = da.zeros((4, 5, 3), chunks=(2, 5, 3))
    for call in (
        lambda: dask.align(frames, np.ones((5, 3)), scale=2),
        lambda: dask.rmsd(frames, np.ones((5, 3)), superpose="x"),
        lambda: dask.svd(da.zeros((4, 3, 3)), rotations=None),
    ):
        with pytest.raises(TypeError):
            call()


def _run_limited(code: str) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter whose address space is limited to what it uses at the
    start plus ``headroom`` bytes (set by the code)."""
    prelude = textwrap.dedent(
        """
        import resource
        import numpy as np
        import shapematch as sm

        def limit(headroom):
            with open("/proc/self/status") as f:
                vm = next(int(l.split()[1]) * 1024 for l in f if l.startswith("VmSize"))
            resource.setrlimit(resource.RLIMIT_AS, (vm + headroom, vm + headroom))
        """
    )
    return subprocess.run(
        [sys.executable, "-c", prelude + textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS and /proc")
def test_thread_pool_failure_is_an_exception_and_keeps_the_pool():
    r = _run_limited(
        """
        sm.set_num_threads(2)
        before = sm.num_threads()
        a = np.random.default_rng(0).standard_normal((50_000, 3, 3))
        limit(1 << 30)
        try:
            sm.set_num_threads(1024)  # the cap: 1,024 stacks do not fit in 1 GiB
        except Exception as e:  # a BaseException such as PanicException would escape
            print("refused:", type(e).__name__, e)
        else:
            print("built")
        assert sm.num_threads() == before, sm.num_threads()
        assert np.isfinite(sm.svd(a).S).all()
        print("ok")
        """
    )
    assert r.returncode == 0, r.stderr
    assert "refused: RuntimeError could not start a pool of 1024 threads" in r.stdout, r.stdout
    assert r.stdout.strip().endswith("ok"), r.stdout


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS and /proc")
def test_huge_batches_raise_memory_error():
    r = _run_limited(
        """
        sm.set_num_threads(2)
        src = np.ones((3_000_000, 1, 3))
        mats = np.ones((1_000_000, 3, 3))
        limit(50 << 20)
        for name, call in [
            ("align", lambda: sm.align(src, src[0], scale=True)),
            ("rmsd", lambda: sm.rmsd(src, src[0])),
            ("affine", lambda: sm.align_affine(src, src[0])),
            ("svd", lambda: sm.svd(mats)),
            ("inv", lambda: sm.inv(mats)),
        ]:
            try:
                call()
            except MemoryError:
                print(name, "MemoryError")
        print("done")
        """
    )
    assert r.returncode == 0, r.stderr
    for name in ("align", "rmsd", "affine", "svd", "inv"):
        assert f"{name} MemoryError" in r.stdout, r.stdout
