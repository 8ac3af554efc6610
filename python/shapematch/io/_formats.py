"""The formats, the suffixes that select them, and which paths only MDAnalysis reads."""

from __future__ import annotations

import os
from pathlib import Path

from shapematch.io._base import PointFileError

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
    """The format suffix of a path, lower case, ``.gz`` looked through.

    Parameters
    ----------
    path : str or os.PathLike
        The file's path.

    Returns
    -------
    str
        The suffix with its dot, or ``""`` for a path without one.

    Examples
    --------
    >>> from shapematch.io import md_suffix
    >>> md_suffix("run/traj.XTC"), md_suffix("protein.pdb.gz")
    ('.xtc', '.pdb')
    """
    suffixes = [s.lower() for s in Path(path).suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes = suffixes[:-1]
    return suffixes[-1] if suffixes else ""


def needs_md(path: str | os.PathLike[str]) -> bool:
    """Whether only :mod:`shapematch.md` reads ``path`` (a trajectory, GRO, mmCIF, a
    topology, or any gzipped file).

    Parameters
    ----------
    path : str or os.PathLike
        The file's path.

    Returns
    -------
    bool
        True where MDAnalysis is needed (the extra ``shapematch[md]``).

    Examples
    --------
    >>> from shapematch.io import needs_md
    >>> needs_md("traj.dcd"), needs_md("shape.csv")
    (True, False)
    """
    return md_suffix(path) in MD_SUFFIXES or str(path).lower().endswith(".gz")


def detect_format(path: str | os.PathLike[str]) -> str:
    """The format name for a path, from its extension.

    Parameters
    ----------
    path : str or os.PathLike
        The file's path.

    Returns
    -------
    str
        One of :data:`FORMATS`.

    Raises
    ------
    PointFileError
        For an extension of no known format (naming the known ones).

    Examples
    --------
    >>> from shapematch.io import detect_format
    >>> detect_format("lion.CSV"), detect_format("mesh.ply")
    ('text', 'ply')
    """
    ext = Path(path).suffix.lower()
    for name, exts in FORMATS.items():
        if ext in exts:
            return name
    if ext == ".zarr":
        raise PointFileError(f"{path}: a Zarr store, which shapematch.dask.from_zarr reads")
    known = ", ".join(e for exts in FORMATS.values() for e in exts)
    raise PointFileError(f"{path}: unknown format '{ext or '(no extension)'}'; known: {known}")
