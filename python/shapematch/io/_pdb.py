"""PDB through gemmi (which decides the atoms); the writer replaces columns 31-54 of every
ATOM/HETATM record and rotates ANISOU tensors in theirs."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from shapematch._text import one_line
from shapematch.io._base import BOM, PointFileError, Transform, need, number


def _pdb_records(lines: list[str]) -> list[int]:
    return [i for i, line in enumerate(lines) if line[:6] in ("ATOM  ", "HETATM")]


@dataclass(frozen=True)
class PdbContext:
    is_ca: np.ndarray  # per atom of a model
    chain: np.ndarray  # chain name per atom, for the figures' traces
    elements: np.ndarray  # gemmi's element per atom
    # Whether the ATOM/HETATM records are the atoms, model by model, in order (no
    # alternate locations): then atoms can be written in another order.
    one_record_per_atom: bool

    def line_of(self, frame: int, atom: int) -> str:
        return f"model {frame + 1}, atom {atom + 1}"  # the record scan names lines first

    def render(self, path: Path, transform: Transform) -> tuple[bytes, str | None]:
        return _render_pdb(path, lambda model: transform), None

    def render_models(self, path: Path, transforms: Sequence[Transform]) -> bytes:
        """The file with the records of model ``k`` (ATOM, HETATM, ANISOU) moved by
        ``transforms[k]``: a superposed trajectory in the file's own layout."""
        return _render_pdb(path, lambda model: transforms[model], len(transforms))

    def render_reordered(
        self, path: Path, transform: Transform, order: np.ndarray
    ) -> tuple[bytes, str | None]:
        """As :meth:`render`, then each model's atom records put in ``order``, each with
        the ANISOU record that follows it; serial numbers stay with their atoms (so CONECT
        records still hold), every other record stays where it is."""
        data, note = self.render(path, transform)
        bom = BOM if data.startswith(BOM) else b""
        lines = data[len(bom) :].decode("utf-8", errors="surrogateescape").split("\n")
        records = np.array(_pdb_records(lines)).reshape(-1, len(order))
        follows = {i + 1 for i in records.flat if i + 1 < len(lines) and _anisou(lines[i + 1])}
        block = {i: lines[i : i + 2 if i + 1 in follows else i + 1] for i in records.flat}
        slot = {i: (m, j) for m, model in enumerate(records) for j, i in enumerate(model)}
        out: list[str] = []
        for i, line in enumerate(lines):
            if i in slot:
                m, j = slot[i]
                out += block[records[m, order[j]]]
            elif i not in follows:
                out.append(line)
        return bom + "\n".join(out).encode("utf-8", errors="surrogateescape"), note


def _pdb_models(lines: list[str]) -> np.ndarray:
    """The model (0, 1, ...) each line is in: MODEL records start the next one."""
    starts = np.array([line[:6] == "MODEL " for line in lines])
    return np.maximum(np.cumsum(starts) - 1, 0)


def _render_pdb(path: Path, transform_of: Callable[[int], Transform], models=None) -> bytes:
    raw = path.read_bytes()
    bom = BOM if raw.startswith(BOM) else b""
    lines = raw[len(bom) :].decode("utf-8", errors="surrogateescape").split("\n")
    model = _pdb_models(lines)
    records = _pdb_records(lines)
    found = int(model[records].max()) + 1 if records else 0
    if models is not None and found != models:
        raise PointFileError(f"{path}: {found} models, {models} frames to write")
    for m in range(found):
        mine = [i for i in records if model[i] == m]
        transform = transform_of(m)
        xyz = np.array([[float(lines[i][c : c + 8]) for c in (30, 38, 46)] for i in mine])
        moved = np.asarray(transform(xyz.reshape(-1, 3)), dtype=np.float64)
        for i, x in zip(mine, moved):
            field = "".join(f"{v:8.3f}" for v in x)
            if len(field) != 24:
                raise PointFileError(
                    f"{path}:{i + 1}: atom {_pdb_atom(lines[i])}: moved coordinates "
                    f"{x.round(3).tolist()} do not fit PDB columns 31-54"
                )
            lines[i] = lines[i][:30] + field + lines[i][54:]
        anisou = [i for i, line in enumerate(lines) if _anisou(line) and model[i] == m]
        _rotate_anisou(path, lines, anisou, transform)
    return bom + "\n".join(lines).encode("utf-8", errors="surrogateescape")


def _anisou(line: str) -> bool:
    return line[:6] == "ANISOU"


def _pdb_atom(line: str) -> str:
    return f"{line[12:16].strip()} {line[17:20].strip()} {line[21]}{line[22:27].strip()}"


def _rotate_anisou(path: Path, lines: list[str], anisou: list[int], transform: Transform) -> None:
    """ANISOU tensors are in the coordinate frame: U becomes M U Mᵀ, with M the transform's
    linear part (scale included), in the record's own columns 29-70 (integers, 1e-4 Å²)."""
    if not anisou:
        return
    basis = np.asarray(transform(np.vstack([np.zeros(3), np.eye(3)])), dtype=np.float64)
    m = (basis[1:] - basis[0]).T  # column j: the image of axis j
    for i in anisou:
        try:
            u11, u22, u33, u12, u13, u23 = (int(lines[i][c : c + 7]) for c in range(28, 70, 7))
        except ValueError:
            raise PointFileError(f"{path}:{i + 1}: ANISOU columns 29-70 do not parse") from None
        u = np.array([[u11, u12, u13], [u12, u22, u23], [u13, u23, u33]], dtype=np.float64)
        r = m @ u @ m.T
        values = (r[0, 0], r[1, 1], r[2, 2], r[0, 1], r[0, 2], r[1, 2])
        field = "".join(f"{round(v):7d}" for v in values)
        if len(field) != 42:
            raise PointFileError(
                f"{path}:{i + 1}: atom {_pdb_atom(lines[i])}: the moved ANISOU tensor does "
                "not fit PDB columns 29-70"
            )
        lines[i] = lines[i][:28] + field + lines[i][70:]


def read(p: Path):
    gemmi = need("gemmi", "pdb")
    if not p.exists():
        raise FileNotFoundError(p)
    try:
        st = gemmi.read_structure(str(p))
    except (RuntimeError, ValueError) as e:
        raise PointFileError(f"{p}: not a readable PDB file ({one_line(e)})") from None
    if len(st) == 0:
        raise PointFileError(f"{p}: no atoms")
    # The writer reads every record's columns 31-54: a bad one is named by its line here.
    lines = p.read_bytes().decode("utf-8", errors="surrogateescape").split("\n")
    recorded = []
    for i in _pdb_records(lines):
        try:
            xyz = [number(lines[i][c : c + 8].strip()) for c in (30, 38, 46)]
        except ValueError:
            raise PointFileError(
                f"{p}:{i + 1}: coordinates in columns 31-54 do not parse"
            ) from None
        if not np.all(np.isfinite(xyz)):
            raise PointFileError(f"{p}:{i + 1}: coordinate is NaN or infinite")
        recorded.append(xyz)
    per_model, ca_flags = [], []
    chains: list[str] = []
    elements: list[str] = []
    # Where the file has alternate locations, one atom per (chain, residue, name): the one
    # of highest occupancy, the first of them on a tie (md.py's rule too). A file without
    # keeps every atom, also under a repeated name (small-molecule files often name every
    # hydrogen H).
    alternates = any(a.altloc != "\0" for model in st for ch in model for res in ch for a in res)
    for model in st:
        chosen: dict[tuple, Any] = {}
        for ch in model:
            for res in ch:
                for a in res:
                    key: tuple = (ch.name, res.seqid.num, res.seqid.icode, a.name)
                    if not alternates:
                        key += (len(chosen),)
                    best = chosen.get(key)
                    if best is None or a.occ > best[1].occ:
                        chosen[key] = (res, a)
        atoms = list(chosen.values())
        per_model.append(np.array([[a.pos.x, a.pos.y, a.pos.z] for _, a in atoms]).reshape(-1, 3))
        # Alpha carbons are the CA atoms of any residue, modified ones written as HETATM
        # too, but not calcium ions (residue CA). Not by element: CHARMM-style files
        # left-align names, which makes gemmi read their alpha carbons as calcium.
        ca_flags.append(np.array([a.name == "CA" and res.name != "CA" for res, a in atoms]))
        if not chains:
            chains = [key[0] for key in chosen]
            elements = [a.element.name for _, a in atoms]
    if len({len(x) for x in per_model}) != 1:
        raise PointFileError(f"{p}: models have different atom counts")
    stack = np.stack(per_model)
    recorded_xyz = np.array(recorded).reshape(-1, 3)
    in_order = len(recorded_xyz) == len(stack) * stack.shape[1] and np.allclose(
        recorded_xyz.reshape(stack.shape), stack, rtol=0, atol=1e-6
    )
    context = PdbContext(ca_flags[0], np.array(chains), np.array(elements), bool(in_order))
    return stack, context
