"""A point file: its points, and what is needed to write it back transformed."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shapematch.io import _molecular, _npy, _obj, _pdb, _ply, _text, _xyz
from shapematch.io._base import Context, PointFileError, Reorderable, Transform
from shapematch.io._formats import SELECTIONS, detect_format


@dataclass(frozen=True)
class PointFile:
    """Points read from a file, with what is needed to write the file back transformed.

    Parameters
    ----------
    path : Path
        The file read.
    fmt : str
        Its format, one of :data:`FORMATS`.
    points : ndarray
        ``(n, d)``, or ``(frames, n, d)`` when all frames were asked for.
    context : Context
        What the format's reader kept of the file to write it back.
    frames : int
        The number of frames in the file.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from shapematch.io import read_points
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "pair.xyz"
    >>> _ = path.write_text("2\\ntwo atoms\\nC 0 0 0\\nO 0 0 1.2\\n")
    >>> f = read_points(path)
    >>> f.fmt, f.points.shape, f.elements.tolist()
    ('xyz', (2, 3), ['C', 'O'])
    """

    path: Path
    fmt: str
    points: np.ndarray
    context: Context = field(repr=False)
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
        assert isinstance(self.context, Reorderable)
        return self.context.render_reordered(self.path, transform, order)

    def render_models(self, transforms: Sequence[Transform]) -> bytes:
        """A PDB file's bytes with the records of model ``k`` moved by ``transforms[k]``: a
        superposed trajectory in the file's own layout (PDB files only)."""
        if not isinstance(self.context, _pdb.PdbContext):
            raise PointFileError(f"{self.path}: models are written back for PDB files only")
        return self.context.render_models(self.path, transforms)

    def check_reorderable(self) -> None:
        """Raise :class:`PointFileError` unless :meth:`render` can write the atoms in
        another order: text, ``.npy``, XYZ, and PDB files whose records are their atoms
        (no alternate locations)."""
        if self.fmt not in ("text", "npy", "xyz", "pdb"):
            raise PointFileError(
                f"{self.path}: atoms are written in another order for text, .npy, XYZ and "
                f"PDB files only, not {self.fmt.upper()}"
            )
        if isinstance(self.context, _pdb.PdbContext) and not self.context.one_record_per_atom:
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
        if isinstance(self.context, _pdb.PdbContext):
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
    path : str or os.PathLike
        The file.
    fmt : str, optional
        One of :data:`FORMATS`; by default from the extension.
    frame : int
        Which frame (model) of a multi-frame file; out of range is an error.
    all_frames : bool
        Return every frame, ``(frames, n, d)``.
    select : {"all", "ca"}, optional
        PDB only for "ca": alpha carbons (CA atoms that are carbon, ATOM or HETATM).

    Returns
    -------
    PointFile
        The points, and what is needed to write the file back with them moved.

    Raises
    ------
    PointFileError
        For a file that cannot be read, naming the file and the line.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from shapematch.io import read_points
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "triangle.csv"
    >>> _ = path.write_text("0,0\\n1,0\\n0,1\\n")
    >>> read_points(path).points
    array([[0., 0.],
           [1., 0.],
           [0., 1.]])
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
    if isinstance(pf.context, _molecular.MolecularContext):
        return pf.context.select(pf.path, selection or "all")
    if selection in (None, "all"):
        return np.arange(n)
    if selection.lower() not in SELECTIONS:
        raise PointFileError(
            f"{pf.path}: selection '{selection}': point files take {' or '.join(SELECTIONS)}; "
            "MDAnalysis selections are for molecular files"
        )
    if selection != "ca" or not isinstance(pf.context, _pdb.PdbContext):
        raise PointFileError(f"{pf.path}: selection '{selection}' applies to PDB files only")
    idx = np.flatnonzero(pf.context.is_ca)
    if not len(idx):
        raise PointFileError(f"{pf.path}: no atoms in selection '{selection}'")
    return idx


#: The reader of each format: ``read(path) -> (frames, context)``.
_READERS = {
    "text": _text.read,
    "npy": _npy.read,
    "xyz": _xyz.read,
    "pdb": _pdb.read,
    "ply": _ply.read,
    "obj": _obj.read,
    "mmcif": _molecular.read,
    "molecular": _molecular.read,
}
