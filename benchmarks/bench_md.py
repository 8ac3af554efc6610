"""Superposing a trajectory end to end, file to file, through MDAnalysis's readers and
writers: shapematch (``shapematch.md.superposed_chunks``, the path of ``shapematch
superpose``) against MDAnalysis reading and writing the same frames without fitting (the
floor), and against MDAnalysis's ``AlignTraj``, in one run on the same files.

The trajectory is MDAnalysisTests' adenylate kinase (PSF/DCD, 3341 atoms, 98 frames)
repeated to ``--frames`` frames and written once as XTC and DCD; the fit is on the CA atoms.

    python benchmarks/bench_md.py [--frames 2940] [--repeat 5]

The three runs of a round follow each other, round after round, and each keeps its best
wall-clock and its best CPU time (this process's, all threads): on a shared machine the
CPU time moves less with the other jobs' load.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from pathlib import Path

import MDAnalysis as mda
from MDAnalysis.analysis import align
from MDAnalysisTests.datafiles import DCD, PSF

import shapematch.md as smd

warnings.simplefilter("ignore")


def best(fs, repeat: int) -> list[tuple[float, float]]:
    """The best (wall, CPU) seconds of each function, run in turn ``repeat`` times."""
    wall, cpu = [float("inf")] * len(fs), [float("inf")] * len(fs)
    for _ in range(repeat):
        for i, f in enumerate(fs):
            t, c = time.perf_counter(), time.process_time()
            f()
            wall[i] = min(wall[i], time.perf_counter() - t)
            cpu[i] = min(cpu[i], time.process_time() - c)
    return list(zip(wall, cpu))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2940)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    src = mda.Universe(PSF, DCD)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for ext in ("xtc", "dcd"):
            with mda.Writer(str(d / f"in.{ext}"), len(src.atoms)) as w:
                written = 0
                while written < args.frames:
                    for _ in src.trajectory[: args.frames - written]:
                        w.write(src.atoms)
                        written += 1
        ref = mda.Universe(PSF, DCD)
        print(f"{args.frames} frames of {len(src.atoms)} atoms, fit on CA; best of {args.repeat}")
        print(f"{'format':<6} {'read+write':>11} {'shapematch':>11} {'AlignTraj':>11} "
              f"{'sm/floor':>9} {'AlignTraj/sm':>13}   (wall; CPU)")  # fmt: skip
        for ext in ("xtc", "dcd"):
            path, out = str(d / f"in.{ext}"), str(d / f"out.{ext}")

            def floor(path: str = path, out: str = out) -> None:
                u = mda.Universe(PSF, path)
                with mda.Writer(out, len(u.atoms)) as w:
                    for _ in u.trajectory:
                        w.write(u.atoms)

            def ours(path: str = path, out: str = out) -> None:
                u = smd.load(path, top=PSF)
                ca = smd.select(u, "ca")
                target = ref.atoms.positions[smd.select(ref, "ca")]
                with mda.Writer(out, len(u.atoms)) as w:
                    for chunk in smd.superposed_chunks(u, target, ca):
                        smd.write_frames(w, chunk)

            def peer(path: str = path, out: str = out) -> None:
                u = mda.Universe(PSF, path)
                align.AlignTraj(u, ref, select=smd.ALIASES["ca"], filename=out).run()

            for kind, (t_floor, t_ours, t_peer) in zip(
                ("wall", "CPU"), zip(*best((floor, ours, peer), args.repeat))
            ):
                print(f"{ext:<6} {t_floor:>10.3f}s {t_ours:>10.3f}s {t_peer:>10.3f}s "
                      f"{t_ours / t_floor:>9.3f} {t_peer / t_ours:>13.2f}   {kind}")  # fmt: skip


if __name__ == "__main__":
    main()
