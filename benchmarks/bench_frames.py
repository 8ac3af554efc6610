"""Per-frame RMSD of a trajectory against one reference: shapematch against mdtraj, in one run.

mdtraj's ``md.rmsd`` (QCP with SSE and OpenMP) is the MD community's fastest; with
``precentered=True`` it skips centring the frames (the caller has done it). shapematch's
``rmsd`` and ``align`` take the frames as they are. float32 frames in Å, random ones (a
reference of unit-variance coordinates 500 Å from the origin, frames of it with noise) and,
where MDAnalysisTests is installed, the adk CA trajectory (``adk_dims.dcd``, 98 frames × 214
atoms) tiled to 100,000 frames with noise. Prints ms per call, ns per atom per core, ratios
from the same run, each method's largest RMSD error against a float64 NumPy reference on
the first 2,000 frames, the fraction of frames that took the two-pass fallback, the time of
one read of the frames on the same threads (the floor under any pass over them) and, on the
large workloads, ``sm.superpose`` in place against a copy of the frames and mdtraj's
``Trajectory.superpose``. NumKong's batched ``kabsch`` (SIMD kernels, float64
accumulation; the reference as a broadcast view) is the second anchor, on the same frames and
on 10⁴ pairs × 100 points.
Run:
``python benchmarks/bench_frames.py [--threads 2]``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import shapematch as sm
from shapematch import _core


def best(f, *args, repeat: int = 5, **kwargs) -> float:
    f(*args, **kwargs)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f(*args, **kwargs)
        times.append(time.perf_counter() - t0)
    return min(times)


def reference_rmsd(frames: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """float64 NumPy Kabsch RMSD of every frame onto ``ref``."""
    x = frames.astype(np.float64)
    x -= x.mean(1, keepdims=True)
    r = ref.astype(np.float64) - ref.mean(0)
    h = np.swapaxes(x, 1, 2) @ r
    u, s, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    s[:, -1] *= d
    e0 = (x**2).sum((1, 2)) + (r**2).sum()
    return np.sqrt(np.maximum(e0 - 2 * s.sum(1), 0) / len(ref))


def read_once(frames: np.ndarray, threads: int) -> float:
    """Seconds for one read of every coordinate, split between the threads (NumPy's sum
    lets go of the GIL): the floor under any pass over the frames."""
    from concurrent.futures import ThreadPoolExecutor

    parts = np.array_split(frames.reshape(-1), threads)
    with ThreadPoolExecutor(threads) as pool:
        return best(lambda: list(pool.map(np.sum, parts)))


def workloads(rng):
    for frames, atoms in [(100_000, 214), (1_000, 17_443), (20_000, 1_000)]:
        ref = (500 + rng.standard_normal((atoms, 3))).astype(np.float32)
        yield f"random {frames:,} × {atoms:,}", ref, ref + rng.normal(0, 0.3, (frames, atoms, 3))
    try:
        import MDAnalysis as mda
        from MDAnalysisTests.datafiles import DCD, PSF
    except ImportError:
        return
    u = mda.Universe(PSF, DCD)
    ca = u.select_atoms("name CA")
    adk = np.stack([ca.positions.copy() for _ in u.trajectory]).astype(np.float32)
    tiled = np.resize(adk, (100_000, *adk.shape[1:]))
    yield "adk CA 100,000 × 214", adk[0], tiled + rng.normal(0, 0.1, tiled.shape)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    args = p.parse_args()
    sm.set_num_threads(args.threads)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    try:
        import mdtraj as md
    except ImportError:
        md = None
    try:
        import numkong as nk
    except ImportError:
        nk = None
    rng = np.random.default_rng(0)
    print(f"{args.threads} threads; times in ms (best of 5), ns per atom per core in brackets")
    for label, ref, frames in workloads(rng):
        frames = frames.astype(np.float32)
        b, n = frames.shape[:2]
        row = {}
        before = _core.frame_fallbacks()
        values = sm.rmsd(frames, ref)
        fallbacks = (_core.frame_fallbacks() - before) / b
        row["sm.rmsd"] = (best(sm.rmsd, frames, ref), values)
        row["sm.align"] = (best(sm.align, frames, ref), sm.align(frames, ref).rmsd)
        if md is not None:
            top = md.Topology()
            res = top.add_residue("ALA", top.add_chain())
            for _ in range(n):
                top.add_atom("CA", md.element.carbon, res)
            t = md.Trajectory(frames / 10, top)  # mdtraj works in nm
            r = md.Trajectory(ref[None] / 10, top)
            row["md.rmsd"] = (best(md.rmsd, t, r), 10 * md.rmsd(t, r))
            tc = md.Trajectory(frames / 10, top)
            tc.center_coordinates()
            rc = md.Trajectory(ref[None] / 10, top)
            rc.center_coordinates()
            pre = (
                best(md.rmsd, tc, rc, precentered=True),
                10 * md.rmsd(tc, rc, precentered=True),
            )
            row["md.rmsd precentered"] = pre
        if nk is not None:
            view = np.broadcast_to(ref, frames.shape)
            sec = best(nk.kabsch, frames, view)
            row["numkong.kabsch"] = (sec, np.asarray(nk.kabsch(frames, view).rmsd))
        if b * n >= 10**7:
            # Superposition in place: the fit, then every atom moved (one read and one write).
            buf = frames.copy()
            copy = best(np.copyto, buf, frames)
            sup = best(sm.superpose, buf, ref, out=buf)
            line = f"  superpose in place {sup * 1e3:.1f} ms, {sup / copy:.2f}x a copy"
            line += f" ({copy * 1e3:.1f} ms)"
            # Into another array: each group of frames fitted and moved while in cache.
            into = best(sm.superpose, frames, ref, out=np.empty_like(frames))
            line += f"; into another array {into * 1e3:.1f} ms, {into / copy:.2f}x"
            if md is not None:
                moved = md.Trajectory(frames / 10, top)
                line += f", mdtraj Trajectory.superpose {best(moved.superpose, r) * 1e3:.1f} ms"
            print(label, "\n" + line)
        exact = reference_rmsd(frames[:2000], ref)
        print(f"\n{label} float32 (fallbacks {fallbacks:.2%} of frames)")
        floor = read_once(frames, args.threads)
        rate = frames.nbytes / floor / 1e9
        print(f"  one read of the frames {floor * 1e3:.1f} ms ({rate:.1f} GB/s)")
        base = row["sm.rmsd"][0]
        for name, (sec, values) in row.items():
            per = sec * args.threads / (b * n) * 1e9
            err = np.abs(np.asarray(values[:2000], np.float64) - exact).max()
            print(
                f"  {name:22s} {sec * 1e3:8.1f} ms [{per:5.2f}]  {sec / base:5.2f}x sm.rmsd's time"
                f"  max error {err:.1e} Å"
            )
    if nk is not None:
        pairs(nk, rng, args.threads)


def pairs(nk, rng, threads: int) -> None:
    """10⁴ independent pairs × 100 points, float32: sm.align against NumKong's kabsch."""
    a = rng.standard_normal((10_000, 100, 3)).astype(np.float32)
    b = (a @ np.linalg.qr(rng.standard_normal((3, 3)))[0].T + 5).astype(np.float32)
    b += rng.normal(0, 0.01, b.shape).astype(np.float32)
    ours, theirs = best(sm.align, a, b), best(nk.kabsch, a, b)
    err = np.abs(sm.align(a, b).rmsd - np.asarray(nk.kabsch(a, b).rmsd)).max()
    print(f"\n10,000 pairs x 100 points float32, {threads} threads")
    print(f"  sm.align        {ours * 1e3:8.2f} ms  ({ours / 1e4 * 1e9:.0f} ns a pair)")
    print(f"  numkong.kabsch  {theirs * 1e3:8.2f} ms  {theirs / ours:5.2f}x sm.align's time")
    print(f"  largest difference between their RMSDs {err:.1e}")


if __name__ == "__main__":
    main()
