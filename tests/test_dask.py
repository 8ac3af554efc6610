"""shapematch.dask: the same answers as in memory, on a real cluster, at bounded memory."""

from __future__ import annotations

import inspect
import json
import os
import pickle
import re
import subprocess
import sys

import numpy as np
import pytest

import shapematch as sm

da = pytest.importorskip("dask.array")
smd = pytest.importorskip("shapematch.dask")

ATOMS = 214


def trajectory(rng, frames, dtype=np.float64):
    ref = rng.standard_normal((ATOMS, 3)) * 10
    rots = sm.polar(rng.standard_normal((frames, 3, 3))).rotation
    traj = ref @ np.swapaxes(rots, 1, 2) + rng.standard_normal((frames, 1, 3))
    traj += 0.1 * rng.standard_normal(traj.shape)
    return ref.astype(dtype), traj.astype(dtype)


@pytest.mark.parametrize("chunks", [13, 50, 100, 7])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_same_as_in_memory(chunks, dtype):
    rng = np.random.default_rng(chunks)
    ref, traj = trajectory(rng, 100, dtype)
    lazy = da.from_array(traj, chunks=(chunks, ATOMS, 3))
    r = smd.rmsd(lazy, ref)
    assert r.shape == (100,) and r.dtype == dtype
    np.testing.assert_array_equal(r.compute(), sm.rmsd(traj, ref))
    fit, eager = smd.align(lazy, ref, scale=True), sm.align(traj, ref, scale=True)
    for name in ("rotation", "translation", "scale", "rmsd", "rank"):
        got, want = getattr(fit, name), getattr(eager, name)
        assert got.shape == want.shape and got.dtype == want.dtype, name
        np.testing.assert_array_equal(got.compute(), want)
    back = smd.align(ref, lazy)  # the reverse broadcast
    np.testing.assert_array_equal(back.rotation.compute(), sm.align(ref, traj).rotation)
    both = smd.rmsd(lazy, da.from_array(traj[::-1].copy(), chunks=(chunks * 2, ATOMS, 3)))
    np.testing.assert_array_equal(both.compute(), sm.rmsd(traj, traj[::-1]))
    mats = da.from_array(rng.standard_normal((100, 3, 3)).astype(dtype), chunks=(chunks, 3, 3))
    for lazy_out, eager_out in zip(
        smd.svd(mats, rotations=True), sm.svd(mats.compute(), rotations=True)
    ):
        np.testing.assert_array_equal(lazy_out.compute(), eager_out)
    for lazy_out, eager_out in zip(smd.polar(mats), sm.polar(mats.compute())):
        np.testing.assert_array_equal(lazy_out.compute(), eager_out)


def test_lazy_readers(tmp_path):
    zarr = pytest.importorskip("zarr")
    rng = np.random.default_rng(1)
    ref, traj = trajectory(rng, 60)
    np.save(tmp_path / "t.npy", traj)
    z = zarr.open(
        str(tmp_path / "t.zarr"),
        mode="w",
        shape=traj.shape,
        chunks=(25, ATOMS, 3),
        dtype=traj.dtype,
    )
    z[:] = traj
    expect = sm.rmsd(traj, ref)
    np.testing.assert_array_equal(
        smd.rmsd(smd.from_npy(str(tmp_path / "t.npy"), chunk=16), ref).compute(), expect
    )
    lazy = smd.from_zarr(str(tmp_path / "t.zarr"))
    assert lazy.chunks[0] == (25, 25, 10)
    np.testing.assert_array_equal(smd.rmsd(lazy, ref).compute(), expect)
    h5py = pytest.importorskip("h5py")
    with h5py.File(tmp_path / "t.h5", "w") as f:
        f["coords"] = traj
    np.testing.assert_array_equal(
        smd.rmsd(smd.from_hdf5(str(tmp_path / "t.h5"), "coords", chunk=32), ref).compute(), expect
    )


def test_errors():
    with pytest.raises(TypeError, match="dask array"):
        smd.rmsd(np.zeros((4, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"\(B, 2, 2\) or \(B, 3, 3\)"):
        smd.svd(da.zeros((4, 4, 4)))
    bad = da.from_array(np.full((5, 4, 3), np.nan), chunks=2)
    with pytest.raises(ValueError, match="NaN"):
        smd.rmsd(bad, np.zeros((4, 3))).compute()


def test_nan_is_reported_at_its_global_index():
    traj = np.zeros((2000, 4, 3))
    traj[:] = np.arange(12.0).reshape(4, 3)
    traj[1003, 2, 1] = np.nan
    lazy = da.from_array(traj, chunks=(1000, 4, 3))
    for fn in (smd.rmsd, lambda a, b: smd.align(a, b).rmsd):
        with pytest.raises(ValueError, match=r"source\[1003, 2\]"):
            fn(lazy, traj[0]).compute()


def test_more_batch_axes_keep_their_lazy_shape():
    rng = np.random.default_rng(3)
    ref = rng.standard_normal((5, 3))
    batch = rng.standard_normal((2, 6, 5, 3))
    lazy = da.from_array(batch, chunks=(1, 3, 5, 3))
    r = smd.rmsd(lazy, ref)
    assert r.shape == (2, 6) and r.compute().shape == (2, 6)
    np.testing.assert_allclose(r.compute(), sm.rmsd(batch, ref), rtol=1e-12)
    fit = smd.align(lazy, ref)
    assert fit.rotation.shape == (2, 6, 3, 3) and fit.rank.shape == (2, 6)
    np.testing.assert_allclose(fit.rotation.compute(), sm.align(batch, ref).rotation, atol=1e-12)


def test_zero_size_and_zero_chunk(tmp_path):
    u, s, vh = smd.svd(da.zeros((0, 3, 3), chunks=(4, 3, 3)))
    assert vh.compute().shape == (0, 3, 3)
    assert u.compute().shape == (0, 3, 3) and s.compute().shape == (0, 3)
    r, p = smd.polar(da.zeros((0, 2, 2), chunks=(4, 2, 2)))
    assert r.compute().shape == p.compute().shape == (0, 2, 2)
    np.save(tmp_path / "a.npy", np.zeros((3, 4, 3)))
    with pytest.raises(ValueError, match="chunk must be a positive"):
        smd.from_npy(str(tmp_path / "a.npy"), chunk=0)


def _write_store(path, frames, chunk, seed=0):
    """A float32 (frames, ATOMS, 3) Zarr store written chunk by chunk (never whole in memory)."""
    zarr = pytest.importorskip("zarr")
    z = zarr.open(
        str(path), mode="w", shape=(frames, ATOMS, 3), chunks=(chunk, ATOMS, 3), dtype=np.float32
    )
    rng = np.random.default_rng(seed)
    for start in range(0, frames, chunk):
        n = min(chunk, frames - start)
        z[start : start + n] = rng.standard_normal((n, ATOMS, 3)).astype(np.float32)
    return z


def peak_memory_on_cluster(path, frames, chunk):
    """Per-frame RMSD of a Zarr store on a LocalCluster of 2 worker processes; returns the
    result and each worker's peak anonymous memory (RssAnon sampled every 10 ms) above its
    value before the run."""
    distributed = pytest.importorskip("distributed")

    def rss_anon():
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("RssAnon:"):
                    return int(line.split()[1]) * 1024
        return 0

    def start(dask_worker):
        import threading
        import time

        state = {"base": rss_anon(), "peak": 0, "stop": False}

        def loop():
            while not state["stop"]:
                state["peak"] = max(state["peak"], rss_anon())
                time.sleep(0.01)

        dask_worker._sm_memory = state
        threading.Thread(target=loop, daemon=True).start()

    def stop(dask_worker):
        state = dask_worker._sm_memory
        state["stop"] = True
        return state["peak"] - state["base"]

    ref = np.zeros((ATOMS, 3), dtype=np.float32)
    ref[:, 0] = np.arange(ATOMS)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, memory_limit=0
    ) as cluster:
        with distributed.Client(cluster) as client:
            client.run(start)
            result = smd.rmsd(smd.from_zarr(str(path)), ref).compute()
            peaks = list(client.run(stop).values())
    return result, peaks


def test_local_cluster_bounded_memory(tmp_path):
    # 100,000 frames x 214 atoms x 3 x float32 = 257 MB of input, in chunks of 25.7 MB.
    frames, chunk = 100_000, 10_000
    z = _write_store(tmp_path / "big.zarr", frames, chunk)
    result, peaks = peak_memory_on_cluster(tmp_path / "big.zarr", frames, chunk)
    assert result.shape == (frames,)
    ref = np.zeros((ATOMS, 3), dtype=np.float32)
    ref[:, 0] = np.arange(ATOMS)
    for start in (0, 55_000, 90_000):
        np.testing.assert_array_equal(
            result[start : start + 500], sm.rmsd(z[start : start + 500], ref)
        )
    chunk_bytes = chunk * ATOMS * 3 * 4
    assert max(peaks) <= 6 * chunk_bytes, f"peak RssAnon {max(peaks) / 1e6:.0f} MB per worker"


@pytest.mark.skipif(not os.environ.get("SHAPEMATCH_SLOW"), reason="make test-slow only")
def test_local_cluster_bounded_memory_2gb(tmp_path):
    frames, chunk = 800_000, 10_000  # 2.05 GB of input
    _write_store(tmp_path / "big.zarr", frames, chunk)
    result, peaks = peak_memory_on_cluster(tmp_path / "big.zarr", frames, chunk)
    assert result.shape == (frames,)
    assert max(peaks) <= 6 * chunk * ATOMS * 3 * 4, f"peak RssAnon {max(peaks) / 1e6:.0f} MB"


def test_cli_rmsd_dask(tmp_path):
    pytest.importorskip("zarr")
    rng = np.random.default_rng(3)
    ref, traj = trajectory(rng, 300, np.float32)
    _write_store(tmp_path / "t.zarr", 300, 64)
    import zarr

    zarr.open(str(tmp_path / "t.zarr"), mode="r+")[:] = traj
    ref_path = tmp_path / "ref.npy"
    np.save(ref_path, ref)
    out = tmp_path / "r.csv"
    cmd = [
        sys.executable,
        "-m",
        "shapematch",
        "rmsd",
        str(ref_path),
        str(tmp_path / "t.zarr"),
        "--dask",
        "-o",
        str(out),
    ]
    p = subprocess.run(cmd, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    rows = out.read_text().splitlines()
    assert rows[0] == "frame,source,rmsd" and len(rows) == 301
    values = np.array([float(r.split(",")[-1]) for r in rows[1:]])
    np.testing.assert_allclose(values, sm.rmsd(traj, ref), rtol=1e-6)
    bad = subprocess.run(
        [*cmd[:-2], "--scheduler", "tcp://127.0.0.1:1"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "Traceback" not in bad.stderr


# --- outputs never overlap inputs -------------------------------------------------------

#: Parameters naming a place: a function of shapematch.dask with one reads or writes there.
PLACE = re.compile(r"store|path|file|url|out|dest", re.IGNORECASE)

#: The public functions that only read the place they are given.
READERS = {"from_npy", "from_zarr", "from_hdf5"}

#: Every public function that writes to a place: a call writing ``a`` to ``store``.
WRITERS = {
    "rmsd_matrix": lambda a, store: smd.rmsd_matrix(a, chunk=4, store=store, overwrite=True),
}


def _place_taking():
    """The public functions of shapematch.dask with a parameter naming a place."""
    found = set()
    for name in smd.__all__:
        obj = getattr(smd, name)
        if inspect.isfunction(obj) and any(map(PLACE.search, inspect.signature(obj).parameters)):
            found.add(name)
    return found


def test_every_writing_function_is_in_the_overlap_table():
    # A new function taking a store or path must be listed as a reader or get its rows.
    assert _place_taking() == READERS | set(WRITERS)


def _inputs(tmp_path, frames):
    """Lazy inputs reading ``frames`` from a file or store of their own folder, with the
    file or store's path."""
    zarr = pytest.importorskip("zarr")
    h5py = pytest.importorskip("h5py")
    folder = tmp_path / "in"
    folder.mkdir()
    da.from_array(frames, chunks=(5, *frames.shape[1:])).to_zarr(str(folder / "t.zarr"))
    group = zarr.open_group(str(folder / "g.zarr"), mode="w")
    group.create_array("frames", shape=frames.shape, dtype=frames.dtype)[:] = frames
    np.save(folder / "t.npy", frames)
    with h5py.File(folder / "t.h5", "w") as f:
        f["frames"] = frames
    return {
        "zarr": (smd.from_zarr(str(folder / "t.zarr")), folder / "t.zarr"),
        "zarr, inlined and rechunked": (
            da.from_zarr(str(folder / "t.zarr"), inline_array=True).rechunk((7, -1, -1)),
            folder / "t.zarr",
        ),
        "zarr component": (smd.from_zarr(str(folder / "g.zarr"), "frames"), folder / "g.zarr"),
        "npy": (smd.from_npy(str(folder / "t.npy"), chunk=6), folder / "t.npy"),
        "hdf5": (smd.from_hdf5(str(folder / "t.h5"), "frames", chunk=6), folder / "t.h5"),
        "zarr.Array": (zarr.open_array(str(folder / "t.zarr")), folder / "t.zarr"),
    }


#: Where an overlapping output goes, given the input's path.
OVERLAPS = {
    "the same store": lambda p: p,
    "a store inside it": lambda p: p / "m.zarr",
    "one it is inside": lambda p: p.parent,
    "the same through a symlink": lambda p: _link(p, p.parent.parent / f"link-{p.name}"),
    "inside its folder through a symlink": lambda p: (
        _link(p.parent, p.parent.parent / "ln") / p.name
    ),
}


def _link(target, link):
    if not link.exists():
        link.symlink_to(target)
    return link


def _snapshot(folder):
    return {p: p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("writer", sorted(WRITERS))
def test_output_overlapping_an_input_is_refused(tmp_path, writer):
    frames = np.random.default_rng(7).standard_normal((37, 11, 3))
    before = None
    for kind, (lazy, path) in _inputs(tmp_path, frames).items():
        before = before or _snapshot(tmp_path / "in")
        for how, place in OVERLAPS.items():
            with pytest.raises(ValueError, match="would overwrite the frames"):
                WRITERS[writer](lazy, str(place(path)))
            assert _snapshot(tmp_path / "in") == before, f"{kind}, {how}"
    # Beside the inputs it writes, and the values are those in memory.
    out = WRITERS[writer](smd.from_zarr(str(tmp_path / "in" / "t.zarr")), str(tmp_path / "m.zarr"))
    np.testing.assert_array_equal(out.compute(), sm.rmsd_matrix(frames, condensed=False))
    assert _snapshot(tmp_path / "in") == before


def test_the_reported_overwrite_of_the_input_store(tmp_path):
    frames = np.random.default_rng(0).standard_normal((37, 11, 3))
    store = str(tmp_path / "in.zarr")
    da.from_array(frames, chunks=(5, 11, 3)).to_zarr(store)
    with pytest.raises(ValueError, match="is the input"):
        smd.rmsd_matrix(smd.from_zarr(store), chunk=4, store=store, overwrite=True)
    np.testing.assert_array_equal(smd.from_zarr(store).compute(), frames)


def test_from_npy_reads_lazily(tmp_path):
    # da.from_array copies an array with a copy method into memory: a memory map would be
    # read whole, and pickled whole to each distributed worker.
    frames = np.random.default_rng(2).standard_normal((500, 20, 3))
    np.save(tmp_path / "t.npy", frames)
    lazy = smd.from_npy(str(tmp_path / "t.npy"), chunk=64)
    graph = pickle.dumps(dict(lazy.__dask_graph__()))
    assert len(graph) < frames.nbytes / 20
    np.testing.assert_array_equal(lazy.compute(), frames)


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "shapematch", *map(str, args)], capture_output=True, text=True
    )


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_cli_rmsd_dask_gives_the_same_bits_as_in_memory(tmp_path, dtype):
    ref, traj = trajectory(np.random.default_rng(5), 300, dtype)
    np.save(tmp_path / "ref.npy", ref)
    np.save(tmp_path / "t.npy", traj)
    runs = [
        _cli("rmsd", tmp_path / "ref.npy", tmp_path / "t.npy", "--json", *extra)
        for extra in ([], ["--dask"])
    ]
    for p in runs:
        assert p.returncode == 0, p.stderr
    eager, lazy = ([f["rmsd"] for f in json.loads(p.stdout)["frames"]] for p in runs)
    assert eager == lazy  # JSON holds each float's shortest round-trip repr: equal bits
    # Both are float64 computations on the exactly widened coordinates.
    want = sm.rmsd(traj.astype(np.float64), ref.astype(np.float64))
    np.testing.assert_array_equal(np.array(lazy), want)


def test_cli_rmsd_dask_names_what_frames_must_be(tmp_path):
    ref = np.random.default_rng(0).standard_normal((214, 3))
    np.save(tmp_path / "ref.npy", ref)
    np.save(tmp_path / "flat.npy", ref)
    p = _cli("rmsd", tmp_path / "ref.npy", tmp_path / "flat.npy", "--dask")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "has shape (214, 3): --dask FRAMES must be (frames, atoms, dim)" in p.stderr


def test_rmsd_matrix_chunk_at_its_bounds(tmp_path):
    frames = np.random.default_rng(4).standard_normal((9, 6, 3))
    want = sm.rmsd_matrix(frames, condensed=False)
    for bad in (0, -1, 2.0, "4"):
        with pytest.raises(ValueError, match="chunk must be a positive"):
            smd.rmsd_matrix(frames, chunk=bad, store=str(tmp_path / "x.zarr"))
    assert not (tmp_path / "x.zarr").exists()
    # 1 (one task per pair), the frame count (documented largest: one block) and beyond it.
    for k, chunk in enumerate((1, 9, 10, 2**62)):
        out = smd.rmsd_matrix(frames, chunk=chunk, store=str(tmp_path / f"m{k}.zarr"))
        assert out.chunks[0][0] == min(chunk, 9)
        np.testing.assert_array_equal(out.compute(), want)
