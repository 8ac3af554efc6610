"""Structures MDAnalysis reads (the extra ``shapematch[md]``): mmCIF, GRO, TPR and any
gzipped file. mmCIF and GRO are written back in their own fields, others by MDAnalysis's
writer."""

from __future__ import annotations

import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from shapematch.io._base import PointFileError, Transform, element
from shapematch.io._formats import FORMATS, md_suffix


class MolecularContext:
    """A structure read through :mod:`shapematch.md`: its universe selects the atoms;
    an mmCIF file is written back by its ``_atom_site.Cartn_x/y/z`` values alone, a GRO
    file by its coordinate columns, any other structure by MDAnalysis's writer for its
    format."""

    def __init__(self, universe: Any, fields: _CifSites | _GroColumns | None) -> None:
        self.universe, self.fields = universe, fields
        elements = getattr(universe.atoms, "elements", None)
        self.elements: np.ndarray | None = None
        if elements is not None and all(elements):
            self.elements = np.array([element(e) for e in elements])

    def line_of(self, frame: int, atom: int) -> str:
        return f"frame {frame}, atom {atom}"

    def select(self, path: Path, selection: str) -> np.ndarray:
        import shapematch.md as smd

        try:
            return smd.select(self.universe, selection)
        except PointFileError as e:
            raise PointFileError(f"{path}: {e}") from None

    def render(self, path: Path, transform: Transform) -> tuple[bytes, str | None]:
        if self.fields is not None:
            return self.fields.render(transform), None
        try:
            return self._written(path, transform), None
        except OSError as e:  # MDAnalysis's writer, into a temporary folder
            raise PointFileError(f"{path}: cannot write ({e.strerror or e})") from None
        except (TypeError, ValueError, NotImplementedError):
            # MDAnalysis has no writer for the format (TPR, a gzipped mmCIF).
            raise PointFileError(
                f"{path}: MDAnalysis cannot write {md_suffix(path)} files; write the moved "
                "points to another format"
            ) from None

    def _written(self, path: Path, transform: Transform) -> bytes:
        import tempfile

        import shapematch.md as smd

        u = self.universe
        suffix = md_suffix(path)
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / f"moved{suffix}"
            with smd.quiet(), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                import MDAnalysis as mda

                multi = {"multiframe": True} if len(u.trajectory) > 1 else {}
                with mda.Writer(str(out), len(u.atoms), **multi) as w:
                    for _ in u.trajectory:
                        u.atoms.positions = transform(u.atoms.positions.astype(np.float64))
                        w.write(u.atoms)
            return out.read_bytes()


class _CifSites:
    """Where each ``_atom_site`` row's ``Cartn_x/y/z`` values lie in an mmCIF file's bytes:
    located by a scan of the loop's tokens, then checked value for value against gemmi's
    parse of the same file (the parser is gemmi's; the scan only finds the spans)."""

    TOKEN = re.compile(rb"""'[^']*'(?=\s|$)|"[^"]*"(?=\s|$)|^;.*?^;|#[^\n]*|\S+""", re.M | re.S)

    def __init__(self, raw: bytes, path: Path) -> None:
        import gemmi

        self.raw, self.path = raw, path
        try:
            block = gemmi.cif.read_string(raw.decode("utf-8", errors="replace"))[0]
            loop = block.find_loop("_atom_site.Cartn_x").get_loop()
        except (RuntimeError, ValueError, AttributeError, IndexError) as e:
            raise PointFileError(f"{path}: no _atom_site loop to write back ({e})") from None
        tags, expected = list(loop.tags), list(loop.values)  # gemmi builds a new list each time
        start = re.search(rb"^\s*" + re.escape(tags[-1].encode()) + rb"\s*$", raw, re.M)
        values: list[tuple[int, int]] = []
        if start is not None:
            for m in self.TOKEN.finditer(raw, start.end()):
                token = m.group()
                if token.startswith(b"#"):
                    continue
                if token.startswith((b"_", b"loop_", b"data_", b"save_")) or len(values) == len(
                    expected
                ):
                    break
                values.append(m.span())
        found = [raw[a:b].decode("utf-8", errors="replace") for a, b in values]
        if found != expected:
            raise PointFileError(f"{path}: cannot locate the _atom_site values to write back")
        width = len(tags)
        cols = [tags.index(f"_atom_site.Cartn_{a}") for a in "xyz"]
        self.spans = np.array(values).reshape(-1, width, 2)[:, cols]
        try:
            self.coordinates = np.array(
                [[float(found[r * width + c]) for c in cols] for r in range(len(found) // width)]
            )
        except ValueError:
            raise PointFileError(f"{path}: an _atom_site coordinate is not a number") from None

    def render(self, transform: Transform) -> bytes:
        moved = transform(self.coordinates)
        out, at = [], 0
        for (a, b), value in zip(self.spans.reshape(-1, 2), moved.reshape(-1)):
            token = self.raw[a:b].decode()
            places = len(token) - token.index(".") - 1 if "." in token else 3
            text = f"{value:.{places}f}"
            if text.startswith("-") and float(text) == 0:
                text = text[1:]
            out += [self.raw[at:a], text.encode()]
            at = b
        return b"".join([*out, self.raw[at:]])


class _GroColumns:
    """A GRO file's coordinate fields: columns 21 on, three fields of one width per atom
    line (the file's own, from the distance between the first line's decimal points), in
    nm; written back in place, every other byte as it was (velocities, names, the box)."""

    def __init__(self, raw: bytes, path: Path, frames: int, atoms: int) -> None:
        self.raw, self.path = raw, path
        lines = raw.split(b"\n")
        try:
            first = lines[2]
            dots = [i for i in range(20, len(first)) if first[i : i + 1] == b"."]
            self.width = dots[1] - dots[0]
            self.places = self.width - 5
            # Each frame: a title, the atom count, the atoms, the box.
            self.rows = [2 + f * (atoms + 3) + a for f in range(frames) for a in range(atoms)]
            values = [
                [float(lines[r][20 + k * self.width : 20 + (k + 1) * self.width]) for k in range(3)]
                for r in self.rows
            ]
        except (IndexError, ValueError):
            raise PointFileError(f"{path}: its atom lines are not GRO's fixed columns") from None
        self.lines = lines
        self.coordinates = np.array(values) * 10.0  # nm to Å, as MDAnalysis reads them

    def render(self, transform: Transform) -> bytes:
        moved = transform(self.coordinates) / 10.0
        lines = list(self.lines)
        w = self.width
        for r, xyz in zip(self.rows, moved):
            fields = [f"{v:{w}.{self.places}f}".encode() for v in xyz]
            if any(len(f) > w for f in fields):
                raise PointFileError(
                    f"{self.path}:{r + 1}: a moved coordinate does not fit GRO's {w} columns"
                )
            line = lines[r]
            lines[r] = line[:20] + b"".join(fields) + line[20 + 3 * w :]
        return b"\n".join(lines)


def read(p: Path):
    """A structure through MDAnalysis, every frame; an mmCIF's or GRO's coordinates from
    the file's own fields (which must be the universe's atoms, frame by frame, or it is
    refused)."""
    try:
        import shapematch.md as smd
    except ImportError:
        raise PointFileError(
            f"{p}: reading {md_suffix(p)} files needs MDAnalysis: pip install 'shapematch[md]'"
        ) from None
    u = smd.load(p)
    with smd.quiet():
        stack = np.stack([ts.positions.astype(np.float64) for ts in u.trajectory])
    fields: _CifSites | _GroColumns | None = None
    if md_suffix(p) in FORMATS["mmcif"] and not str(p).lower().endswith(".gz"):
        fields = _CifSites(p.read_bytes(), p)
        if fields.coordinates.shape != (stack.shape[0] * stack.shape[1], 3) or not np.allclose(
            fields.coordinates.reshape(stack.shape), stack, atol=1e-3
        ):
            raise PointFileError(
                f"{p}: its _atom_site rows are not its atoms model by model; it cannot be "
                "written back"
            )
        stack = fields.coordinates.reshape(stack.shape)
    elif md_suffix(p) == ".gro" and not str(p).lower().endswith(".gz"):
        fields = _GroColumns(p.read_bytes(), p, *stack.shape[:2])
        if not np.allclose(fields.coordinates.reshape(stack.shape), stack, atol=1e-3):
            raise PointFileError(f"{p}: its atom lines are not its atoms; it cannot be written")
        stack = fields.coordinates.reshape(stack.shape)
    return stack, MolecularContext(u, fields)
