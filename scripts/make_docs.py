"""Regenerate every picture in docs/ (``make docs``), and beside each the arrays it draws
(``docs/NAME.npz``): tests/test_docs.py recomputes those arrays and fails when a picture no
longer shows what the code produces. Each picture is an example's of examples/ (its
``compute`` and ``draw``), the same code the site's gallery runs.

    python scripts/make_docs.py [NAME ...]      # default: every picture
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
sys.path.insert(0, str(ROOT / "examples"))

import anisotropic_kernels  # noqa: E402  (the examples are scripts, found by path)
import lion_unicorn_simulation  # noqa: E402
import mpm_snow  # noqa: E402
import principal_axes  # noqa: E402
import procrustes_shapes  # noqa: E402
import unicorn_onto_lion  # noqa: E402

Data = dict[str, np.ndarray]


#: Every picture in docs/: the arrays it draws, and how it draws them.
PICTURES: dict[str, tuple[Callable[[], Data], Callable[[Data, str], None]]] = {
    example.__name__: (example.compute, example.draw)
    for example in (
        unicorn_onto_lion,
        lion_unicorn_simulation,
        principal_axes,
        procrustes_shapes,
        anisotropic_kernels,
        mpm_snow,
    )
}


def main(names: list[str]) -> None:
    unknown = set(names) - set(PICTURES)
    if unknown:
        raise SystemExit(f"unknown pictures {sorted(unknown)}; known: {', '.join(PICTURES)}")
    for name in names or PICTURES:
        compute, draw = PICTURES[name]
        data = compute()
        np.savez_compressed(DOCS / f"{name}.npz", **data)
        draw(data, str(DOCS / f"{name}.png"))
        print(f"wrote docs/{name}.png and docs/{name}.npz")


if __name__ == "__main__":
    main(sys.argv[1:])
