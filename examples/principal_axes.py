"""Principal axes
==============

Principal axes of the bundled lion and unicorn outlines, drawn as arrows of length
2·√variance. Writes ``principal_axes.png`` (or the path given).

    python examples/principal_axes.py [OUT.png]
"""

from __future__ import annotations

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import shapematch as sm
from shapematch._data import load_shape


def compute() -> dict[str, np.ndarray]:
    """The outlines and their principal axes: the data the figure draws."""
    shapes = np.stack([load_shape("lion"), load_shape("unicorn")])
    fit = sm.principal_axes(shapes)  # both at once: (2, 96, 2) -> (2, 2), (2, 2, 2), (2, 2)
    return {
        "shapes": shapes,
        "centroid": fit.centroid,
        "axes": fit.axes,
        "variances": fit.variances,
    }


def draw(data: dict[str, np.ndarray], out: str) -> None:
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for pts, c, axes, var, color in zip(
        data["shapes"], data["centroid"], data["axes"], data["variances"], ("#c0392b", "#2471a3")
    ):
        ax.plot(*np.vstack([pts, pts[:1]]).T, color=color, lw=1)
        for k in range(2):
            d = axes[:, k] * 2 * np.sqrt(var[k])
            ax.annotate("", c + d, c, arrowprops={"arrowstyle": "->", "color": color, "lw": 2})
            ax.update_datalim([c + d])
    ax.autoscale_view()
    ax.set_aspect("equal")
    ax.set_title("principal axes (2·√variance)")
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    out = sys.argv[1] if len(sys.argv) > 1 else "principal_axes.png"
    draw(compute(), out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
