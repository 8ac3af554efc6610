"""Simulator throughput on a scene the size of Müller et al. 2005's teaser.

The paper's teaser has 145 objects, 24,618 points and 1,728 clusters in quadratic mode
(0.12 ms per object per frame on a 2005 Pentium 4, about 17 ms a frame). Here: 145 boxes of
5x5x7 particles (25,375 points) with 12 overlapping grid clusters each (1,740 clusters),
quadratic mode, gravity; stepped by shapematch with and without particle contacts (that row
counted after its first 25 steps, which push the boxes' first overlaps apart and are timed
apart), and by
the vectorised NumPy reference step of ``tests/sim_reference.py`` (no Python loop over
particles or clusters) on the same scene, and by the same step written as Taichi kernels on
its CPU backend (``peers/taichi_sim.py``: no energy budget, which shapematch's step keeps; its
positions checked against shapematch's after 20 steps, in each mode). Prints steps per
second, particle-cluster updates per second and the ratios.

A pile where contacts do work (``--pile``): the same boxes, stiffness 1, dropped in three
layers into a walled bin with friction; after 300 steps of settling (timed apart), each
measured step is timed alone and followed, untimed, by the share of particles within contact
distance of another body's (a k-d tree). The cost as the scene grows (``--scaling``): 2.5·10⁴,
2.5·10⁵ and 2.5·10⁶ particles as more teaser boxes, and as four large bodies with more
clusters (grid clusters of the same cell), contacts off and on; nanoseconds per
particle-cluster update, and the memory floor of a step: the bytes it must read and write
(per membership the rest shape's quadratic terms, weight and index, 88 B; per particle the
positions and velocities read and written and the mass, 104 B) at the rate of one parallel
NumPy read of that many bytes; beside the rows without contacts, the Taichi step's time and
its ratio to shapematch's.

Run: ``python benchmarks/bench_sim.py [--steps N] [--pile] [--scaling]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from bench_frames import read_once

import shapematch as sm
from shapematch.sim import Body, World

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent / "peers"))
from sim_reference import ReferenceWorld

H = 1 / 60
GRAVITY = (0.0, -9.81, 0.0)
#: Steps of the contacts row that resolve the boxes' first overlaps, timed apart.
FIRST_STEPS = 25


def bodies(mode: str = "quadratic", count: int = 145) -> list[Body]:
    out = []
    for k in range(count):
        box = Body.from_box(
            (0.0, 0.0, 0.0), (0.4, 0.4, 0.6), 0.1, mode=mode, beta=0.5, stiffness=0.5
        )
        # Packed side by side (0.05 apart), so that with contacts on every body is in the
        # broad phase and every particle is hashed each step.
        offset = (0.45 * (k % 12), 0.65 * (k // 12), 0.0)
        out.append(box.with_grid_clusters(0.25).moved(offset))
    return out


def rate(step, steps: int) -> float:
    step()  # warm-up
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return steps / (time.perf_counter() - t0)


def pile(steps: int) -> None:
    """Boxes dropped into a bin, measured once settled, with the share of particles in contact."""
    from scipy.spatial import cKDTree

    r = 0.04
    w = World(
        3,
        gravity=(0.0, -9.81, 0.0),
        ground=0.0,
        walls=((0.0, 0.0, 0.0), (4.7, 100.0, 4.0)),
        friction=0.5,
        contact_radius=r,
    )
    box = Body.from_box(
        (0.0, 0.0, 0.0), (0.4, 0.4, 0.6), 0.1, mode="quadratic", beta=0.5, stiffness=1.0
    ).with_grid_clusters(0.25)
    for k in range(145):
        layer, (i, j) = k // 60, divmod(k % 60, 6)
        shift = 0.1 if layer % 2 else 0.0
        w.add(box.moved((0.03 + 0.46 * i + shift, 0.02 + 0.5 * layer, 0.02 + 0.66 * j)))
    body = np.repeat(np.arange(145), len(box.positions))
    members = sum(len(c) for c in box.clusters) * 145

    def in_contact() -> float:
        x = w.positions
        pairs = cKDTree(x).query_pairs(2 * r, output_type="ndarray")
        cross = pairs[body[pairs[:, 0]] != body[pairs[:, 1]]]
        return len(np.unique(cross)) / len(x)

    t0 = time.perf_counter()
    w.step(H, 300)
    settle = (time.perf_counter() - t0) / 300
    times, shares = [], []
    for _ in range(steps):
        t0 = time.perf_counter()
        w.step(H)
        times.append(time.perf_counter() - t0)
        shares.append(in_contact())
    r_med = 1 / statistics.median(times)
    print(
        f"pile: 145 boxes (stiffness 1) in three layers in a walled bin, friction 0.5, "
        f"contact radius {r}\n  settling, 300 steps: {settle * 1e3:.2f} ms/step\n"
        f"  settled, {steps} steps: {r_med:.1f} steps/s ({1e3 / r_med:.2f} ms/step, median), "
        f"{members * r_med:.3g} updates/s; particles in contact "
        f"{min(shares):.1%} to {max(shares):.1%} (median {statistics.median(shares):.1%})"
    )


def scaling(steps: int) -> None:
    """ns per particle-cluster update and the memory floor, as the scene grows two ways."""
    box = Body.from_box(
        (0.0, 0.0, 0.0), (0.4, 0.4, 0.6), 0.1, mode="quadratic", beta=0.5, stiffness=0.5
    ).with_grid_clusters(0.25)
    try:
        import taichi_sim
    except ImportError:
        taichi_sim = None
    print(
        f"\n{'scene':<34}{'particles':>11}{'members':>11}{'contacts':>9}"
        f"{'ms/step':>10}{'ns/update':>11}{'floor ms':>10}{'x floor':>8}"
        + (f"{'taichi ms':>11}{'vs taichi':>10}" if taichi_sim else "")
    )
    for kind in ("boxes", "large"):
        for total in (25_000, 250_000, 2_500_000):
            if kind == "boxes":
                count = round(total / len(box.positions))
                side = int(np.ceil(np.sqrt(count)))
                bodies = [
                    box.moved((0.45 * (k % side), 0.65 * (k // side), 0.0)) for k in range(count)
                ]
                label = f"{count:,} teaser boxes"
            else:
                edge = round((total / 4) ** (1 / 3))  # particles along an edge
                big = Body.from_box(
                    (0.0, 0.0, 0.0),
                    (0.1 * (edge - 1),) * 3,
                    0.1,
                    mode="quadratic",
                    beta=0.5,
                    stiffness=0.5,
                ).with_grid_clusters(0.25)
                bodies = [big.moved((0.1 * edge * 1.05 * k, 0.0, 0.0)) for k in range(4)]
                label = f"4 bodies of {edge}^3 particles"
            points = sum(len(b.positions) for b in bodies)
            members = sum(len(c) for b in bodies for c in b.clusters)
            floor = read_once(np.ones((88 * members + 104 * points) // 8), 2)
            for contacts in (False, True):
                w = World(3, gravity=(0.0, -9.81, 0.0), contact_radius=0.04 if contacts else None)
                for b in bodies:
                    w.add(b)
                n = max(2, min(steps, round(2e8 / members)))
                sec = 1 / rate(lambda w=w: w.step(H), n)
                del w
                peer = ""
                if taichi_sim and not contacts:
                    world = taichi_sim.TaichiWorld(bodies, GRAVITY, sm.num_threads())
                    theirs = 1 / taichi_sim.rate(world, H, n)
                    peer = f"{theirs * 1e3:>11.2f}{theirs / sec:>9.2f}x"
                    del world
                print(
                    f"{label:<34}{points:>11,}{members:>11,}{'on' if contacts else 'off':>9}"
                    f"{sec * 1e3:>10.2f}{sec / members * 1e9:>11.2f}{floor * 1e3:>10.2f}"
                    f"{sec / floor:>8.1f}{peer}"
                )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--pile", action="store_true", help="the pile scene instead")
    parser.add_argument("--scaling", action="store_true", help="the scaling table instead")
    args = parser.parse_args()
    if args.pile:
        return pile(args.steps)
    if args.scaling:
        return scaling(args.steps)
    scene = bodies()
    points = sum(len(b.positions) for b in scene)
    clusters = sum(len(b.clusters) for b in scene)
    members = sum(len(c) for b in scene for c in b.clusters)
    print(
        f"scene: {len(scene)} objects, {points:,} points, {clusters:,} clusters "
        f"({members:,} particle-cluster memberships), quadratic mode, h = 1/60 s\n"
    )

    results = []
    for contacts in (False, True):
        w = World(3, gravity=(0.0, -9.81, 0.0), contact_radius=0.04 if contacts else None)
        for b in scene:
            w.add(b)
        if contacts:
            # The boxes start 5 cm apart, inside the contact distance of 8 cm: the first
            # steps push them apart (timed here, apart), and the rate is counted after them.
            t0 = time.perf_counter()
            w.step(H, FIRST_STEPS)
            first = (time.perf_counter() - t0) / FIRST_STEPS
        results.append(
            (
                f"shapematch{' + contacts' if contacts else ''}",
                rate(lambda w=w: w.step(H), args.steps),
            )
        )
    ref = ReferenceWorld(3, (0.0, -9.81, 0.0))
    for b in scene:
        ref.add(b.positions, None, None, b.clusters, "quadratic", 0.5, 0.5)
    peer = None
    try:
        import taichi_sim
    except ImportError:
        print("taichi is not installed: no Taichi row (pip install -r requirements-bench.txt)\n")
    else:
        world = taichi_sim.TaichiWorld(scene, GRAVITY, sm.num_threads())
        peer = taichi_sim.rate(world, H, args.steps)
        results.append(("taichi (no energy budget)", peer))
    results.append(("numpy reference", rate(lambda: ref.step(H), max(5, args.steps // 20))))
    base = results[0][1]
    print(
        f"{'':<26}{'steps/s':>10}{'ms/step':>10}{'updates/s':>14}{'vs numpy':>10}"
        f"{'vs taichi' if peer else '':>11}"
    )
    for name, r in results:
        print(
            f"{name:<26}{r:>10.1f}{1e3 / r:>10.2f}{members * r:>14.3g}{r / results[-1][1]:>9.1f}x"
            + (f"{r / peer:>10.2f}x" if peer else "")
        )
    if peer:
        devs = [
            f"{mode} {taichi_sim.max_deviation(bodies(mode, 20), GRAVITY, H, 20, 2):.1e} m"
            for mode in ("rigid", "linear", "quadratic")
        ]
        print(
            "\ntaichi against shapematch, largest position difference after 20 steps "
            f"(20 boxes): {', '.join(devs)}"
        )
    print(
        f"\nwith contacts, the first {FIRST_STEPS} steps (the boxes' first overlaps resolving), "
        f"not counted above: {first * 1e3:.2f} ms/step"
    )
    print(f"per object per frame: {1e3 / base / len(scene):.4f} ms (paper: 0.12 ms, 2005 P4)")


if __name__ == "__main__":
    main()
