"""Soft lion and unicorn
=====================

``shapematch simulate``'s default scene: the lion and unicorn outlines as soft bodies of
Müller et al. 2005's meshless shape matching, dropped onto the ground and onto each other,
shown at four moments. Writes ``lion_unicorn_simulation.png`` (or the path given).

    python examples/lion_unicorn_simulation.py [OUT.png]
"""

from __future__ import annotations

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from shapematch.scenes import SCENES

#: The steps shown side by side.
STEPS = (0, 150, 400, 1200)


def compute() -> dict[str, np.ndarray]:
    scene = SCENES["lion-unicorn"]()
    world = scene.world
    snapshots = []
    for i in range(STEPS[-1] + 1):
        if i in STEPS:
            snapshots.append(world.positions)
        if i < STEPS[-1]:
            if scene.action is not None:
                scene.action(world, i)
            world.step(scene.dt)
    starts = [world.body_slice(b).start for b in range(len(world.bodies))] + [len(world)]
    return {
        "positions": np.stack(snapshots),
        "time": np.array(STEPS) * scene.dt,
        "body_starts": np.array(starts),
        "view": np.array(scene.view),
    }


def draw(data: dict[str, np.ndarray], out: str) -> None:
    colors = ("#c0392b", "#2471a3")
    x0, x1, y0, y1 = data["view"]
    starts = data["body_starts"]
    fig, axes = plt.subplots(1, len(data["time"]), figsize=(16, 3.6), constrained_layout=True)
    for ax, pos, t in zip(axes, data["positions"], data["time"]):
        for b in range(len(starts) - 1):
            p = pos[starts[b] : starts[b + 1]]
            ax.scatter(p[:, 0], p[:, 1], s=4, color=colors[b % len(colors)])
        ax.axhline(0.0, color="0.4", lw=1)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_title(f"lion-unicorn, t = {t:.3f} s")
    fig.savefig(out, dpi=90)
    plt.close(fig)


def main() -> None:
    out = sys.argv[1] if len(sys.argv) > 1 else "lion_unicorn_simulation.png"
    draw(compute(), out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
