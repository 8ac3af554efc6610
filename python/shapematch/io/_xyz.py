"""XYZ and extended XYZ: frames of an atom count, a comment and one atom per line."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from shapematch._text import one_line
from shapematch.io._base import TOKEN, PointFileError, decode, element, number
from shapematch.io._spans import Spans


def _xyz_columns(comment: str) -> tuple[int, int | None]:
    """The first column of the positions and the column of the species (None where there
    is none): after the columns that extended XYZ's Properties= lists before each; 1 and 0
    (the element first) in plain XYZ."""
    m = re.search(r"Properties=([^\s\"']+)", comment, re.IGNORECASE)
    if not m:
        return 1, 0
    parts = m.group(1).split(":")
    col = 0
    found: dict[str, int] = {}
    for name, count in zip(parts[0::3], parts[2::3]):
        found.setdefault(name.lower(), col)
        col += int(count) if count.isdigit() else 1
    return found.get("pos", 1), found.get("species")


def read(p: Path):
    bom, text = decode(p)
    lines = text.split("\n")
    spans: list[tuple[int, int, int]] = []
    counts: list[int] = []
    elements: list[str | None] = []
    i = 0
    while i < len(lines):
        if not lines[i].strip():
            i += 1
            continue
        head = lines[i].split()[0]
        if not (head.isascii() and head.isdigit()):
            raise PointFileError(
                f"{p}:{i + 1}: expected an atom count (a non-negative integer), got '{head}'"
            )
        count = int(head)
        first = i + 2
        if first + count > len(lines):
            raise PointFileError(f"{p}:{i + 1}: frame announces {count} atoms, file ends early")
        col, species = _xyz_columns(lines[i + 1])
        for k in range(first, first + count):
            words = list(TOKEN.finditer(lines[k]))
            tokens = words[col : col + 3]
            try:
                if len(tokens) < 3:
                    raise ValueError
                for t in tokens:
                    number(t.group())
            except ValueError:
                raise PointFileError(
                    f"{p}:{k + 1}: expected 'element x y z', got '{one_line(lines[k])}'"
                ) from None
            spans += [(k, t.start(), t.end()) for t in tokens]
            if not counts:  # the first frame names the atoms
                if species is not None and species < len(words):
                    elements.append(element(words[species].group()))
                else:
                    elements.append(None)
        counts.append(count)
        i = first + count
    if not counts:
        raise PointFileError(f"{p}: no frames")
    if len(set(counts)) != 1:
        raise PointFileError(f"{p}: frames have different atom counts {sorted(set(counts))}")
    values = [number(lines[k][a:b]) for k, a, b in spans]
    named = np.array(elements) if None not in elements else None
    ctx = Spans(bom, lines, spans, 3, frame_count=len(counts), elements=named)
    return np.array(values).reshape(len(counts), counts[0], 3), ctx
