"""Free-form text (text, XYZ, OBJ): every coordinate token located by its span, so that
writing back replaces those spans and nothing else."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shapematch.io._base import FLOAT_DIGITS, Transform, number, sig_digits


@dataclass
class Spans:
    """Coordinate fields of a text file: (line, start, end) of every coordinate, in file
    order (frame, atom, axis), so that writing is a substitution of those spans only."""

    bom: bytes
    lines: list[str]
    spans: list[tuple[int, int, int]]
    dims: int
    frame_count: int = 1
    edges: np.ndarray | None = None  # OBJ faces' edges, for figures
    elements: np.ndarray | None = None  # XYZ species

    def line_of(self, frame: int, atom: int) -> int:
        n = len(self.spans) // self.dims // max(self.frame_count, 1)
        return self.spans[(frame * n + atom) * self.dims][0] + 1

    def render(self, path: Path, transform: Transform) -> tuple[bytes, str | None]:
        lines = list(self.lines)
        originals = [lines[i][a:b] for i, a, b in self.spans]
        values = np.array([number(t) for t in originals]).reshape(-1, self.dims)
        moved = np.asarray(transform(values), dtype=np.float64).reshape(-1)
        # Right to left within a line, so that earlier spans keep their offsets.
        order = sorted(range(len(self.spans)), key=lambda k: (self.spans[k][0], -self.spans[k][1]))
        for k in order:
            i, a, b = self.spans[k]
            if moved[k] == values.flat[k] and np.signbit(moved[k]) == np.signbit(values.flat[k]):
                continue  # a coordinate the transform left as it was keeps its own text
            # Text holds no dtype: its values are read as float64.
            digits = max(FLOAT_DIGITS[8], sig_digits(originals[k]))
            lines[i] = lines[i][:a] + f"{moved[k]:.{digits}g}" + lines[i][b:]
        return self.bom + "\n".join(lines).encode("utf-8"), None

    def render_reordered(
        self, path: Path, transform: Transform, order: np.ndarray
    ) -> tuple[bytes, str | None]:
        """As :meth:`render`, then each frame's atom lines (one atom per line in text and
        XYZ) put in ``order``."""
        data, note = self.render(path, transform)
        lines = data[len(self.bom) :].decode("utf-8").split("\n")
        atom_lines = np.array([i for i, _, _ in self.spans[:: self.dims]])
        moved = list(lines)
        for frame in atom_lines.reshape(self.frame_count, -1):
            for slot, k in zip(frame, order):
                moved[slot] = lines[frame[k]]
        return self.bom + "\n".join(moved).encode("utf-8"), note
