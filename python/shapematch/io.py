"""Reading and writing point sets: plain text/CSV, ``.npy``, XYZ, PDB, PLY and OBJ.

Plain text and XYZ have small tolerant readers here; PDB is read and written with gemmi and
PLY with plyfile (the optional extra ``shapematch[io]``); OBJ vertices are ``v x y z`` lines.
Every writer writes the points in the format they were read from, keeping everything else of
the original file (other columns, atoms, faces, comments), and writes atomically: a temporary
file in the same folder replaces the destination only when complete.

Errors are :class:`PointFileError` (a ``ValueError``) whose message starts with
``file:line:`` where a line is to blame.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FORMATS", "PointFile", "PointFileError", "atomic_write", "read_points", "write_points"]

#: Format names and the file extensions that select them.
FORMATS = {
    "text": (".txt", ".csv", ".dat", ".xy", ".tsv"),
    "npy": (".npy",),
    "xyz": (".xyz",),
    "pdb": (".pdb", ".ent"),
    "ply": (".ply",),
    "obj": (".obj",),
}


class PointFileError(ValueError):
    """A point file could not be read or written; the message names the file (and line)."""


@dataclass(frozen=True)
class PointFile:
    """Points read from a file, with what is needed to write them back in its format.

    ``points`` is ``(n, d)``, or ``(frames, n, d)`` when all frames were asked for.
    """

    path: Path
    fmt: str
    points: np.ndarray
    context: Any = field(default=None, repr=False)


def detect_format(path: str | os.PathLike[str]) -> str:
    """The format name for a path, from its extension."""
    ext = Path(path).suffix.lower()
    for name, exts in FORMATS.items():
        if ext in exts:
            return name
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
        Which frame (model) of a multi-frame XYZ or PDB file.
    all_frames : bool
        Return every frame, ``(frames, n, d)``.
    select : {"ca"}, optional
        PDB only: alpha carbons (atoms named CA) instead of all ATOM/HETATM records.
    """
    p = Path(path)
    fmt = fmt or detect_format(p)
    if select is not None and (fmt != "pdb" or select.lower() != "ca"):
        raise PointFileError(f"{p}: --select {select} applies to PDB files only ('ca')")
    try:
        reader = _READERS[fmt]
    except KeyError:
        raise PointFileError(f"{p}: unknown format '{fmt}'") from None
    try:
        points, context = reader(p, frame, all_frames, select)
    except FileNotFoundError:
        raise PointFileError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise PointFileError(f"{p}: is a directory") from None
    except UnicodeDecodeError:
        raise PointFileError(f"{p}: not a text file") from None
    except OSError as e:
        raise PointFileError(f"{p}: {e.strerror or e}") from None
    points = np.asarray(points, dtype=np.float64)
    if points.shape[-2] == 0:
        raise PointFileError(f"{p}: no points")
    bad = np.argwhere(~np.isfinite(points))
    if len(bad):
        where = context.line_of(tuple(bad[0])) if hasattr(context, "line_of") else None
        loc = f"{p}:{where}" if where else f"{p}"
        raise PointFileError(f"{loc}: coordinate is NaN or infinite")
    return PointFile(p, fmt, points, context)


@dataclass(frozen=True)
class _TextContext:
    lines: list[str]
    rows: list[int]  # line index of each point
    sep: str
    ncols: int

    def line_of(self, index: tuple[int, ...]) -> int:
        return self.rows[index[0]] + 1


def _read_text(p: Path, frame: int, all_frames: bool, select: str | None):
    lines = p.read_text().splitlines()
    rows: list[int] = []
    values: list[list[float]] = []
    sep = ","
    ncols = 0
    for i, raw in enumerate(lines):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if not rows:
            sep = "," if "," in line else " "
        fields = line.replace(",", " ").split()
        try:
            nums = [float(f) for f in fields]
        except ValueError:
            if not values and not rows:
                continue  # a header line
            raise PointFileError(f"{p}:{i + 1}: cannot parse '{raw.strip()}' as numbers") from None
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
        rows.append(i)
        values.append(nums)
    pts = np.array(values, dtype=np.float64).reshape(-1, ncols or 2)
    if all_frames:
        pts = pts[None]
    return pts, _TextContext(lines, rows, sep, ncols)


def _read_npy(p: Path, frame: int, all_frames: bool, select: str | None):
    try:
        a = np.load(p, allow_pickle=False)
    except ValueError as e:
        raise PointFileError(f"{p}: not a readable .npy array ({e})") from None
    if a.dtype.kind not in "fiu":
        raise PointFileError(f"{p}: expected a real array, got dtype {a.dtype}")
    if a.ndim == 2 and a.shape[-1] in (2, 3):
        return (a[None] if all_frames else a), a.dtype
    if a.ndim == 3 and a.shape[-1] in (2, 3):
        if all_frames:
            return a, a.dtype
        if not 0 <= frame < len(a):
            raise PointFileError(f"{p}: frame {frame} out of range (0..{len(a) - 1})")
        return a[frame], a.dtype
    raise PointFileError(f"{p}: expected shape (n, 2|3) or (frames, n, 2|3), got {a.shape}")


@dataclass(frozen=True)
class _XyzContext:
    lines: list[str]
    frames: list[tuple[int, int]]  # (first atom line, atom count) of each frame
    chosen: list[int]

    def line_of(self, index: tuple[int, ...]) -> int:
        f = self.chosen[index[0]] if len(index) == 3 else self.chosen[0]
        return self.frames[f][0] + index[-2] + 1


def _read_xyz(p: Path, frame: int, all_frames: bool, select: str | None):
    lines = p.read_text().splitlines()
    frames: list[tuple[int, int]] = []
    coords: list[np.ndarray] = []
    i = 0
    while i < len(lines):
        if not lines[i].strip():
            i += 1
            continue
        try:
            count = int(lines[i].split()[0])
        except ValueError:
            raise PointFileError(f"{p}:{i + 1}: expected an atom count line") from None
        first = i + 2
        if first + count > len(lines):
            raise PointFileError(f"{p}:{i + 1}: frame announces {count} atoms, file ends early")
        block = np.empty((count, 3))
        for k in range(count):
            fields = lines[first + k].split()
            try:
                block[k] = [float(v) for v in fields[1:4]]
                if len(fields) < 4:
                    raise ValueError
            except ValueError:
                raise PointFileError(
                    f"{p}:{first + k + 1}: expected 'element x y z', got '{lines[first + k]}'"
                ) from None
        frames.append((first, count))
        coords.append(block)
        i = first + count
    if not frames:
        raise PointFileError(f"{p}: no frames")
    if all_frames:
        sizes = {c for _, c in frames}
        if len(sizes) != 1:
            raise PointFileError(f"{p}: frames have different atom counts {sorted(sizes)}")
        return np.stack(coords), _XyzContext(lines, frames, list(range(len(frames))))
    if not 0 <= frame < len(frames):
        raise PointFileError(f"{p}: frame {frame} out of range (0..{len(frames) - 1})")
    return coords[frame], _XyzContext(lines, frames, [frame])


def _read_pdb(p: Path, frame: int, all_frames: bool, select: str | None):
    gemmi = _need("gemmi", "pdb")
    if not p.exists():
        raise FileNotFoundError(p)
    try:
        st = gemmi.read_structure(str(p))
    except (RuntimeError, ValueError) as e:
        raise PointFileError(f"{p}: not a readable PDB file ({e})") from None
    models = list(range(len(st)))
    if not models:
        raise PointFileError(f"{p}: no models")

    def atoms(model):
        return [
            a
            for ch in model
            for res in ch
            for a in res
            if select is None or (a.name == "CA" and not res.het_flag == "H")
        ]

    if all_frames:
        per = [np.array([[a.pos.x, a.pos.y, a.pos.z] for a in atoms(st[m])]) for m in models]
        if len({len(x) for x in per}) != 1:
            raise PointFileError(f"{p}: models have different atom counts")
        return np.stack(per).reshape(len(per), -1, 3), (st, select, models)
    if not 0 <= frame < len(models):
        raise PointFileError(f"{p}: model {frame} out of range (0..{len(models) - 1})")
    pts = np.array([[a.pos.x, a.pos.y, a.pos.z] for a in atoms(st[frame])]).reshape(-1, 3)
    return pts, (st, select, [frame])


def _read_ply(p: Path, frame: int, all_frames: bool, select: str | None):
    plyfile = _need("plyfile", "ply")
    try:
        data = plyfile.PlyData.read(str(p))
        v = data["vertex"]
        pts = np.column_stack([v["x"], v["y"], v["z"]])
    except FileNotFoundError:
        raise
    except Exception as e:  # plyfile raises several kinds on malformed input
        raise PointFileError(f"{p}: not a readable PLY file with vertex x, y, z ({e})") from None
    return (pts[None] if all_frames else pts), data


@dataclass(frozen=True)
class _ObjContext:
    lines: list[str]
    rows: list[int]

    def line_of(self, index: tuple[int, ...]) -> int:
        return self.rows[index[-2]] + 1


def _read_obj(p: Path, frame: int, all_frames: bool, select: str | None):
    lines = p.read_text().splitlines()
    rows, values = [], []
    for i, line in enumerate(lines):
        fields = line.split()
        if fields[:1] == ["v"]:
            try:
                values.append([float(x) for x in fields[1:4]])
                if len(fields) < 4:
                    raise ValueError
            except ValueError:
                raise PointFileError(f"{p}:{i + 1}: expected 'v x y z', got '{line}'") from None
            rows.append(i)
    pts = np.array(values, dtype=np.float64).reshape(-1, 3)
    return (pts[None] if all_frames else pts), _ObjContext(lines, rows)


_READERS = {
    "text": _read_text,
    "npy": _read_npy,
    "xyz": _read_xyz,
    "pdb": _read_pdb,
    "ply": _read_ply,
    "obj": _read_obj,
}


def _fmt(x: float) -> str:
    return f"{x:.10g}"


def write_points(path: str | os.PathLike[str], points: np.ndarray, like: PointFile) -> None:
    """Write ``points`` (shaped like ``like.points``) to ``path`` in ``like``'s format,
    atomically."""
    p = Path(path)
    pts = np.asarray(points, dtype=np.float64)
    if pts.shape != like.points.shape:
        raise PointFileError(f"{p}: points of shape {pts.shape} do not fit {like.points.shape}")
    if like.fmt == "npy":
        atomic_write(p, lambda f: np.save(f, pts.astype(like.context)), binary=True)
    elif like.fmt == "text":
        ctx: _TextContext = like.context
        lines = list(ctx.lines)
        sep = ", " if ctx.sep == "," else " "
        for row, x in zip(ctx.rows, pts):
            lines[row] = sep.join(_fmt(v) for v in x)
        atomic_write(p, lambda f: f.write("\n".join(lines) + "\n"))
    elif like.fmt == "xyz":
        xc: _XyzContext = like.context
        lines = list(xc.lines)
        frames = pts if pts.ndim == 3 else pts[None]
        for f, block in zip(xc.chosen, frames):
            first, _ = xc.frames[f]
            for k, x in enumerate(block):
                element = lines[first + k].split()[0]
                lines[first + k] = f"{element} " + " ".join(_fmt(v) for v in x)
        atomic_write(p, lambda f: f.write("\n".join(lines) + "\n"))
    elif like.fmt == "obj":
        oc: _ObjContext = like.context
        lines = list(oc.lines)
        for row, x in zip(oc.rows, pts.reshape(-1, 3)):
            lines[row] = "v " + " ".join(_fmt(v) for v in x)
        atomic_write(p, lambda f: f.write("\n".join(lines) + "\n"))
    elif like.fmt == "pdb":
        st, select, models = like.context
        st = st.clone()
        frames = pts if pts.ndim == 3 else pts[None]
        gemmi = _need("gemmi", "pdb")
        for m, block in zip(models, frames):
            chosen = [
                a
                for ch in st[m]
                for res in ch
                for a in res
                if select is None or (a.name == "CA" and not res.het_flag == "H")
            ]
            for a, x in zip(chosen, block):
                a.pos = gemmi.Position(*x)
        atomic_write(p, lambda f: f.write(st.make_pdb_string()))
    elif like.fmt == "ply":
        data = like.context
        data["vertex"]["x"] = pts.reshape(-1, 3)[:, 0]
        data["vertex"]["y"] = pts.reshape(-1, 3)[:, 1]
        data["vertex"]["z"] = pts.reshape(-1, 3)[:, 2]
        atomic_write(p, lambda f: data.write(f), binary=True)
    else:  # pragma: no cover - _READERS and this list are the same set
        raise PointFileError(f"{p}: cannot write format '{like.fmt}'")


def atomic_write(path: Path, write, binary: bool = False) -> None:
    """Write through a temporary file in the destination's folder, then rename over it."""
    folder = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as e:
        raise PointFileError(f"{path}: cannot write ({e.strerror or e})") from None
    try:
        with os.fdopen(fd, "wb" if binary else "w") as f:
            write(f)
        os.replace(tmp, path)
    except OSError as e:
        os.unlink(tmp)
        raise PointFileError(f"{path}: cannot write ({e.strerror or e})") from None
    except BaseException:
        os.unlink(tmp)
        raise
