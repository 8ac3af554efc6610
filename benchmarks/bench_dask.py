"""Per-frame RMSD of a big trajectory from a Zarr store with shapematch.dask.

Writes (once, reused afterwards) a float32 Zarr store of FRAMES x 214 atoms (the alpha
carbons of a mid-sized protein) in chunks of 10,000 frames, then measures frames per second
for: the in-memory call on the loaded array, the threaded scheduler, and a
dask.distributed LocalCluster of 1 and of 2 single-threaded worker processes. Run:
``python benchmarks/bench_dask.py [--frames N] [--store PATH]``.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import numpy as np

import shapematch as sm
import shapematch.dask as smd

ATOMS = 214
CHUNK = 10_000


def make_store(path: Path, frames: int):
    import zarr

    if path.exists():
        z = zarr.open(str(path), mode="r")
        if z.shape == (frames, ATOMS, 3):
            return
    z = zarr.open(
        str(path), mode="w", shape=(frames, ATOMS, 3), chunks=(CHUNK, ATOMS, 3), dtype=np.float32
    )
    rng = np.random.default_rng(0)
    ref = rng.standard_normal((ATOMS, 3)).astype(np.float32) * 10
    for start in range(0, frames, CHUNK):
        n = min(CHUNK, frames - start)
        rots = sm.polar(rng.standard_normal((n, 3, 3))).rotation.astype(np.float32)
        z[start : start + n] = ref @ np.swapaxes(rots, 1, 2) + rng.standard_normal(
            (n, ATOMS, 3)
        ).astype(np.float32)


def timed(f) -> float:
    t0 = time.perf_counter()
    f()
    return time.perf_counter() - t0


def in_memory(lazy, ref) -> float:
    """Seconds for one in-memory call on the whole (loaded) array; loading not counted."""
    loaded = lazy.compute()
    return timed(lambda: sm.rmsd(loaded, ref))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--store", type=Path, default=Path("benchmarks/results/traj.zarr"))
    args = parser.parse_args()
    args.store.parent.mkdir(parents=True, exist_ok=True)
    make_store(args.store, args.frames)
    ref = np.zeros((ATOMS, 3), dtype=np.float32)
    ref[:, 0] = np.arange(ATOMS)
    lazy = smd.from_zarr(str(args.store))
    gb = lazy.nbytes / 1e9
    print(f"{args.frames:,} frames x {ATOMS} atoms, float32 ({gb:.2f} GB), chunks of {CHUNK:,}\n")
    rows = [("in memory (array loaded)", in_memory(lazy, ref))]
    rows.append(("dask, threads", timed(lambda: smd.rmsd(lazy, ref).compute(scheduler="threads"))))
    from distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(logging.ERROR)
    for workers in (1, 2):
        with (
            LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
            ) as cluster,
            Client(cluster) as client,
        ):
            client.run(lambda: None)
            rows.append(
                (
                    f"dask, {workers} worker process{'es' if workers > 1 else ''}",
                    timed(lambda: client.compute(smd.rmsd(lazy, ref)).result()),
                )
            )
    tasks = len(lazy.chunks[0])
    print(f"{'':<30}{'s':>8}{'frames/s':>14}{'ns/frame':>10}")
    for name, t in rows:
        print(f"{name:<30}{t:>8.2f}{args.frames / t:>14,.0f}{t / args.frames * 1e9:>10.0f}")
    print(
        f"\n{tasks} tasks; per-task cost on 2 workers: {rows[-1][1] / tasks * 2 * 1e3:.1f} ms "
        f"for {CHUNK:,} frames"
    )


if __name__ == "__main__":
    main()
