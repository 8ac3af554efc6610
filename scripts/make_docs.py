"""Regenerate every picture in docs/ (``make docs``), and beside each the arrays it draws
(``docs/NAME.npz``): tests/test_docs.py recomputes those arrays and fails when a picture no
longer shows what the code produces.

    python scripts/make_docs.py [NAME ...]      # default: every picture
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
sys.path.insert(0, str(ROOT / "examples"))

import anisotropic_kernels  # noqa: E402  (the examples are scripts, found by path)
import mpm_snow  # noqa: E402
import principal_axes  # noqa: E402
import procrustes_shapes  # noqa: E402

import shapematch as sm  # noqa: E402
from shapematch._data import load_shape  # noqa: E402

Data = dict[str, np.ndarray]


def unicorn_onto_lion() -> Data:
    """What `shapematch demo` draws for the similarity fit."""
    unicorn, lion = load_shape("unicorn"), load_shape("lion")
    fit = sm.align(unicorn, lion, scale=True)
    before = sm.rmsd(unicorn, lion, superpose=False)
    return {
        "unicorn": unicorn,
        "lion": lion,
        "aligned": fit.apply(unicorn),
        "rmsd": np.array([before, fit.rmsd]),
    }


def draw_unicorn_onto_lion(data: Data, out: Path) -> None:
    from shapematch.plot import outline_edges, plot_alignment

    before, after = data["rmsd"]
    plot_alignment(
        data["unicorn"],
        data["lion"],
        data["aligned"],
        [out],
        names=("unicorn", "lion"),
        title=f"similarity alignment: RMSD {before:.3f} → {after:.3f}",
        edges=outline_edges(len(data["unicorn"])),
    )


#: Steps of the lion-unicorn scene shown side by side.
SIM_STEPS = (0, 150, 400, 1200)


def lion_unicorn_simulation() -> Data:
    """Snapshots of `shapematch simulate`'s default scene."""
    from shapematch.scenes import SCENES

    sc = SCENES["lion-unicorn"]()
    w = sc.world
    snaps = []
    for i in range(SIM_STEPS[-1] + 1):
        if i in SIM_STEPS:
            snaps.append(w.positions)
        if i < SIM_STEPS[-1]:
            if sc.action is not None:
                sc.action(w, i)
            w.step(sc.dt)
    starts = [w.body_slice(b).start for b in range(len(w.bodies))] + [len(w)]
    return {
        "positions": np.stack(snaps),
        "time": np.array(SIM_STEPS) * sc.dt,
        "body_starts": np.array(starts),
        "view": np.array(sc.view),
    }


def draw_lion_unicorn_simulation(data: Data, out: Path) -> None:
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


#: Steps of the snowball shown side by side.
SNOW_STEPS = 3000
SNOW_EVERY = 1000


def mpm_snow_data() -> Data:
    _, frames = mpm_snow.run(SNOW_STEPS, every=SNOW_EVERY)
    return {
        "positions": np.stack(frames),
        "time": np.arange(len(frames)) * SNOW_EVERY * mpm_snow.DT,
    }


def draw_mpm_snow(data: Data, out: Path) -> None:
    fig, axes = plt.subplots(1, len(data["time"]), figsize=(16, 3.6), constrained_layout=True)
    for ax, pos, t in zip(axes, data["positions"], data["time"]):
        ax.scatter(pos[:, 0], pos[:, 1], s=1, color="#5d6d7e")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_aspect("equal")
        ax.set_title(f"MPM snowball, t = {t:.2f} s")
    fig.savefig(out, dpi=90)
    plt.close(fig)


#: Every picture in docs/: the arrays it draws, and how it draws them.
PICTURES: dict[str, tuple[Callable[[], Data], Callable[[Data, Path], None]]] = {
    "unicorn_onto_lion": (unicorn_onto_lion, draw_unicorn_onto_lion),
    "lion_unicorn_simulation": (lion_unicorn_simulation, draw_lion_unicorn_simulation),
    "principal_axes": (principal_axes.compute, principal_axes.draw),
    "procrustes_shapes": (procrustes_shapes.compute, procrustes_shapes.draw),
    "anisotropic_kernels": (anisotropic_kernels.compute, anisotropic_kernels.draw),
    "mpm_snow": (mpm_snow_data, draw_mpm_snow),
}


def main(names: list[str]) -> None:
    unknown = set(names) - set(PICTURES)
    if unknown:
        raise SystemExit(f"unknown pictures {sorted(unknown)}; known: {', '.join(PICTURES)}")
    for name in names or PICTURES:
        compute, draw = PICTURES[name]
        data = compute()
        np.savez_compressed(DOCS / f"{name}.npz", **data)
        draw(data, DOCS / f"{name}.png")
        print(f"wrote docs/{name}.png and docs/{name}.npz")


if __name__ == "__main__":
    main(sys.argv[1:])
