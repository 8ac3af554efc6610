"""The bundled example shapes (see data/README.md for how they were made)."""

from __future__ import annotations

from importlib import resources

import numpy as np

SHAPES = ("lion", "unicorn")


def load_shape(name: str) -> np.ndarray:
    """The bundled 2D point set ``name`` ("lion" or "unicorn"), shape (96, 2)."""
    if name not in SHAPES:
        raise ValueError(f"unknown shape {name!r}; bundled: {', '.join(SHAPES)}")
    with resources.files("shapematch").joinpath(f"data/{name}.csv").open() as f:
        return np.loadtxt(f)
