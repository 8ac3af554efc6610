"""sm.rmsd_matrix against an independent float64 NumPy Kabsch, scipy's pdist conventions, the
issue's float32 bound, its exact diagonal and symmetry, and its errors."""

from __future__ import annotations

import os
import resource
import subprocess
import sys

import numpy as np
import pytest
from scipy.cluster.hierarchy import linkage
from scipy.spatial.distance import pdist, squareform

import shapematch as sm
from reference import rotation, umeyama


def _frames(count, n, d, dtype, seed=0, offset=0.0, noise=0.3):
    """Noisy, rotated, shifted copies of one shape (so the RMSDs are spread and small)."""
    rng = np.random.default_rng(seed)
    base = rng.standard_normal((n, d)) * 3.0
    out = []
    for _ in range(count):
        x = base + noise * rng.uniform(0.1, 1.0) * rng.standard_normal((n, d))
        out.append(x @ rotation(d, rng).T + offset + rng.uniform(-1, 1, d))
    return np.array(out).reshape(count, n, d).astype(dtype)


def _reference(a, b=None, w=None):
    """The float64 square matrix M[i, j] = rmsd(b[j] onto a[i]) by NumPy's SVD."""
    a = np.asarray(a, dtype=np.float64)
    b = a if b is None else np.asarray(b, dtype=np.float64)
    return np.array([[umeyama(y, x, w)[3] for y in b] for x in a])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("d", [2, 3])
def test_against_numpy_kabsch(dtype, d):
    a = _frames(9, 11, d, dtype, seed=d)
    b = _frames(4, 11, d, dtype, seed=10 + d)
    tol = 1e-5 if dtype == np.float32 else 1e-12
    want = _reference(a)
    square = sm.rmsd_matrix(a, condensed=False)
    assert square.dtype == dtype
    np.testing.assert_allclose(square, want, rtol=tol, atol=tol)
    block = sm.rmsd_matrix(a, b)
    assert block.shape == (9, 4) and block.dtype == dtype
    np.testing.assert_allclose(block, _reference(a, b), rtol=tol, atol=tol)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_weights_and_atoms(dtype):
    a = _frames(7, 12, 3, dtype, seed=3)
    idx = np.array([11, 0, 4, 5, 7, 2])
    w = np.random.default_rng(4).uniform(0.2, 3.0, len(idx))
    got = sm.rmsd_matrix(a, weights=w, atoms=idx, condensed=False)
    want = _reference(a[:, idx], w=w)
    tol = 1e-5 if dtype == np.float32 else 1e-12
    np.testing.assert_allclose(got, want, rtol=tol, atol=tol)
    mask = np.zeros(12, dtype=bool)
    mask[idx] = True
    # A mask keeps the atoms in their own order: the same pairs, the same RMSDs.
    by_mask = sm.rmsd_matrix(a, weights=w[np.argsort(idx)], atoms=mask, condensed=False)
    np.testing.assert_allclose(by_mask, want, rtol=tol, atol=tol)


def test_pdist_order_squareform_and_linkage():
    a = _frames(8, 10, 3, np.float64, seed=5)
    flat = a.reshape(len(a), -1)
    # pdist's own order, with the optimal-superposition RMSD as its metric.
    want = pdist(flat, lambda x, y: umeyama(y.reshape(10, 3), x.reshape(10, 3))[3])
    got = sm.rmsd_matrix(a)
    assert got.shape == want.shape == (28,)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    square = squareform(got)
    np.testing.assert_array_equal(square, sm.rmsd_matrix(a, condensed=False))
    np.testing.assert_array_equal(squareform(square), got)
    z = linkage(got, method="average")
    assert z.shape == (7, 4)
    np.testing.assert_allclose(z, linkage(want, method="average"), rtol=1e-10)


@pytest.mark.parametrize("count", [0, 1, 2])
def test_few_frames(count):
    a = _frames(count, 5, 3, np.float32)
    assert sm.rmsd_matrix(a).shape == (count * (count - 1) // 2,)
    square = sm.rmsd_matrix(a, condensed=False)
    assert square.shape == (count, count) and (np.diag(square) == 0).all()
    if count == 2:
        assert square[0, 1] == square[1, 0] == sm.rmsd_matrix(a)[0] > 0


def test_float32_bound_within_1000_angstrom():
    """The issue's bound: |error| ≤ 1e-4 Å + 1e-5 × rmsd against float64, for float32
    coordinates within 1,000 Å of the origin: protein-sized sets (214 atoms, ~15 Å across)
    from tiny to large deviations, near the origin and at its far edge."""
    rng = np.random.default_rng(6)
    for offset, noise in [(0.0, 1.0), (990.0, 1.0), (990.0, 1e-3), (500.0, 0.05), (-700, 3.0)]:
        a = _frames(12, 214, 3, np.float32, seed=int(rng.integers(1 << 30)), noise=noise)
        a = (a + offset / np.sqrt(3)).astype(np.float32)
        assert np.abs(a).max() < 1000
        want = _reference(a)
        got = sm.rmsd_matrix(a, condensed=False).astype(np.float64)
        err = np.abs(got - want)
        assert (err <= 1e-4 + 1e-5 * want).all(), (offset, noise, err.max())


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_diagonal_zero_and_exact_symmetry(dtype):
    a = _frames(10, 30, 3, dtype, seed=7, offset=200.0)
    a[6] = a[2]  # identical frames: exactly 0 there too
    m = sm.rmsd_matrix(a, condensed=False)
    assert (np.diag(m) == 0).all()
    assert (m == m.T).all()
    assert m[2, 6] == 0 and (m[~np.eye(10, dtype=bool)] > 0).sum() == 88


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_rows_of_any_length_agree_bit_for_bit(dtype):
    """A pair's bits do not depend on the rows or blocks it is computed with (float32's
    tiles, float64's batched rows of any length)."""
    a = _frames(6, 40, 3, dtype, seed=8, offset=300.0)
    m = sm.rmsd_matrix(a, condensed=False)
    for i in range(6):
        for j in range(i + 1, 6):
            assert sm.rmsd_matrix(a[[i, j]])[0] == m[i, j]
    np.testing.assert_array_equal(sm.rmsd_matrix(a[:3], a[3:]), m[:3, 3:])


def test_out():
    a = _frames(5, 6, 3, np.float32, seed=9)
    out = np.full(10, np.nan, dtype=np.float32)
    got = sm.rmsd_matrix(a, out=out)
    assert got is out
    np.testing.assert_array_equal(out, sm.rmsd_matrix(a))
    square = np.full((5, 5), np.nan, dtype=np.float32, order="F")
    sm.rmsd_matrix(a, condensed=False, out=square)
    np.testing.assert_array_equal(square, squareform(out))
    with pytest.raises(ValueError, match=r"out must have shape \(10,\), got \(5, 5\)"):
        sm.rmsd_matrix(a, out=square)
    with pytest.raises(TypeError, match="out must have dtype float32, got float64"):
        sm.rmsd_matrix(a, out=np.zeros(10))
    with pytest.raises(TypeError, match="out must be a NumPy array"):
        sm.rmsd_matrix(a, out=[0.0] * 10)
    ro = np.zeros(10, dtype=np.float32)
    ro.flags.writeable = False
    with pytest.raises(ValueError, match="out is read-only"):
        sm.rmsd_matrix(a, out=ro)
    buf = np.zeros((5, 6, 3), dtype=np.float32)
    buf[:] = a
    with pytest.raises(ValueError, match="out overlaps an input"):
        sm.rmsd_matrix(buf, out=buf.reshape(-1)[:10])


def test_errors():
    a = _frames(6, 7, 3, np.float64, seed=10)
    bad = a.copy()
    bad[4, 2, 1] = np.nan
    with pytest.raises(ValueError, match=r"a\[4\] \(frame 4, atom 2\) is NaN or infinite"):
        sm.rmsd_matrix(bad)
    with pytest.raises(ValueError, match=r"b\[4\] \(frame 4, atom 2\) is NaN or infinite"):
        sm.rmsd_matrix(a, np.where(np.isnan(bad), np.inf, bad))
    # An unselected atom's NaN does not matter; a selected one is named by its own index.
    assert sm.rmsd_matrix(bad, atoms=[0, 1, 3]).shape == (15,)
    with pytest.raises(ValueError, match=r"a\[4\] \(frame 4, atom 2\)"):
        sm.rmsd_matrix(bad, atoms=[0, 2])
    with pytest.raises(ValueError, match="condensed=True needs b=None"):
        sm.rmsd_matrix(a, a, condensed=True)
    with pytest.raises(ValueError, match=r"a must have shape \(frames, n, 2\|3\)"):
        sm.rmsd_matrix(a[0])
    with pytest.raises(ValueError, match="same atoms and dimension"):
        sm.rmsd_matrix(a, a[:, :5])
    with pytest.raises(ValueError, match=r"weights must have shape \(3,\)"):
        sm.rmsd_matrix(a, atoms=[0, 1, 2], weights=np.ones(7))
    with pytest.raises(ValueError, match=r"weights\[1\] is negative"):
        sm.rmsd_matrix(a, weights=[1, -1, 1, 1, 1, 1, 1])
    with pytest.raises(ValueError, match="all zero"):
        sm.rmsd_matrix(a, weights=np.zeros(7))
    with pytest.raises(ValueError, match="names an atom more than once"):
        sm.rmsd_matrix(a, atoms=[1, 1])
    for empty in ([], np.array([], dtype=int), np.zeros(7, dtype=bool)):
        with pytest.raises(ValueError, match="atoms selects no atoms"):
            sm.rmsd_matrix(a, atoms=empty)
    with pytest.raises(TypeError, match="condensed must be a bool"):
        sm.rmsd_matrix(a, condensed="yes")


def test_mixed_dtypes_give_float64():
    a = _frames(4, 6, 3, np.float32, seed=11)
    m = sm.rmsd_matrix(a, a.astype(np.float64))
    assert m.dtype == np.float64
    np.testing.assert_array_equal(m, sm.rmsd_matrix(a.astype(np.float64), a.astype(np.float64)))


def test_dask_store_bit_identical(tmp_path):
    smd = pytest.importorskip("shapematch.dask")
    da = pytest.importorskip("dask.array")
    a = _frames(47, 30, 3, np.float32, seed=12, offset=400.0)
    a[30] = a[3]
    w = np.random.default_rng(13).uniform(0.5, 2.0, 20)
    atoms = np.arange(0, 30, 3)[::-1]
    for chunk, lazy_chunk in [(10, 7), (16, 47), (47, 5), (100, 47)]:
        lazy = da.from_array(a, chunks=(lazy_chunk, 30, 3))
        path = str(tmp_path / f"m{chunk}.zarr")
        m = smd.rmsd_matrix(lazy, chunk=chunk, store=path)
        assert m.shape == (47, 47) and m.dtype == np.float32
        assert m.chunks[0][0] == min(chunk, 47)
        np.testing.assert_array_equal(m.compute(), sm.rmsd_matrix(a, condensed=False))
    sel = smd.rmsd_matrix(
        a.astype(np.float64), chunk=9, store=str(tmp_path / "w.zarr"), weights=w[:10], atoms=atoms
    )
    want = sm.rmsd_matrix(a.astype(np.float64), weights=w[:10], atoms=atoms, condensed=False)
    assert sel.dtype == np.float64
    np.testing.assert_array_equal(sel.compute(), want)


def test_dask_on_a_local_cluster(tmp_path):
    smd = pytest.importorskip("shapematch.dask")
    distributed = pytest.importorskip("distributed")
    zarr = pytest.importorskip("zarr")
    a = _frames(60, 214, 3, np.float32, seed=14, offset=50.0)
    frames = zarr.create_array(
        str(tmp_path / "f.zarr"), shape=a.shape, chunks=(16, 214, 3), dtype=a.dtype
    )
    frames[:] = a
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        with distributed.Client(cluster):
            m = smd.rmsd_matrix(
                smd.from_zarr(str(tmp_path / "f.zarr")), chunk=16, store=str(tmp_path / "m.zarr")
            )
    stored = zarr.open_array(str(tmp_path / "m.zarr"), mode="r")
    assert stored.chunks == (16, 16)
    np.testing.assert_array_equal(stored[:], sm.rmsd_matrix(a, condensed=False))
    assert m.shape == (60, 60)


def test_dask_errors(tmp_path):
    smd = pytest.importorskip("shapematch.dask")
    a = _frames(20, 8, 3, np.float64, seed=15)
    a[13, 5, 0] = np.inf
    store = str(tmp_path / "m.zarr")
    with pytest.raises(ValueError, match=r"a\[13\] \(frame 13, atom 5\) is NaN or infinite"):
        smd.rmsd_matrix(a, chunk=4, store=store)
    with pytest.raises(ValueError, match=r"a\[13\] \(frame 13, atom 5\)"):
        smd.rmsd_matrix(a, chunk=4, store=store, atoms=[5, 6])
    a[13, 5, 0] = 0.0
    smd.rmsd_matrix(a, chunk=4, store=store)
    with pytest.raises(ValueError, match="already holds Zarr data; overwrite=True replaces it"):
        smd.rmsd_matrix(a, chunk=4, store=store)
    smd.rmsd_matrix(a[:5], chunk=4, store=store, overwrite=True)
    with pytest.raises(ValueError, match="chunk must be a positive"):
        smd.rmsd_matrix(a, chunk=0, store=store)
    with pytest.raises(ValueError, match=r"a must have shape \(frames, n, 2\|3\)"):
        smd.rmsd_matrix(a[0], chunk=4, store=store)
    with pytest.raises(ValueError, match=r"weights must have shape \(8,\)"):
        smd.rmsd_matrix(a, chunk=4, store=store, weights=[1.0], overwrite=True)


def _cli(*args, ok=True):
    from click.testing import CliRunner

    from shapematch.cli import main

    result = CliRunner().invoke(main, [str(a) for a in args])
    if ok:
        assert result.exit_code == 0, result.output
    else:
        assert result.exit_code == 2, result.output
        assert len(result.stderr.splitlines()) == 1, result.stderr
        assert "Traceback" not in result.output
    return result


def test_cli_npy_and_zarr(tmp_path):
    zarr = pytest.importorskip("zarr")
    a = _frames(30, 12, 3, np.float32, seed=16, offset=20.0)
    np.save(tmp_path / "a.npy", a[:18])
    np.save(tmp_path / "b.npy", a[18:])
    inputs = (tmp_path / "a.npy", tmp_path / "b.npy")
    result = _cli("rmsd-matrix", *inputs, "-o", tmp_path / "m.npy")
    assert "30 frames of 12 atoms, 435 pairs" in result.stderr
    square = np.load(tmp_path / "m.npy")
    assert square.dtype == np.float32
    np.testing.assert_array_equal(square, sm.rmsd_matrix(a, condensed=False))
    _cli("rmsd-matrix", *inputs, "--condensed", "-o", tmp_path / "c.npy")
    np.testing.assert_array_equal(np.load(tmp_path / "c.npy"), sm.rmsd_matrix(a))
    _cli("rmsd-matrix", *inputs, "--block", "8", "-o", tmp_path / "m.zarr")
    stored = zarr.open_array(str(tmp_path / "m.zarr"), mode="r")
    assert stored.chunks == (8, 8)
    np.testing.assert_array_equal(stored[:], square)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "a.npy",
        "b.npy",
        "c.npy",
        "m.npy",
        "m.zarr",
    ]


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_cli_trajectory_through_mdanalysis(tmp_path):
    pytest.importorskip("MDAnalysis")
    import MDAnalysis as mda
    from MDAnalysis.analysis import rms
    from MDAnalysisTests.datafiles import DCD, PSF

    out = tmp_path / "m.npy"
    _cli("rmsd-matrix", DCD, "--top", PSF, "--select", "name CA", "-o", out)
    m = np.load(out)
    _cli("rmsd-matrix", DCD, "--top", PSF, "--select", "name CA", "--chunk", "7", "-o", out)
    np.testing.assert_array_equal(np.load(out), m)  # frames read 7 at a time: the same
    u = mda.Universe(PSF, DCD)
    ca = u.select_atoms("name CA")
    pos = np.stack([ca.positions.copy() for _ in u.trajectory]).astype(np.float64)
    assert m.shape == (len(pos), len(pos))
    # MDAnalysis's own RMSD of a few pairs (its QCP in float64).
    for i, j in [(0, 1), (0, 97), (40, 41), (10, 70)]:
        want = rms.rmsd(pos[j], pos[i], center=True, superposition=True)
        assert abs(m[i, j] - want) <= 1e-4 + 1e-5 * want


def test_cli_errors(tmp_path):
    a = _frames(6, 5, 3, np.float64, seed=17)
    np.save(tmp_path / "a.npy", a)
    np.save(tmp_path / "short.npy", a[:, :4])
    bad = a.copy()
    bad[3, 1, 2] = np.nan
    np.save(tmp_path / "bad.npy", bad)
    (tmp_path / "m.zarr").mkdir()
    a_npy = tmp_path / "a.npy"
    for args, pattern in [
        ((a_npy, "-o", tmp_path / "m.csv"), "goes to a .npy file or a .zarr store"),
        ((a_npy, "-o", tmp_path / "m.zarr"), "exists; a store is never replaced"),
        ((a_npy, "--condensed", "-o", tmp_path / "n.zarr"), "--condensed writes .npy"),
        ((a_npy, "-o", a_npy), "would overwrite the input"),
        ((a_npy, tmp_path / "short.npy", "-o", tmp_path / "m.npy"), "has frames of 4 atoms"),
        ((tmp_path / "bad.npy", "-o", tmp_path / "m.npy"), "bad.npy:[3, 1]: coordinate is NaN"),
        ((tmp_path / "bad.npy", "-o", tmp_path / "n.zarr"), "bad.npy:[3, 1]: coordinate is NaN"),
        ((tmp_path / "none.npy", "-o", tmp_path / "m.npy"), "no such file"),
        ((a_npy, "--chunk", "4", "-o", tmp_path / "m.npy"), "--chunk sets how MDAnalysis reads"),
    ]:
        result = _cli("rmsd-matrix", *args, ok=False)
        assert pattern in result.stderr, (args, result.stderr)
    # Nothing written, no temporaries left behind.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npy", "bad.npy", "m.zarr", "short.npy"]


def test_tiled_bands_layouts_and_progress_agree():
    """More frames than one band of the tiled kernel: the square, condensed and block forms
    give the same bits, the progress callback counts every pair once, and ordinary frames
    take no two-pass fallback; a Fortran-ordered or strided ``out`` gets the same values."""
    from shapematch import _core
    from shapematch._rmsd_matrix import compute

    count = 301  # more than one band of the kernel's rows (256)
    a = _frames(count, 9, 3, np.float32, seed=21, offset=80.0)
    before = _core.pair_fallbacks()
    seen = []
    square = compute(a, None, None, None, False, None, progress=seen.append)
    assert sum(seen) == count * (count - 1) // 2 and len(seen) >= 2
    assert _core.pair_fallbacks() == before
    assert (square == square.T).all() and (np.diag(square) == 0).all()
    np.testing.assert_array_equal(sm.rmsd_matrix(a), squareform(square, checks=False))
    np.testing.assert_array_equal(sm.rmsd_matrix(a[:100], a[100:]), square[:100, 100:])
    want = _reference(a[::37])
    np.testing.assert_allclose(square[::37, ::37], want, rtol=1e-5, atol=1e-5)
    fortran = np.zeros((count, count), dtype=np.float32, order="F")
    sm.rmsd_matrix(a, condensed=False, out=fortran)
    np.testing.assert_array_equal(fortran, square)
    strided = np.zeros(count * (count - 1), dtype=np.float32)[::2]
    sm.rmsd_matrix(a, out=strided)
    np.testing.assert_array_equal(strided, squareform(square, checks=False))


def test_tiled_collinear_and_planar_frames():
    """Collinear frames (a double root of QCP's polynomial) take the two-pass way and agree
    with it; planar ones stay within the float32 bound."""
    from shapematch import _core

    rng = np.random.default_rng(22)
    t = np.linspace(-3, 3, 20)[:, None]
    lines = np.stack([t * rng.standard_normal(3) + 10 for _ in range(6)]).astype(np.float32)
    before = _core.pair_fallbacks()
    got = sm.rmsd_matrix(lines, condensed=False)
    assert _core.pair_fallbacks() - before >= 15
    for i in range(6):
        for j in range(i + 1, 6):
            assert got[i, j] == sm.rmsd(lines[j], lines[i])
    planar = _frames(8, 40, 3, np.float64, seed=23)
    planar[..., 2] = 0.0
    planar = planar.astype(np.float32)
    np.testing.assert_allclose(
        sm.rmsd_matrix(planar, condensed=False), _reference(planar), rtol=1e-5, atol=1e-5
    )


def test_tiled_progress_callback_errors_propagate():
    """An exception raised by the progress callback (a Ctrl-C in the CLI is one) stops the
    kernel after its band and reaches the caller as it was raised."""
    from shapematch._rmsd_matrix import compute

    a = _frames(300, 5, 3, np.float32, seed=24)
    calls = []

    def stop(pairs):
        calls.append(pairs)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        compute(a, None, None, None, None, None, progress=stop)
    assert len(calls) == 1


def _limited(limit_bytes):
    """A preexec_fn capping the child's address space (what ``ulimit -v`` does)."""

    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (limit_bytes, limit_bytes))

    return cap


@pytest.mark.parametrize(
    ("out", "extra", "says"),
    [
        ("m.npy", [], "needs 40 GB in memory, more than is available; -o M.zarr writes it"),
        ("m.zarr", ["--block", "100000"], "--block 100000: rmsd_matrix: out of memory"),
    ],
)
def test_cli_beyond_memory_is_one_line(tmp_path, out, extra, says):
    """100,000 frames (a 40 GB float32 matrix) under a 3 GB address space: exit 2, one
    line saying what it needs, nothing written."""
    pytest.importorskip("zarr")
    frames = np.random.default_rng(30).standard_normal((100_000, 4, 3)).astype(np.float32)
    np.save(tmp_path / "big.npy", frames)
    cmd = [sys.executable, "-m", "shapematch", "rmsd-matrix", "big.npy", "-o", out, *extra]
    # Few malloc arenas and BLAS threads: on a machine of many cores their reserved address
    # space alone would fill the limit before the command starts.
    env = {**os.environ, "MALLOC_ARENA_MAX": "2", "OPENBLAS_NUM_THREADS": "1"}
    env.update(OMP_NUM_THREADS="1", SHAPEMATCH_NUM_THREADS="2")
    p = subprocess.run(
        cmd, cwd=tmp_path, env=env, capture_output=True, text=True, preexec_fn=_limited(3 << 30)
    )
    assert p.returncode == 2, p.stderr
    assert len(p.stderr.splitlines()) == 1 and "Traceback" not in p.stderr
    assert says in p.stderr
    assert sorted(x.name for x in tmp_path.iterdir()) == ["big.npy"]


def test_output_in_a_subfolder_of_an_input_folder(tmp_path):
    """A new file inside a folder given as input overwrites nothing (the folder is then
    refused for what it is); an existing file of it is refused."""
    np.save(tmp_path / "a.npy", _frames(4, 5, 3, np.float64, seed=31))
    sub = tmp_path / "sub"
    sub.mkdir()
    cmd = [sys.executable, "-m", "shapematch", "rmsd-matrix", "..", "-o", "x.npy"]
    p = subprocess.run(cmd, cwd=sub, capture_output=True, text=True)
    assert p.returncode == 2 and "would overwrite" not in p.stderr, p.stderr
    assert "unknown format" in p.stderr and not (sub / "x.npy").exists()
    (sub / "x.npy").write_bytes(b"mine")
    p = subprocess.run(cmd, cwd=sub, capture_output=True, text=True)
    assert p.returncode == 2 and "would overwrite the input .." in p.stderr, p.stderr
    assert (sub / "x.npy").read_bytes() == b"mine"


def range_classes(dtype, d, seed=40):
    """(label, frames) over tests/test_ranges.py's numeric classes: four exact 5-bit-grid
    frames (one a quarter turn of another: RMSD 0) at offsets 2⁰ to 2⁴⁰ (2¹⁶ in float32)
    times their spread, and at scales over the dtype's range."""
    ranges = pytest.importorskip("test_ranges")  # needs mpmath for its exact reference
    rng = np.random.default_rng(seed + d)
    base = ranges.grid_points(rng, 10, d)
    shapes = np.stack(
        [base, base @ ranges.quarter_turn(d).T, ranges.grid_points(rng, 10, d), base[::-1]]
    )
    offsets = np.array([[1.0, -1.0, 0.5], [-0.5, 1.0, 1.0], [1.0, 1.0, -1.0], [0.5, 0.5, 1.0]])
    for k in range(0, ranges.MAX_OFFSET_EXP[dtype] + 1, 8):
        frames = shapes + 2.0**k * offsets[:, None, :d]
        assert np.array_equal(frames.astype(dtype).astype(np.float64), frames)
        yield f"offset 2^{k}", frames.astype(dtype)
    for k in ranges.SCALE_EXPS[dtype]:
        yield f"scale 2^{k}", (shapes * 2.0**k).astype(dtype)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("d", [2, 3])
def test_numeric_classes_against_the_exact_reference(dtype, d):
    """Every pair within the guarantee of sm.rmsd, |rmsd − exact| <= 100 ε ρ, against
    test_ranges.py's exact (rational, 60-digit) fit; square, condensed and block agree."""
    ranges = pytest.importorskip("test_ranges")
    eps = ranges.EPS[dtype]
    for label, frames in range_classes(dtype, d):
        square = sm.rmsd_matrix(frames, condensed=False)
        assert square.dtype == dtype and np.isfinite(square).all(), label
        np.testing.assert_array_equal(sm.rmsd_matrix(frames), squareform(square, checks=False))
        np.testing.assert_array_equal(sm.rmsd_matrix(frames[:2], frames[2:]), square[:2, 2:])
        for i in range(len(frames)):
            for j in range(i + 1, len(frames)):
                fit = ranges.exact_fit(frames[j], frames[i], None, scale=False)
                exact, rho = fit[3], fit[5]
                err = abs(float(square[i, j]) - exact)
                assert err <= ranges.BOUND * eps * rho, (
                    f"{label} ({i}, {j}): {err / (eps * rho):.3g} ε·ρ"
                )


@pytest.mark.parametrize("block", [0, 1, 4, 5, 10**12])
def test_cli_block_at_its_bounds(tmp_path, block):
    """--block at 0 (refused), 1 (a task per pair), the frame count (documented largest:
    one block) and beyond it (the same one block)."""
    pytest.importorskip("zarr")
    a = _frames(4, 5, 3, np.float64, seed=32)
    np.save(tmp_path / "a.npy", a)
    out = tmp_path / "m.zarr"
    if block == 0:
        result = _cli("rmsd-matrix", tmp_path / "a.npy", "-o", out, "--block", 0, ok=False)
        assert "--block" in result.stderr and not out.exists()
        return
    _cli("rmsd-matrix", tmp_path / "a.npy", "-o", out, "--block", block)
    import zarr

    z = zarr.open_array(str(out), mode="r")
    assert z.chunks == (min(block, 4),) * 2
    np.testing.assert_array_equal(z[:], sm.rmsd_matrix(a, condensed=False))
