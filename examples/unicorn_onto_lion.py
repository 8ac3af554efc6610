"""The unicorn onto the lion
=========================

The seed's example: the bundled unicorn outline aligned onto the bundled lion (96
corresponding points each) by one similarity fit, ``sm.align(unicorn, lion, scale=True)``,
drawn before and after with the RMSD of each. What ``shapematch demo`` draws. Writes
``unicorn_onto_lion.png`` (or the path given).

    python examples/unicorn_onto_lion.py [OUT.png]
"""

from __future__ import annotations

import sys

import matplotlib

matplotlib.use("Agg")
import numpy as np

import shapematch as sm
from shapematch._data import load_shape
from shapematch.plot import outline_edges, plot_alignment


def compute() -> dict[str, np.ndarray]:
    unicorn, lion = load_shape("unicorn"), load_shape("lion")
    fit = sm.align(unicorn, lion, scale=True)
    before = sm.rmsd(unicorn, lion, superpose=False)
    return {
        "unicorn": unicorn,
        "lion": lion,
        "aligned": fit.apply(unicorn),
        "rmsd": np.array([before, fit.rmsd]),
    }


def draw(data: dict[str, np.ndarray], out: str) -> None:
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


def main() -> None:
    out = sys.argv[1] if len(sys.argv) > 1 else "unicorn_onto_lion.png"
    draw(compute(), out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
