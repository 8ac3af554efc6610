"""Reading point sets from files, and writing a file back with its points transformed.

Formats: plain text/CSV, ``.npy``, XYZ (extended XYZ too), PDB, PLY and OBJ. PDB is parsed
with gemmi and PLY with plyfile (the optional extra ``shapematch[io]``); text, XYZ and OBJ are
whitespace-separated numbers and are tokenised here.

A file is written back by :meth:`PointFile.render`: the original bytes with the coordinate
fields replaced and nothing else changed, so other columns, atoms, records, faces, colours,
comments and line endings survive. Fixed-column PDB keeps its columns (``%8.3f``); free-form
text is written with enough digits to round-trip the dtype (17 significant for float64, 9
for float32), or the original's digits where those are more. Integer coordinates (``.npy``,
PLY) are written as floating point, never wrapped: only the dtype or property type in the
header changes, and :meth:`render` says so.

Errors are :class:`PointFileError` (a ``ValueError``), one line, starting with ``file:line:``
where a line is to blame.
"""

from __future__ import annotations

import io
import os
import re
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "FORMATS",
    "MD_COORDINATES_ONLY",
    "MD_SUFFIXES",
    "SELECTIONS",
    "PointFile",
    "PointFileError",
    "md_suffix",
    "needs_md",
    "read_points",
]

#: Format names and the file extensions that select them.
FORMATS = {
    "text": (".txt", ".csv", ".dat", ".xy", ".tsv"),
    "npy": (".npy",),
    "xyz": (".xyz",),
    "pdb": (".pdb", ".ent"),
    "ply": (".ply",),
    "obj": (".obj",),
    # Through MDAnalysis (the extra shapematch[md]): structures that are their own
    # topology, and any gzipped structure.
    "mmcif": (".cif", ".mmcif", ".pdbx"),
    "molecular": (".gro", ".tpr", ".gz"),
}

#: Atom selections: every atom, or (PDB) alpha carbons.
SELECTIONS = ("all", "ca")

#: Trajectory formats without a topology (read by :mod:`shapematch.md`, with one).
MD_COORDINATES_ONLY = (".dcd", ".xtc", ".trr", ".nc", ".ncdf", ".mdcrd")

#: Suffixes only :mod:`shapematch.md` (MDAnalysis) reads; gzipped files go there too.
MD_SUFFIXES = (
    *MD_COORDINATES_ONLY,
    ".gro",
    ".cif",
    ".mmcif",
    ".pdbx",
    ".psf",
    ".tpr",
    ".prmtop",
    ".parm7",
)


def md_suffix(path: str | os.PathLike[str]) -> str:
    """The format suffix of a path, lower case, ``.gz`` looked through."""
    suffixes = [s.lower() for s in Path(path).suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes = suffixes[:-1]
    return suffixes[-1] if suffixes else ""


def needs_md(path: str | os.PathLike[str]) -> bool:
    """Whether only :mod:`shapematch.md` reads ``path`` (a trajectory, GRO, mmCIF, a
    topology, or any gzipped file)."""
    return md_suffix(path) in MD_SUFFIXES or str(path).lower().endswith(".gz")


Transform = Callable[[np.ndarray], np.ndarray]

_BOM = b"\xef\xbb\xbf"
_FLOAT_DIGITS = {2: 5, 4: 9, 8: 17}  # significant digits that round-trip each float size


class PointFileError(ValueError):
    """A point file could not be read or written; the message names the file (and line)."""


def _one_line(msg: object) -> str:
    """Library messages (gemmi's among them) can span lines; the CLI prints one."""
    return " ".join(str(msg).split())


@dataclass(frozen=True)
class PointFile:
    """Points read from a file, with what is needed to write the file back transformed.

    ``points`` is ``(n, d)``, or ``(frames, n, d)`` when all frames were asked for; ``atoms``
    holds the indices of the selected atoms among the file's atoms (all of them unless a
    selection was asked for), ``frames`` the number of frames in the file.
    """

    path: Path
    fmt: str
    points: np.ndarray
    context: Any = field(default=None, repr=False)
    frames: int = 1

    def select(self, selection: str | None) -> np.ndarray:
        """Indices into ``points`` (axis -2) of ``selection`` ("all", "ca")."""
        return _selection(self, selection)

    @property
    def elements(self) -> np.ndarray | None:
        """The element of each atom of the file (XYZ: the species column, capitalised as
        ``Cl``, atomic numbers as symbols; PDB: gemmi's element), or None for formats
        without elements."""
        return getattr(self.context, "elements", None)

    def render(
        self, transform: Transform, order: np.ndarray | None = None
    ) -> tuple[bytes, str | None]:
        """The file's bytes with ``transform`` applied to every coordinate of every atom
        and frame, and a note when the coordinates' type had to change (else None).

        ``order`` (indices into the file's atoms) lists the atoms in another order: the
        written file's atom ``j`` is this file's atom ``order[j]``, its whole line (record)
        moved, in every frame. Text, ``.npy``, XYZ and PDB files only (mesh faces refer to
        their vertices by position)."""
        if order is None:
            return self.context.render(self.path, transform)
        order = np.asarray(order)
        n = self.points.shape[-2]
        if order.shape != (n,) or not np.array_equal(np.sort(order), np.arange(n)):
            raise ValueError(f"order must be a permutation of the {n} atoms")
        self.check_reorderable()
        return self.context.render_reordered(self.path, transform, order)

    def check_reorderable(self) -> None:
        """Raise :class:`PointFileError` unless :meth:`render` can write the atoms in
        another order: text, ``.npy``, XYZ, and PDB files whose records are their atoms
        (no alternate locations)."""
        if self.fmt not in ("text", "npy", "xyz", "pdb"):
            raise PointFileError(
                f"{self.path}: atoms are written in another order for text, .npy, XYZ and "
                f"PDB files only, not {self.fmt.upper()}"
            )
        if self.fmt == "pdb" and not self.context.one_record_per_atom:
            raise PointFileError(
                f"{self.path}: its ATOM/HETATM records are not its atoms one by one, in order "
                "(alternate locations): they cannot be written in another order"
            )

    def normals(self) -> np.ndarray | None:
        """The file's own per-point normals ``(n, 3)`` (a PLY's vertex ``nx``, ``ny``,
        ``nz``), or None where it has none."""
        data = getattr(self.context, "data", None)
        if self.fmt != "ply" or data is None:
            return None
        v = data["vertex"]
        if not {"nx", "ny", "nz"} <= {prop.name for prop in v.properties}:
            return None
        return np.column_stack([v["nx"], v["ny"], v["nz"]]).astype(np.float64)

    def edges(self, indices: np.ndarray) -> np.ndarray:
        """The lines a figure of the atoms ``indices`` draws, as ``(k, 2)`` positions into
        ``indices``: a PDB file's trace, consecutive atoms of a chain joined; a mesh's
        (OBJ, PLY faces) edges between the atoms both ends of which are drawn; none for
        bare points, whose order says nothing about which are neighbours."""
        indices = np.asarray(indices)
        if self.fmt == "pdb":
            chain = self.context.chain[indices]
            k = np.flatnonzero(chain[1:] == chain[:-1])
            return np.column_stack([k, k + 1])
        mesh = getattr(self.context, "edges", None)
        if mesh is None or not len(mesh):
            return np.zeros((0, 2), dtype=np.intp)
        position = np.full(self.points.shape[-2], -1)
        position[indices] = np.arange(len(indices))
        kept = position[mesh]
        return kept[np.all(kept >= 0, axis=1)]


def _face_edges(faces: list[np.ndarray], n: int) -> np.ndarray:
    """The undirected edges of polygons given as vertex-index arrays, each once."""
    pairs = [np.column_stack([f, np.roll(f, -1)]) for f in faces if len(f) >= 2]
    if not pairs:
        return np.zeros((0, 2), dtype=np.intp)
    e = np.sort(np.concatenate(pairs), axis=1)
    e = e[(e[:, 0] != e[:, 1]) & (e >= 0).all(axis=1) & (e < n).all(axis=1)]
    return np.unique(e, axis=0)


def detect_format(path: str | os.PathLike[str]) -> str:
    """The format name for a path, from its extension."""
    ext = Path(path).suffix.lower()
    for name, exts in FORMATS.items():
        if ext in exts:
            return name
    if ext == ".zarr":
        raise PointFileError(f"{path}: a Zarr store is read with --dask")
    known = ", ".join(e for exts in FORMATS.values() for e in exts)
    raise PointFileError(f"{path}: unknown format '{ext or '(no extension)'}'; known: {known}")


def _need(module: str, fmt: str):
    try:
        return __import__(module)
    except ImportError:
        raise PointFileError(
            f"reading {fmt.upper()} files needs {module}: pip install 'shapematch[io]'"
        ) from None


def read_points(
    path: str | os.PathLike[str],
    *,
    fmt: str | None = None,
    frame: int = 0,
    all_frames: bool = False,
    select: str | None = None,
) -> PointFile:
    """Read the points of ``path``.

    Parameters
    ----------
    fmt : str, optional
        One of :data:`FORMATS`; by default from the extension.
    frame : int
        Which frame (model) of a multi-frame file; out of range is an error.
    all_frames : bool
        Return every frame, ``(frames, n, d)``.
    select : {"all", "ca"}, optional
        PDB only for "ca": alpha carbons (CA atoms that are carbon, ATOM or HETATM).
    """
    p = Path(path)
    fmt = fmt or detect_format(p)
    try:
        reader = _READERS[fmt]
    except KeyError:
        raise PointFileError(f"{p}: unknown format '{fmt}'") from None
    try:
        if p.is_dir():
            raise IsADirectoryError
        stack, context = reader(p)
    except FileNotFoundError:
        raise PointFileError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise PointFileError(f"{p}: is a directory") from None
    except UnicodeDecodeError:
        raise PointFileError(f"{p}: not a UTF-8 text file") from None
    except OSError as e:
        raise PointFileError(f"{p}: {e.strerror or e}") from None
    stack = np.asarray(stack, dtype=np.float64)
    frames = len(stack)
    if stack.shape[-2] == 0:
        raise PointFileError(f"{p}: no points")
    if not all_frames and not 0 <= frame < frames:
        raise PointFileError(
            f"{p}: frame {frame} out of range: the file has {frames} frame"
            + ("s" if frames != 1 else "")
        )
    bad = np.argwhere(~np.isfinite(stack if all_frames else stack[frame]))
    if len(bad):
        f, atom = (bad[0][0], bad[0][1]) if all_frames else (frame, bad[0][0])
        where = context.line_of(int(f), int(atom))
        raise PointFileError(f"{p}:{where}: coordinate is NaN or infinite")
    pf = PointFile(p, fmt, stack if all_frames else stack[frame], context, frames)
    if select not in (None, "all"):
        idx = pf.select(select)
        pf = PointFile(p, fmt, pf.points[..., idx, :], context, frames)
    return pf


def _selection(pf: PointFile, selection: str | None) -> np.ndarray:
    n = pf.points.shape[-2]
    if isinstance(pf.context, _MolecularContext):
        return pf.context.select(pf.path, selection or "all")
    if selection in (None, "all"):
        return np.arange(n)
    if selection.lower() not in SELECTIONS:
        raise PointFileError(
            f"{pf.path}: selection '{selection}': point files take {' or '.join(SELECTIONS)}; "
            "MDAnalysis selections are for molecular files"
        )
    if selection != "ca" or pf.fmt != "pdb":
        raise PointFileError(f"{pf.path}: selection '{selection}' applies to PDB files only")
    idx = np.flatnonzero(pf.context.is_ca)
    if not len(idx):
        raise PointFileError(f"{pf.path}: no atoms in selection '{selection}'")
    return idx


# --- free-form text: tokens located by their spans, replaced in place -------------------

_TOKEN = re.compile(r"[^\s,;]+")

#: A number as the text formats define it, what ``numpy.loadtxt`` reads: ASCII digits with
#: an optional sign, decimal point and exponent, or inf/infinity/nan in any case. Not
#: Python's ``float`` syntax, which also takes ``1_0`` (as 10) and non-ASCII digits.
_NUMBER = re.compile(
    r"[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|inf(?:inity)?|nan)",
    re.IGNORECASE | re.ASCII,
)


def _number(token: str) -> float:
    """One coordinate token as a float; ``ValueError`` naming it where it is no number."""
    if not _NUMBER.fullmatch(token):
        raise ValueError(f"'{token}' is not a number")
    return float(token)


def _python_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _decode(p: Path) -> tuple[bytes, str]:
    """The BOM (kept on writing, never read as data) and the text."""
    raw = p.read_bytes()
    bom = _BOM if raw.startswith(_BOM) else b""
    return bom, raw[len(bom) :].decode("utf-8")


def _sig_digits(token: str) -> int:
    mantissa = re.split("[eE]", token)[0].lstrip("+-")
    return len(mantissa.replace(".", "").lstrip("0"))


@dataclass
class _Spans:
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
        values = np.array([_number(t) for t in originals]).reshape(-1, self.dims)
        moved = np.asarray(transform(values), dtype=np.float64).reshape(-1)
        # Right to left within a line, so that earlier spans keep their offsets.
        order = sorted(range(len(self.spans)), key=lambda k: (self.spans[k][0], -self.spans[k][1]))
        for k in order:
            i, a, b = self.spans[k]
            # Text holds no dtype: its values are read as float64.
            digits = max(_FLOAT_DIGITS[8], _sig_digits(originals[k]))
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


# Element symbols by atomic number, for XYZ files that give numbers.
_SYMBOLS = (
    "H He Li Be B C N O F Ne Na Mg Al Si P S Cl Ar K Ca Sc Ti V Cr Mn Fe Co Ni Cu Zn Ga Ge "
    "As Se Br Kr Rb Sr Y Zr Nb Mo Tc Ru Rh Pd Ag Cd In Sn Sb Te I Xe Cs Ba La Ce Pr Nd Pm Sm "
    "Eu Gd Tb Dy Ho Er Tm Yb Lu Hf Ta W Re Os Ir Pt Au Hg Tl Pb Bi Po At Rn Fr Ra Ac Th Pa U "
    "Np Pu Am Cm Bk Cf Es Fm Md No Lr Rf Db Sg Bh Hs Mt Ds Rg Cn Nh Fl Mc Lv Ts Og"
).split()


def _element(token: str) -> str:
    """An XYZ species as a symbol capitalised like ``Cl``; atomic numbers become symbols."""
    if token.isascii() and token.isdigit() and 1 <= int(token) <= len(_SYMBOLS):
        return _SYMBOLS[int(token) - 1]
    return token[:1].upper() + token[1:].lower()


def _read_text(p: Path):
    bom, text = _decode(p)
    lines = text.split("\n")
    spans: list[tuple[int, int, int]] = []
    values: list[float] = []
    ncols = 0
    for i, raw in enumerate(lines):
        data = raw.split("#", 1)[0]
        tokens = list(_TOKEN.finditer(data))
        if not tokens:
            continue
        try:
            nums = [_number(t.group()) for t in tokens]
        except ValueError as e:
            # A header line has a word in it; '1_0 1 1', numbers to Python, is an error.
            if not spans and not all(_python_number(t.group()) for t in tokens):
                continue
            raise PointFileError(
                f"{p}:{i + 1}: cannot parse '{_one_line(raw)}' as numbers ({e})"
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
    return pts, _Spans(bom, lines, spans, ncols or 2)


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


def _read_xyz(p: Path):
    bom, text = _decode(p)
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
            words = list(_TOKEN.finditer(lines[k]))
            tokens = words[col : col + 3]
            try:
                if len(tokens) < 3:
                    raise ValueError
                for t in tokens:
                    _number(t.group())
            except ValueError:
                raise PointFileError(
                    f"{p}:{k + 1}: expected 'element x y z', got '{_one_line(lines[k])}'"
                ) from None
            spans += [(k, t.start(), t.end()) for t in tokens]
            if not counts:  # the first frame names the atoms
                if species is not None and species < len(words):
                    elements.append(_element(words[species].group()))
                else:
                    elements.append(None)
        counts.append(count)
        i = first + count
    if not counts:
        raise PointFileError(f"{p}: no frames")
    if len(set(counts)) != 1:
        raise PointFileError(f"{p}: frames have different atom counts {sorted(set(counts))}")
    values = [_number(lines[k][a:b]) for k, a, b in spans]
    named = np.array(elements) if None not in elements else None
    ctx = _Spans(bom, lines, spans, 3, frame_count=len(counts), elements=named)
    return np.array(values).reshape(len(counts), counts[0], 3), ctx


def _read_obj(p: Path):
    bom, text = _decode(p)
    lines = text.split("\n")
    spans: list[tuple[int, int, int]] = []
    faces: list[np.ndarray] = []
    for i, line in enumerate(lines):
        tokens = list(_TOKEN.finditer(line.split("#", 1)[0]))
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
                _number(t.group())
        except ValueError:
            raise PointFileError(
                f"{p}:{i + 1}: expected 'v x y z', got '{_one_line(line)}'"
            ) from None
        spans += [(i, t.start(), t.end()) for t in xyz]
    values = [_number(lines[k][a:b]) for k, a, b in spans]
    n = len(values) // 3
    edges = _face_edges(faces, n)
    return np.array(values).reshape(1, -1, 3), _Spans(bom, lines, spans, 3, edges=edges)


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


# --- .npy: the original header and order, the transformed data -------------------------


@dataclass(frozen=True)
class _NpyContext:
    header: bytes  # magic and header of the original, kept when the dtype stays
    dtype: np.dtype
    shape: tuple[int, ...]
    fortran: bool

    def line_of(self, frame: int, atom: int) -> str:
        return f"[{frame}, {atom}]" if len(self.shape) == 3 else f"[{atom}]"

    def render(self, path: Path, transform: Transform) -> tuple[bytes, str | None]:
        a = np.load(path, allow_pickle=False)
        d = a.shape[-1]
        moved = np.asarray(transform(a.reshape(-1, d).astype(np.float64))).reshape(a.shape)
        if self.dtype.kind == "f":
            data = moved.astype(self.dtype)
            # A Fortran-ordered array's bytes are those of its transpose in C order.
            return self.header + (data.T if self.fortran else data).tobytes(), None
        buf = io.BytesIO()
        np.save(buf, moved.astype(np.float64))
        note = f"{path} holds {self.dtype} coordinates: written as float64"
        return buf.getvalue(), note

    def render_reordered(
        self, path: Path, transform: Transform, order: np.ndarray
    ) -> tuple[bytes, str | None]:
        def moved_in_order(points: np.ndarray) -> np.ndarray:
            # Rows come frame by frame: each frame's atoms put in order.
            p = np.asarray(transform(points)).reshape(-1, len(order), points.shape[-1])
            return p[:, order].reshape(points.shape)

        return self.render(path, moved_in_order)


def _read_npy(p: Path):
    with open(p, "rb") as fh:
        magic = fh.read(6)
        fh.seek(0)
        if magic[:4] == b"PK\x03\x04":
            raise PointFileError(f"{p}: an .npz archive, not a .npy array")
        try:
            version = np.lib.format.read_magic(fh)
            read_header = (
                np.lib.format.read_array_header_1_0
                if version == (1, 0)
                else np.lib.format.read_array_header_2_0
            )
            _, fortran, dtype = read_header(fh)
            size = fh.tell()
            fh.seek(0)
            header = fh.read(size)
        except ValueError as e:
            raise PointFileError(f"{p}: not a .npy array ({_one_line(e)})") from None
    if dtype.kind not in "fiu":
        raise PointFileError(f"{p}: expected real coordinates, got dtype {dtype}")
    try:
        a = np.load(p, allow_pickle=False)
    except ValueError as e:
        raise PointFileError(f"{p}: not a readable .npy array ({_one_line(e)})") from None
    if a.ndim not in (2, 3) or a.shape[-1] not in (2, 3):
        raise PointFileError(f"{p}: expected shape (n, 2|3) or (frames, n, 2|3), got {a.shape}")
    ctx = _NpyContext(header, dtype, a.shape, fortran)
    return (a[None] if a.ndim == 2 else a), ctx


# --- PDB: gemmi decides the atoms; the writer replaces columns 31-54 of every record -----


def _pdb_records(lines: list[str]) -> list[int]:
    return [i for i, line in enumerate(lines) if line[:6] in ("ATOM  ", "HETATM")]


@dataclass(frozen=True)
class _PdbContext:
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
        bom = _BOM if data.startswith(_BOM) else b""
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
    bom = _BOM if raw.startswith(_BOM) else b""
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


def _read_pdb(p: Path):
    gemmi = _need("gemmi", "pdb")
    if not p.exists():
        raise FileNotFoundError(p)
    try:
        st = gemmi.read_structure(str(p))
    except (RuntimeError, ValueError) as e:
        raise PointFileError(f"{p}: not a readable PDB file ({_one_line(e)})") from None
    if len(st) == 0:
        raise PointFileError(f"{p}: no atoms")
    # The writer reads every record's columns 31-54: a bad one is named by its line here.
    lines = p.read_bytes().decode("utf-8", errors="surrogateescape").split("\n")
    recorded = []
    for i in _pdb_records(lines):
        try:
            xyz = [_number(lines[i][c : c + 8].strip()) for c in (30, 38, 46)]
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
    context = _PdbContext(ca_flags[0], np.array(chains), np.array(elements), bool(in_order))
    return stack, context


# --- PLY: plyfile reads; ASCII bodies are substituted token by token ---------------------


@dataclass(frozen=True)
class _PlyContext:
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
            return self._render_text(header, body, moved, ints, types), note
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
            [_ply_element(plyfile, e, vdata) if e.name == "vertex" else e for e in self.data],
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

    def _render_text(self, header: bytes, body: bytes, moved, ints, types) -> bytes:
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
        tokens = _TOKEN.finditer(text)
        for element in self.data.elements:
            for row in range(element.count):
                for prop in element.properties:
                    t = next(tokens)
                    counted = [t]
                    if hasattr(prop, "len_dtype"):  # a list: its length, then its items
                        counted += [next(tokens) for _ in range(int(t.group()))]
                    if element.name == "vertex" and prop.name in "xyz" and len(prop.name) == 1:
                        k = "xyz".index(prop.name)
                        size = types[prop.name].itemsize if prop.name not in ints else 8
                        digits = max(_FLOAT_DIGITS[size], _sig_digits(t.group()))
                        pieces += [text[pos : t.start()], f"{moved[row, k]:.{digits}g}"]
                        pos = t.end()
        pieces.append(text[pos:])
        return head.encode("ascii") + "".join(pieces).encode("ascii")


def _ply_element(plyfile, element, data):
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


def _read_ply(p: Path):
    plyfile = _need("plyfile", "ply")
    raw = p.read_bytes()
    try:
        data = plyfile.PlyData.read(io.BytesIO(raw))
        v = data["vertex"]
        pts = np.column_stack([v["x"], v["y"], v["z"]])
        header_len = _ply_header_length(raw)
    except Exception as e:  # plyfile raises several kinds on malformed input
        raise PointFileError(
            f"{p}: not a readable PLY file with vertex x, y, z ({_one_line(e)})"
        ) from None
    return pts[None], _PlyContext(data, header_len, data.text, _ply_edges(data, len(pts)))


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
    return _face_edges([np.asarray(f, dtype=np.intp) for f in face[prop]], n)


class _MolecularContext:
    """A structure read through :mod:`shapematch.md`: its universe selects the atoms;
    an mmCIF file is written back by its ``_atom_site.Cartn_x/y/z`` values alone, a GRO
    file by its coordinate columns, any other structure by MDAnalysis's writer for its
    format."""

    def __init__(self, universe: Any, fields: _CifSites | _GroColumns | None) -> None:
        self.universe, self.fields = universe, fields
        elements = getattr(universe.atoms, "elements", None)
        self.elements: np.ndarray | None = None
        if elements is not None and all(elements):
            self.elements = np.array([_element(e) for e in elements])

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

    _TOKEN = re.compile(rb"""'[^']*'(?=\s|$)|"[^"]*"(?=\s|$)|^;.*?^;|#[^\n]*|\S+""", re.M | re.S)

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
            for m in self._TOKEN.finditer(raw, start.end()):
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


def _read_molecular(p: Path):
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
    return stack, _MolecularContext(u, fields)


_READERS = {
    "text": _read_text,
    "npy": _read_npy,
    "xyz": _read_xyz,
    "pdb": _read_pdb,
    "ply": _read_ply,
    "obj": _read_obj,
    "mmcif": _read_molecular,
    "molecular": _read_molecular,
}
