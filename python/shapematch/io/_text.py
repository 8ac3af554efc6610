"""Plain text and CSV: one point per line, 2 or 3 numbers; other lines (headers, ``#``
comments) are skipped."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from shapematch._text import one_line
from shapematch.io._base import TOKEN, PointFileError, decode, number, python_number
from shapematch.io._spans import Spans


def read(p: Path):
    bom, text = decode(p)
    lines = text.split("\n")
    spans: list[tuple[int, int, int]] = []
    values: list[float] = []
    ncols = 0
    for i, raw in enumerate(lines):
        data = raw.split("#", 1)[0]
        tokens = list(TOKEN.finditer(data))
        if not tokens:
            continue
        try:
            nums = [number(t.group()) for t in tokens]
        except ValueError as e:
            # A header line has a word in it; '1_0 1 1', numbers to Python, is an error.
            if not spans and not all(python_number(t.group()) for t in tokens):
                continue
            raise PointFileError(
                f"{p}:{i + 1}: cannot parse '{one_line(raw)}' as numbers ({e})"
            ) from None
        if not ncols:
            ncols = len(nums)
            if ncols not in (2, 3):
                raise PointFileError(
                    f"{p}:{i + 1}: expected 2 or 3 coordinates per line, got {ncols}"
                )
        elif len(nums) != ncols:
            raise PointFileError(
                f"{p}:{i + 1}: expected {ncols} coordinates like the first line, got {len(nums)}"
            )
        spans += [(i, t.start(), t.end()) for t in tokens]
        values += nums
    pts = np.array(values, dtype=np.float64).reshape(1, -1, ncols or 2)
    return pts, Spans(bom, lines, spans, ncols or 2)
