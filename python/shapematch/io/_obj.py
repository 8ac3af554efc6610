"""Wavefront OBJ: its ``v x y z`` vertices; faces for the figures' edges."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from shapematch._text import one_line
from shapematch.io._base import TOKEN, PointFileError, decode, face_edges, number
from shapematch.io._spans import Spans


def read(p: Path):
    bom, text = decode(p)
    lines = text.split("\n")
    spans: list[tuple[int, int, int]] = []
    faces: list[np.ndarray] = []
    for i, line in enumerate(lines):
        tokens = list(TOKEN.finditer(line.split("#", 1)[0]))
        if tokens and tokens[0].group() == "f":
            faces.append(_obj_face(tokens[1:], len(spans) // 3))
            continue
        if not tokens or tokens[0].group() != "v":
            continue
        xyz = tokens[1:4]
        try:
            if len(xyz) < 3:
                raise ValueError
            for t in xyz:
                number(t.group())
        except ValueError:
            raise PointFileError(
                f"{p}:{i + 1}: expected 'v x y z', got '{one_line(line)}'"
            ) from None
        spans += [(i, t.start(), t.end()) for t in xyz]
    values = [number(lines[k][a:b]) for k, a, b in spans]
    n = len(values) // 3
    edges = face_edges(faces, n)
    return np.array(values).reshape(1, -1, 3), Spans(bom, lines, spans, 3, edges=edges)


def _obj_face(tokens, seen: int) -> np.ndarray:
    """Vertex indices (0-based) of an OBJ face ``f v[/vt[/vn]] ...``; negative indices
    count back from the vertices read so far. A malformed face draws nothing."""
    out = []
    for t in tokens:
        try:
            k = int(t.group().split("/", 1)[0])
        except ValueError:
            return np.zeros(0, dtype=np.intp)
        out.append(k - 1 if k > 0 else seen + k)
    return np.array(out, dtype=np.intp)
