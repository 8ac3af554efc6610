"""PLY through plyfile; ASCII bodies are substituted token by token, binary ones rewritten
with the original header."""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from shapematch._text import one_line
from shapematch.io._base import (
    FLOAT_DIGITS,
    TOKEN,
    PointFileError,
    Transform,
    face_edges,
    need,
    sig_digits,
)


@dataclass(frozen=True)
class PlyContext:
    data: Any  # plyfile.PlyData
    header_len: int
    text: bool
    edges: np.ndarray | None = None  # the faces' edges, for figures

    def line_of(self, frame: int, atom: int) -> str:
        return f"vertex {atom}"

    def render(self, path: Path, transform: Transform) -> tuple[bytes, str | None]:
        raw = path.read_bytes()
        header, body = raw[: self.header_len], raw[self.header_len :]
        vertex = self.data["vertex"]
        types = {p.name: np.dtype(p.val_dtype) for p in vertex.properties}
        ints = [a for a in "xyz" if types[a].kind != "f"]
        pts = np.column_stack([vertex[a] for a in "xyz"]).astype(np.float64)
        moved = np.asarray(transform(pts), dtype=np.float64)
        note = None
        if ints:
            note = f"{path} holds integer coordinates ({', '.join(ints)}): written as double"
        if self.text:
            return self._render_text(header, body, pts, moved, ints, types), note
        import plyfile

        vdata = vertex.data
        if ints:
            dtype = [
                (n, self.data.byte_order + "f8" if n in ints else vdata.dtype[n])
                for n in vdata.dtype.names
            ]
            new = np.empty(len(vdata), dtype=dtype)
            for n in vdata.dtype.names:
                new[n] = vdata[n]
            vdata = new
        else:
            vdata = vdata.copy()
        for k, a in enumerate("xyz"):
            vdata[a] = moved[:, k]
        out = plyfile.PlyData(
            [_plyelement(plyfile, e, vdata) if e.name == "vertex" else e for e in self.data],
            text=False,
            byte_order=self.data.byte_order,
            comments=self.data.comments,
            obj_info=self.data.obj_info,
        )
        buf = io.BytesIO()
        out.write(buf)
        written = buf.getvalue()
        if ints:
            return written, note
        # Only the body was rewritten; the original header stays byte for byte.
        return header + written[_ply_header_length(written) :], None

    def _render_text(self, header: bytes, body: bytes, pts, moved, ints, types) -> bytes:
        head = header.decode("ascii")
        if ints:
            out_lines, in_vertex = [], False
            for line in head.split("\n"):
                words = line.split()
                if words[:1] == ["element"]:
                    in_vertex = words[1:2] == ["vertex"]
                if in_vertex and words[:1] == ["property"] and words[-1:] and words[-1] in ints:
                    line = line.replace(words[1], "double", 1)
                out_lines.append(line)
            head = "\n".join(out_lines)
        text = body.decode("ascii")
        pieces, pos = [], 0
        tokens = TOKEN.finditer(text)
        for element in self.data.elements:
            for row in range(element.count):
                for prop in element.properties:
                    t = next(tokens)
                    counted = [t]
                    if hasattr(prop, "len_dtype"):  # a list: its length, then its items
                        counted += [next(tokens) for _ in range(int(t.group()))]
                    if element.name == "vertex" and prop.name in "xyz" and len(prop.name) == 1:
                        k = "xyz".index(prop.name)
                        if moved[row, k] == pts[row, k] and prop.name not in ints:
                            continue  # left as it was by the transform: its own text
                        size = types[prop.name].itemsize if prop.name not in ints else 8
                        digits = max(FLOAT_DIGITS[size], sig_digits(t.group()))
                        pieces += [text[pos : t.start()], f"{moved[row, k]:.{digits}g}"]
                        pos = t.end()
        pieces.append(text[pos:])
        return head.encode("ascii") + "".join(pieces).encode("ascii")


def _plyelement(plyfile, element, data):
    props = {p.name: p for p in element.properties}
    len_types = {n: p.len_dtype for n, p in props.items() if hasattr(p, "len_dtype")}
    val_types = {n: p.val_dtype for n, p in props.items() if hasattr(p, "len_dtype")}
    return plyfile.PlyElement.describe(
        data, element.name, len_types=len_types, val_types=val_types, comments=element.comments
    )


def _ply_header_length(raw: bytes) -> int:
    end = raw.find(b"end_header")
    if end < 0:
        raise PointFileError("no end_header")
    newline = raw.find(b"\n", end)
    return (newline + 1) if newline >= 0 else len(raw)


def read(p: Path):
    plyfile = need("plyfile", "ply")
    raw = p.read_bytes()
    try:
        data = plyfile.PlyData.read(io.BytesIO(raw))
        v = data["vertex"]
        pts = np.column_stack([v["x"], v["y"], v["z"]])
        header_len = _ply_header_length(raw)
    except Exception as e:  # plyfile raises several kinds on malformed input
        raise PointFileError(
            f"{p}: not a readable PLY file with vertex x, y, z ({one_line(e)})"
        ) from None
    return pts[None], PlyContext(data, header_len, data.text, _ply_edges(data, len(pts)))


def _ply_edges(data, n: int) -> np.ndarray:
    names = [e.name for e in data.elements]
    if "face" not in names:
        return np.zeros((0, 2), dtype=np.intp)
    face = data["face"]
    prop = next(
        (q.name for q in face.properties if q.name in ("vertex_indices", "vertex_index")), None
    )
    if prop is None:
        return np.zeros((0, 2), dtype=np.intp)
    return face_edges([np.asarray(f, dtype=np.intp) for f in face[prop]], n)
