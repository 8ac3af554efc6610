"""Simulator throughput on a scene the size of Müller et al. 2005's teaser.

The paper's teaser has 145 objects, 24,618 points and 1,728 clusters in quadratic mode
(0.12 ms per object per frame on a 2005 Pentium 4, about 17 ms a frame). Here: 145 boxes of
5x5x7 particles (25,375 points) with 12 overlapping grid clusters each (1,740 clusters),
quadratic mode, gravity; stepped by shapematch with and without particle contacts, and by
the vectorised NumPy reference step of ``tests/sim_reference.py`` (no Python loop over
particles or clusters) on the same scene. Prints steps per second, particle-cluster updates
per second and the ratio. Run: ``python benchmarks/bench_sim.py [--steps N]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from shapematch.sim import Body, World

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from sim_reference import ReferenceWorld

H = 1 / 60


def bodies() -> list[Body]:
    out = []
    for k in range(145):
        box = Body.from_box(
            (0.0, 0.0, 0.0), (0.4, 0.4, 0.6), 0.1, mode="quadratic", beta=0.5, stiffness=0.5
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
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
        results.append(
            (
                f"shapematch{' + contacts' if contacts else ''}",
                rate(lambda w=w: w.step(H), args.steps),
            )
        )
    ref = ReferenceWorld(3, (0.0, -9.81, 0.0))
    for b in scene:
        ref.add(b.positions, None, None, b.clusters, "quadratic", 0.5, 0.5)
    results.append(("numpy reference", rate(lambda: ref.step(H), max(5, args.steps // 20))))
    base = results[0][1]
    print(f"{'':<26}{'steps/s':>10}{'ms/step':>10}{'updates/s':>14}{'vs numpy':>10}")
    for name, r in results:
        print(
            f"{name:<26}{r:>10.1f}{1e3 / r:>10.2f}{members * r:>14.3g}{r / results[-1][1]:>9.1f}x"
        )
    print(f"\nper object per frame: {1e3 / base / len(scene):.4f} ms (paper: 0.12 ms, 2005 P4)")


if __name__ == "__main__":
    main()
