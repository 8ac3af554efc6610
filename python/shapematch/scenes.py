"""Bundled simulation scenes for ``shapematch simulate``.

Each scene builds a :class:`~shapematch.sim.World` and a schedule of what happens during the
run (forces switched on and off); all are deterministic. Bodies are damped (``damping``,
Müller et al. 2007), so that every scene comes to rest once its forces are off
(``Scene.quiet``): the largest speed stays below 1 mm/s from 5 simulated seconds on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from shapematch._data import load_shape
from shapematch.sim import Body, World


@dataclass
class Scene:
    """A world, its time step, the default number of steps, and per-step actions."""

    name: str
    description: str
    world: World
    dt: float
    steps: int
    #: Called before each step with (world, step index).
    action: Callable[[World, int], None] | None = None
    #: The first step after which ``action`` applies no more forces.
    quiet: int = 0
    #: Axis limits of the rendering (xmin, xmax, ymin, ymax), in the x-y plane.
    view: tuple[float, float, float, float] = (0, 1, 0, 1)
    colors: list[str] = field(default_factory=list)


#: The damping of every bundled body: the fraction of its non-rigid velocity removed per step.
DAMPING = 0.1
#: The lion and unicorn's: two soft bodies of 300 particles resting on each other and the
#: ground keep wobbling at 0.1 (still above 1 mm/s after 9 s); at 0.5 both are still within
#: 1 mm/s 4.5 s after the drop.
SOFT_DAMPING = 0.5


def lion_unicorn() -> Scene:
    """The seed's lion and unicorn as soft bodies, dropped onto the ground and each other."""
    world = World(
        2,
        gravity=(0.0, -9.81),
        ground=0.0,
        walls=((-0.6, -1.0), (2.0, 10.0)),
        friction=0.3,
        restitution=0.1,
        contact_radius=0.016,
    )
    lion = load_shape("lion")
    unicorn = load_shape("unicorn")
    lion = lion - lion.min(0) + (0.1, 0.05)
    unicorn = unicorn - unicorn.min(0) + (0.35, 1.2)
    for outline in (lion, unicorn):
        body = Body.from_polygon(
            outline, 0.035, mode="linear", beta=0.3, stiffness=0.8, damping=SOFT_DAMPING
        )
        world.add(body.with_grid_clusters(0.12))
    return Scene(
        "lion-unicorn",
        lion_unicorn.__doc__ or "",
        world,
        1 / 240,
        1200,
        view=(-0.6, 2.0, -0.05, 2.2),
        colors=["#c0392b", "#2471a3"],
    )


def cubes() -> Scene:
    """A row of cubes on the ground pressed by the same load on their top faces: rigid
    (keeps its shape), linear (squashes evenly) and quadratic (bulges) (after Müller et al.
    2005, Fig. 4). One cluster per cube, so that each mode shows its own family of shapes
    (overlapping grid clusters would let every mode bend alike)."""
    world = World(3, gravity=(0.0, -9.81, 0.0), ground=0.0, friction=0.8)
    loaded = []
    for k, mode in enumerate(("rigid", "linear", "quadratic")):
        cube = Body.from_box(
            (0.0, 0.0, 0.0),
            (0.4, 0.4, 0.4),
            0.1,
            mode=mode,
            beta=0.95,
            stiffness=0.3,
            damping=DAMPING,
        )
        first = world.add(cube.moved((0.7 * k, 0.0, 0.0)))
        s = world.body_slice(first)
        x = world.positions[s]
        loaded.append(
            np.flatnonzero((x[:, 1] >= 0.35) & (x[:, 0] >= x[:, 0].max() - 0.05)) + s.start
        )
    top = np.concatenate(loaded)

    def load(w: World, step: int) -> None:
        if step == 0:
            w.pull(top, force=(0.0, -240.0, 0.0))
        elif step == 480:
            w.pull(top, force=(0.0, 0.0, 0.0))

    return Scene(
        "cubes",
        cubes.__doc__ or "",
        world,
        1 / 240,
        960,
        action=load,
        quiet=480,
        view=(-0.3, 2.3, -0.05, 0.8),
        colors=["#7f8c8d", "#2471a3", "#c0392b"],
    )


def plastic() -> Scene:
    """A plastic cube pressed from above and released: it keeps part of the squash
    (after Müller et al. 2005, Fig. 6)."""
    world = World(3, gravity=(0.0, -9.81, 0.0), ground=0.0, friction=0.5)
    cube = Body.from_box(
        (0.0, 0.0, 0.0),
        (0.5, 0.5, 0.5),
        0.1,
        mode="linear",
        beta=0.7,
        stiffness=0.3,
        plasticity=(0.02, 30.0, 0.4),
        damping=DAMPING,
    )
    world.add(cube.with_grid_clusters(0.2))
    top = np.flatnonzero(world.positions[:, 1] >= 0.45)

    def press(w: World, step: int) -> None:
        if step == 0:
            w.pull(top, force=(0.0, -60.0, 0.0))
        elif step == 240:
            w.pull(top, force=(0.0, 0.0, 0.0))

    return Scene(
        "plastic",
        plastic.__doc__ or "",
        world,
        1 / 240,
        720,
        action=press,
        quiet=240,
        view=(-0.3, 0.8, -0.05, 0.7),
        colors=["#8e44ad"],
    )


def inverted() -> Scene:
    """A body squashed flat and mirrored through itself, recovering its rest shape
    (after Müller et al. 2005, Fig. 11)."""
    world = World(3)
    block = Body.from_box(
        (0.0, 0.0, 0.0),
        (0.6, 0.4, 0.3),
        0.1,
        mode="linear",
        beta=0.4,
        stiffness=0.15,
        damping=DAMPING,
    )
    world.add(block.with_grid_clusters(0.25))
    x = world.positions
    x[:, 0] = 0.6 - x[:, 0]  # mirrored: inside out
    x[:, 1] *= 0.05  # and nearly flat
    world.positions = x
    return Scene(
        "inverted",
        inverted.__doc__ or "",
        world,
        1 / 120,
        480,
        view=(-0.3, 0.9, -0.3, 0.6),
        colors=["#16a085"],
    )


SCENES: dict[str, Callable[[], Scene]] = {
    "lion-unicorn": lion_unicorn,
    "cubes": cubes,
    "plastic": plastic,
    "inverted": inverted,
}
