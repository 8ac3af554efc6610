"""The all-vs-all RMSD matrix: ``sm.rmsd_matrix`` against mdtraj's loop, in one run.

The workload of issue 19: 5,000 frames × 214 atoms, float32 (12.5 M pairs): noisy, turned
and moved copies of one structure. mdtraj's documented recipe is the loop
``[md.rmsd(t, t, i, precentered=True) for i in range(n)]`` on centred coordinates, which
computes every ordered pair (n² of them, twice the unique pairs); it is timed on the first
``--peer-frames`` frames (default all) when mdtraj is installed. Prints each time, the pairs
per second (unique pairs for shapematch, those computed for mdtraj), the ratio of the
times, the worst difference between the two matrices, the pairs that took the two-pass
fallback, and shapematch's fraction of the arithmetic floor (9 multiply-adds per atom per
pair at the cores' peak of the fused multiply-adds the kernel uses, float64 ones for the
SIMD level: two FMA units each, at the clock /proc/cpuinfo reports).
Run: ``python benchmarks/bench_rmsd_matrix.py [--frames N] [--peer-frames M] [--repeat R]``.

``--dask N`` instead runs N frames through ``shapematch.dask.rmsd_matrix`` on a LocalCluster
of two single-thread worker processes, from a Zarr store of frames into a Zarr store of the
matrix (``--block`` frames a side), and prints the time and each worker's peak anonymous
memory (RssAnon, sampled every 10 ms) above its value before the run.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time

import numpy as np
from bench_svd import cpu_model, settle

import shapematch as sm

ATOMS = 214


def frames(count: int, rng: np.random.Generator) -> np.ndarray:
    base = rng.standard_normal((ATOMS, 3)) * 10
    turns = sm.polar(rng.standard_normal((count, 3, 3))).rotation
    noisy = base + rng.uniform(0.2, 2.0, (count, 1, 1)) * rng.standard_normal((count, ATOMS, 3))
    return (noisy @ np.swapaxes(turns, 1, 2) + rng.normal(0, 20, (count, 1, 3))).astype(np.float32)


def best(f, repeat: int) -> tuple[float, object]:
    settle()
    t_best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f()
        t_best = min(t_best, time.perf_counter() - t0)
    return t_best, out


def mdtraj_matrix(x: np.ndarray) -> np.ndarray:
    import mdtraj as md

    top = md.Topology()
    chain = top.add_chain()
    for _ in range(x.shape[1]):
        top.add_atom("CA", md.element.carbon, top.add_residue("ALA", chain))
    t = md.Trajectory(x.copy(), top)
    t.center_coordinates()
    return np.array([md.rmsd(t, t, i, precentered=True) for i in range(len(x))])


def floor_fraction(pairs_per_s: float) -> str:
    # The tiled kernel's multiply-adds are float64 ones, four to an AVX2 register.
    lanes = {"avx512": 8, "avx2": 4}.get(sm.simd_level(), 2)
    try:
        with open("/proc/cpuinfo") as f:
            mhz = max(float(line.split(":")[1]) for line in f if line.startswith("cpu MHz"))
    except (OSError, ValueError):
        return "unknown (no clock in /proc/cpuinfo)"
    cores = sm.num_threads()
    peak = cores * mhz * 1e6 * 2 * lanes
    return (
        f"{pairs_per_s * ATOMS * 9 / peak:.2%} of {peak / 1e9:.0f} G FMA/s "
        f"({cores} threads x {mhz:.0f} MHz x 2 x {lanes} lanes, {sm.simd_level()})"
    )


def _rss_anon() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("RssAnon:"):
                return int(line.split()[1]) * 1024
    return 0


def _watch(dask_worker) -> None:
    import threading

    state = {"base": _rss_anon(), "peak": 0, "stop": False}

    def loop() -> None:
        while not state["stop"]:
            state["peak"] = max(state["peak"], _rss_anon())
            time.sleep(0.01)

    dask_worker._sm_memory = state
    threading.Thread(target=loop, daemon=True).start()


def _peak(dask_worker) -> int:
    state = dask_worker._sm_memory
    state["stop"] = True
    return state["peak"] - state["base"]


def on_cluster(count: int, block: int) -> None:
    import distributed
    import zarr

    import shapematch.dask as smd

    folder = tempfile.mkdtemp(prefix="bench_rmsd_matrix.")
    try:
        x = frames(count, np.random.default_rng(0))
        z = zarr.create_array(
            f"{folder}/f.zarr", shape=x.shape, chunks=(block, ATOMS, 3), dtype=x.dtype
        )
        z[:] = x
        del x
        pairs = count * (count - 1) // 2
        print(f"{count:,} frames x {ATOMS} atoms, float32, blocks of {block}: {pairs:,} pairs")
        with (
            distributed.LocalCluster(
                n_workers=2,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                memory_limit=0,
            ) as cluster,
            distributed.Client(cluster) as client,
        ):
            client.run(_watch)
            t0 = time.perf_counter()
            smd.rmsd_matrix(
                smd.from_zarr(f"{folder}/f.zarr"), chunk=block, store=f"{folder}/m.zarr"
            )
            t = time.perf_counter() - t0
            peaks = list(client.run(_peak).values())
        print(f"  shapematch.dask.rmsd_matrix {t:9.2f} s  {pairs / t / 1e6:7.2f} M pairs/s")
        print(
            "  peak RssAnon per worker above its start: "
            + ", ".join(f"{p / 1e6:.0f} MB" for p in peaks)
            + f" (the square matrix in memory: {count * count * 4 / 1e6:,.0f} MB)"
        )
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=5_000)
    parser.add_argument("--peer-frames", type=int, default=None)
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--dask", type=int, metavar="N", default=None)
    parser.add_argument("--block", type=int, default=1000)
    args = parser.parse_args()
    if args.dask is not None:
        on_cluster(args.dask, args.block)
        return
    x = frames(args.frames, np.random.default_rng(0))
    n = len(x)
    print(f"CPU: {cpu_model()} ({os.cpu_count()} logical cores), SIMD {sm.simd_level()}")
    print(f"{n:,} frames x {ATOMS} atoms, float32: {n * (n - 1) // 2:,} pairs")
    before = sm._core.pair_fallbacks()
    t_sm, ours = best(lambda: sm.rmsd_matrix(x, condensed=False), args.repeat)
    fallbacks = sm._core.pair_fallbacks() - before
    pairs = n * (n - 1) // 2
    print(
        f"  {'shapematch.rmsd_matrix':<26}{t_sm:9.2f} s  {pairs / t_sm / 1e6:7.2f} M pairs/s"
        f"   {1.0:6.1f}x   ({fallbacks // args.repeat} two-pass pairs per run)"
    )
    print(f"  arithmetic floor: {floor_fraction(pairs / t_sm)}")
    try:
        import mdtraj  # noqa: F401
    except ImportError:
        print("  mdtraj not installed: pip install -r requirements-bench.txt")
        return
    m = args.peer_frames or n
    t_md, theirs = best(lambda: mdtraj_matrix(x[:m]), args.repeat)
    # Same subset: scale shapematch's time by the pairs (it is linear in them).
    t_sm_m = t_sm * (m * (m - 1)) / (n * (n - 1))
    err = float(np.abs(ours[:m, :m] - theirs).max())
    print(
        f"  {'mdtraj loop (' + f'{m:,} frames)':<26}{t_md:9.2f} s  {m * m / t_md / 1e6:7.2f} M "
        f"pairs/s   {t_md / t_sm_m:6.1f}x   (max |delta| {err:.1e})"
    )


if __name__ == "__main__":
    main()
