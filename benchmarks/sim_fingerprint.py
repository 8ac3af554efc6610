"""Fingerprints of simulated states, for changes to the simulator that must not change its
results: run it with two builds (``PYTHONPATH=BEFORE_DIR`` and ``PYTHONPATH=AFTER_DIR``, each a
folder holding a built ``shapematch`` package, as for ``compare_builds.py``) and compare the
lines. Each line is the SHA-256 of the positions and velocities after a fixed number of
steps of: every bundled scene (``shapematch simulate``'s), 20 boxes of ``bench_sim.py``'s
teaser scene in 3D quadratic mode, the same with contacts, and a 2D quadratic body with
grid clusters on the ground.

    python benchmarks/sim_fingerprint.py
"""

from __future__ import annotations

import hashlib

from bench_sim import H, bodies

from shapematch.scenes import SCENES
from shapematch.sim import Body, World


def fingerprint(world: World) -> str:
    data = world.positions.tobytes() + world.velocities.tobytes()
    return hashlib.sha256(data).hexdigest()[:16]


def main() -> None:
    for name, make in SCENES.items():
        scene = make()
        for i in range(120):
            if scene.action is not None:
                scene.action(scene.world, i)
            scene.world.step(scene.dt)
        print(f"scene {name:<14} {fingerprint(scene.world)}")
    for contacts in (None, 0.04):
        world = World(3, gravity=(0.0, -9.81, 0.0), contact_radius=contacts)
        for b in bodies()[:20]:
            world.add(b)
        world.step(H, n=50)
        print(f"teaser boxes{' + contacts' if contacts else '':<11} {fingerprint(world)}")
    world = World(2, gravity=(0.0, -9.81), ground=0.0)
    body = Body.from_box((0.0, 0.5), (0.3, 0.8), spacing=0.05, mode="quadratic", beta=0.7)
    world.add(body.with_grid_clusters(0.1))
    world.step(1 / 240, n=200)
    print(f"2D quadratic   {fingerprint(world)}")


if __name__ == "__main__":
    main()
