"""Files, selections and single frames of molecular structures and trajectories, through
MDAnalysis: loading a universe, its atoms by selection, a frame's positions and masses, and
where a frame lies in its files (for messages)."""

from __future__ import annotations

import contextlib
import gc
import os
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from shapematch._text import one_line
from shapematch.io import MD_COORDINATES_ONLY as COORDINATES_ONLY
from shapematch.io import PointFileError
from shapematch.io import md_suffix as _suffix

try:
    import MDAnalysis as mda
except ImportError:  # pragma: no cover - the extra is a dev requirement
    raise ImportError(
        "shapematch.md reads trajectories with MDAnalysis: pip install 'shapematch[md]'"
    ) from None

#: Short names and the MDAnalysis selections they stand for. ``ca``: atoms named CA of any
#: residue (modified ones, HETATM, included) but calcium ions (residue CA); ``backbone``:
#: N, CA, C and O of the residues that have such a CA; ``protein``: MDAnalysis's protein
#: residues and those; ``heavy``: every atom but hydrogens (by element where the file has
#: elements, else by name: H…, or a digit then H).
ALIASES = {
    "ca": "name CA and not resname CA",
    "backbone": "name N CA C O and byres (name CA and not resname CA)",
    "protein": "protein or byres (name CA and not resname CA)",
    "heavy": "not element H",
}
_HEAVY_BY_NAME = "not (name H* or name [1-9]H*)"

#: MDAnalysis's format name where it does not tell by the suffix itself.
_FORMATS = {".pdbx": "MMCIF"}


def load(
    path: str | os.PathLike[str],
    *more: str | os.PathLike[str],
    top: str | os.PathLike[str] | None = None,
    unwrap: bool = False,
    coordinates: bool = True,
    own: bool = False,
) -> Any:
    """An MDAnalysis ``Universe`` of ``path`` (and ``more`` trajectory files after it, read
    as one trajectory). ``top`` is the topology: needed for coordinate-only files (DCD, XTC,
    TRR, NetCDF, mdcrd), and where given it is the topology of every file, so that its
    names, masses and bonds apply to an XYZ or PDB too; with ``own``, a file that is a
    topology itself (PDB, GRO, mmCIF, ...: not XYZ, whose names are elements) keeps its own
    (a reference structure). A topology without coordinates (PSF, PRMTOP) as ``path`` is
    the topology of the ``more`` files; a universe without coordinates is refused unless
    ``coordinates=False``. ``unwrap`` makes molecules whole in every frame (MDAnalysis's
    ``unwrap`` transformation), which needs bonds in the topology (TPR, PSF, PRMTOP, a PDB
    with CONECT records).

    Parameters
    ----------
    path : str or os.PathLike
        The structure or trajectory file (or a topology without coordinates).
    *more : str or os.PathLike
        Trajectory files read after ``path``, as one trajectory.
    top : str or os.PathLike, optional
        The topology of every file.
    unwrap : bool
        Make molecules whole in every frame.
    coordinates : bool
        Refuse a universe without coordinates (the default).
    own : bool
        A ``path`` that is a topology keeps its own even with ``top``.

    Returns
    -------
    MDAnalysis.Universe
        The universe.

    Raises
    ------
    PointFileError
        One line naming the file, for anything that cannot be read.

    Examples
    --------
    >>> from MDAnalysisTests.datafiles import PSF, DCD  # MDAnalysis's test files
    >>> from shapematch import md
    >>> u = md.load(PSF, DCD)
    >>> len(u.atoms), len(u.trajectory)
    (3341, 98)
    """
    paths = [Path(p) for p in (path, *more)]
    for p in [*paths, *([Path(top)] if top is not None else [])]:
        if p.is_dir():
            raise PointFileError(f"{p}: is a directory")
        if not p.exists():
            raise PointFileError(f"{p}: no such file")
    if top is not None and not (own and _suffix(paths[0]) not in (*COORDINATES_ONLY, ".xyz")):
        topology = Path(top)
    elif _suffix(paths[0]) in COORDINATES_ONLY:
        raise PointFileError(
            f"{paths[0]}: holds coordinates only; give its topology with --top (top=)"
        )
    else:
        topology = paths[0]
    # The topology file's own coordinates are frames only where it is one of the paths and
    # has any (a PSF or PRMTOP has none).
    trajectory = [p for p in paths if p != topology or _has_coordinates_format(p)]
    if trajectory == [topology]:
        trajectory = []
    kw: dict[str, str] = {}
    if _suffix(topology) in _FORMATS:
        kw["topology_format"] = _FORMATS[_suffix(topology)]
    if trajectory and _suffix(trajectory[0]) in _FORMATS:
        kw["format"] = _FORMATS[_suffix(trajectory[0])]
    where = ", ".join(str(p) for p in dict.fromkeys([topology, *paths]))
    u = _universe(where, str(topology), *map(str, trajectory), **kw)
    if not len(u.atoms):
        raise PointFileError(f"{where}: no atoms")
    if not has_coordinates(u):
        if coordinates:
            raise PointFileError(
                f"{where}: a topology without coordinates; give the frames after it "
                "(or it as --top)"
            )
        return u
    if not len(u.trajectory):
        raise PointFileError(f"{where}: no frames")
    if unwrap:
        make_whole(u)
    return u


def _universe(where: str, *args: str, **kw: str) -> Any:
    # MDAnalysis raises many kinds on a malformed file, and a reader it half built fails
    # again in its __del__ when the error is dropped: that second failure ("Exception
    # ignored in ...") is not the user's, so it is not printed.
    hook = sys.unraisablehook
    sys.unraisablehook = lambda _: None
    try:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # missing elements, dt and the like
                return mda.Universe(*args, **kw)
        except Exception as e:
            message = one_line(e)
        gc.collect()  # the half-built reader, here, while its failure is not printed
    finally:
        sys.unraisablehook = hook
    raise PointFileError(f"{where}: cannot read ({message})")


def has_coordinates(universe: Any) -> bool:
    """Whether ``universe`` has a trajectory (a PSF or PRMTOP alone has none).

    Parameters
    ----------
    universe : MDAnalysis.Universe
        The universe.

    Returns
    -------
    bool
        True where it has coordinates.

    Examples
    --------
    >>> from MDAnalysisTests.datafiles import PSF
    >>> from shapematch import md
    >>> md.has_coordinates(md.load(PSF, coordinates=False))
    False
    """
    # Without one, MDAnalysis raises AttributeError ("No trajectory loaded into Universe").
    return hasattr(universe, "trajectory")


def _has_coordinates_format(path: Path) -> bool:
    from MDAnalysis.coordinates.core import get_reader_for

    try:
        get_reader_for(str(path), format=_FORMATS.get(_suffix(path)))
    except (ValueError, TypeError):
        return False
    return True


def make_whole(universe: Any, atoms: np.ndarray | None = None) -> None:
    """Make whole, in every frame read from now on, the molecules (bonded fragments) that
    hold ``atoms`` (all by default), with MDAnalysis's ``unwrap`` transformation; it needs
    bonds in the topology (TPR, PSF, PRMTOP, PDB CONECT records). Only those fragments are
    unwrapped: all of a solvated system's water costs far more and moves no fitted atom.

    Parameters
    ----------
    universe : MDAnalysis.Universe
        The universe, changed in place.
    atoms : ndarray of int, optional
        The atoms whose molecules are made whole.

    Raises
    ------
    PointFileError
        Where the topology has no bonds.

    Examples
    --------
    >>> from MDAnalysisTests.datafiles import PDB_small  # no bonds: nothing to unwrap by
    >>> from shapematch import md
    >>> try:
    ...     md.make_whole(md.load(PDB_small))
    ... except md.PointFileError as e:
    ...     print(str(e).split(": ", 1)[1].split(" (")[0])
    --unwrap needs bonds in the topology
    """
    if not hasattr(universe, "bonds") or not len(universe.bonds):
        raise PointFileError(
            f"{universe.filename}: --unwrap needs bonds in the topology (TPR, PSF, PRMTOP, "
            "or PDB CONECT records); give one with --top"
        )
    from MDAnalysis import transformations

    group = universe.atoms if atoms is None else universe.atoms[atoms].fragments
    if not isinstance(group, type(universe.atoms)):
        group = sum(group[1:], group[0])
    universe.trajectory.add_transformations(transformations.unwrap(group))


def selection(name: str, universe: Any = None) -> str:
    """The MDAnalysis selection string of ``name``: an alias of :data:`ALIASES` expanded
    (``heavy`` by atom names where ``universe`` has no elements), anything else as is.

    Parameters
    ----------
    name : str
        An alias or an MDAnalysis selection string.
    universe : MDAnalysis.Universe, optional
        The universe it selects in (for ``heavy``).

    Returns
    -------
    str
        The selection string.

    Examples
    --------
    >>> from shapematch import md
    >>> md.selection("ca"), md.selection("resid 1:10")
    ('name CA and not resname CA', 'resid 1:10')
    """
    key = name.strip().lower()
    if key == "heavy" and universe is not None:
        elements = getattr(universe.atoms, "elements", None)
        if elements is None or not all(elements):
            return _HEAVY_BY_NAME
    return ALIASES.get(key, name)


def _one_altloc(universe: Any) -> np.ndarray | None:
    """Mask of the atoms kept where alternate locations exist: one per (chain, residue,
    insertion code, name), highest occupancy, first on a tie; ``None`` where there are
    none (files without alternate locations keep every atom)."""
    atoms = universe.atoms
    alt = getattr(atoms, "altLocs", None)
    if alt is None or not any(alt):
        return None
    chain = getattr(atoms, "chainIDs", None)
    chain = atoms.segids if chain is None else chain
    icode = getattr(atoms, "icodes", np.full(len(atoms), ""))
    occ = getattr(atoms, "occupancies", np.zeros(len(atoms)))
    keys = np.unique(
        np.array([chain, atoms.resids.astype(str), icode, atoms.names], dtype=str).T,
        axis=0,
        return_inverse=True,
    )[1].ravel()
    order = np.lexsort((np.arange(len(atoms)), -np.asarray(occ, dtype=np.float64), keys))
    first = np.ones(len(order), dtype=bool)
    first[1:] = keys[order[1:]] != keys[order[:-1]]
    keep = np.zeros(len(atoms), dtype=bool)
    keep[order[first]] = True
    return keep


def select(universe: Any, name: str) -> np.ndarray:
    """Indices (ascending) of the atoms of ``universe`` that ``name`` selects: ``all``, an
    alias or an MDAnalysis selection string, one atom per alternate-location group.

    Parameters
    ----------
    universe : MDAnalysis.Universe
        The universe.
    name : str
        The selection.

    Returns
    -------
    ndarray of intp
        The atoms' indices.

    Raises
    ------
    PointFileError
        For an empty or malformed selection, or one that selects no atom.

    Examples
    --------
    >>> from MDAnalysisTests.datafiles import PSF, DCD  # MDAnalysis's test files
    >>> from shapematch import md
    >>> u = md.load(PSF, DCD)
    >>> len(md.select(u, "ca"))
    214
    """
    if not name.strip():
        raise PointFileError("empty selection: give atoms to select, or 'all'")
    text = selection(name, universe)
    try:
        idx = universe.select_atoms(text).indices
    except Exception as e:  # MDAnalysis's SelectionError and the errors of attributes
        raise PointFileError(f"selection '{name}': {one_line(e)}") from None
    keep = _one_altloc(universe)
    if keep is not None:
        idx = idx[keep[idx]]
    if not len(idx):
        raise PointFileError(f"no atoms in selection '{name}'")
    return np.asarray(idx, dtype=np.intp)


@contextlib.contextmanager
def quiet() -> Iterator[None]:
    """MDAnalysis's readers warn about a file's oddities frame by frame (a placeholder
    CRYST1 box, no dt, a missing element), which are no failure of the run: not printed.
    Not held across a ``yield``: the caller's own warnings are its own.

    Examples
    --------
    >>> import warnings
    >>> from shapematch import md
    >>> with md.quiet():
    ...     warnings.warn("a placeholder box")
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        yield


def check_finite(
    universe: Any, block: np.ndarray, start: int, atoms: np.ndarray | None = None
) -> None:
    """Raise :class:`~shapematch.io.PointFileError` at the first NaN or infinite coordinate
    of ``block``, the frames ``start, start + 1, ...`` of ``universe`` (of the atoms with
    indices ``atoms``; all by default), named by its file, its frame in that file's own
    count and its atom's index.

    Parameters
    ----------
    universe : MDAnalysis.Universe
        The trajectory the block was read from.
    block : ndarray, shape (frames, k, 3)
        The coordinates.
    start : int
        The index of the block's first frame.
    atoms : ndarray of int, optional
        The atoms of the block's columns.

    Raises
    ------
    PointFileError
        At the first NaN or infinite coordinate.

    Examples
    --------
    >>> import numpy as np
    >>> from MDAnalysisTests.datafiles import PSF, DCD  # MDAnalysis's test files
    >>> from shapematch import md
    >>> u = md.load(PSF, DCD)
    >>> bad = np.zeros((2, 3, 3), dtype=np.float32); bad[1, 2, 0] = np.nan
    >>> try:
    ...     md.check_finite(u, bad, 10)
    ... except md.PointFileError as e:
    ...     print(str(e).split(": ", 1)[1])
    frame 11, atom 2: NaN or infinite coordinate
    """
    # One float64 sum is NaN or infinite exactly where a value is (float32 cannot overflow
    # it); only then are the values searched.
    if np.isfinite(np.sum(block, dtype=np.float64)):
        return
    frame, atom = (int(i) for i in np.argwhere(~np.isfinite(block).all(axis=-1))[0])
    file, local = frame_in_file(universe, start + frame)
    index = atom if atoms is None else int(atoms[atom])
    raise PointFileError(f"{file}: frame {local}, atom {index}: NaN or infinite coordinate")


def frame_in_file(universe: Any, frame: int) -> tuple[str, int]:
    """The file that frame ``frame`` of ``universe``'s trajectory comes from and its index
    there (a trajectory of several files counts on across them).

    Parameters
    ----------
    universe : MDAnalysis.Universe
        The trajectory.
    frame : int
        The frame's index in the whole trajectory.

    Returns
    -------
    file : str
        The file's path.
    index : int
        The frame's index in that file.

    Examples
    --------
    >>> import pathlib
    >>> from MDAnalysisTests.datafiles import PSF, DCD  # MDAnalysis's test files
    >>> from shapematch import md
    >>> u = md.load(PSF, DCD)
    >>> file, index = md.frame_in_file(u, 5)
    >>> pathlib.Path(file).name, index
    ('adk_dims.dcd', 5)
    """
    traj = universe.trajectory
    for reader in getattr(traj, "readers", [traj]):
        if frame < reader.n_frames:
            return str(reader.filename), frame
        frame -= reader.n_frames
    return str(traj.filename), frame


def frame_positions(universe: Any, frame: int) -> np.ndarray:
    """Every atom's position (float64) in frame ``frame`` of ``universe``: ``IndexError`` for
    a frame out of range, :class:`~shapematch.io.PointFileError` naming the file and frame
    for a NaN or infinite coordinate.

    Parameters
    ----------
    universe : MDAnalysis.Universe
        The trajectory.
    frame : int
        The frame, from 0.

    Returns
    -------
    ndarray, shape (atoms, 3)
        float64.

    Examples
    --------
    >>> from MDAnalysisTests.datafiles import PSF, DCD  # MDAnalysis's test files
    >>> from shapematch import md
    >>> u = md.load(PSF, DCD)
    >>> md.frame_positions(u, 0).shape
    (3341, 3)
    """
    count = len(universe.trajectory)
    if not 0 <= frame < count:
        raise IndexError(
            f"frame {frame} out of range: the file has {count} frame" + ("s" if count != 1 else "")
        )
    with quiet():
        universe.trajectory[frame]
    positions = universe.atoms.positions.astype(np.float64)
    check_finite(universe, positions[None], frame)
    return positions


def masses(universe: Any, atoms: np.ndarray) -> np.ndarray | None:
    """The masses (float64) of the atoms ``atoms``, or None where the topology lacks one or
    one is not positive.

    Parameters
    ----------
    universe : MDAnalysis.Universe
        The universe.
    atoms : ndarray of int
        The atoms.

    Returns
    -------
    ndarray or None
        One mass per atom.

    Examples
    --------
    >>> from MDAnalysisTests.datafiles import PSF, DCD  # MDAnalysis's test files
    >>> from shapematch import md
    >>> u = md.load(PSF, DCD)
    >>> md.masses(u, md.select(u, "ca")).round(3)[:3]
    array([12.011, 12.011, 12.011])
    """
    m = getattr(universe.atoms, "masses", None)
    if m is None or not np.all(m[atoms] > 0):
        return None
    return np.asarray(m[atoms], dtype=np.float64)
