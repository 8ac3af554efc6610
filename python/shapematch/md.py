"""Molecular structures and trajectories, read and written through MDAnalysis (the extra
``shapematch[md]``); the fitting is shapematch's own (:func:`shapematch.superpose`,
:func:`shapematch.align`, :func:`shapematch.rmsd`).

MDAnalysis reads PDB (gzipped too, models as frames), PDBx/mmCIF, GRO, PSF, TPR and PRMTOP
topologies and DCD, XTC, TRR and NetCDF trajectories, picks atoms with its selection
language, and writes XTC, DCD, TRR and NetCDF. Selections are MDAnalysis strings or the
aliases of :data:`ALIASES`; every selection keeps one atom per (chain, residue, insertion
code, name) where a file has alternate locations: the one of highest occupancy, the first
on a tie (the rule of :mod:`shapematch.io`'s PDB reader).

Frames are read in chunks (:func:`chunk_size`: about 32 MiB of float32 coordinates of the
atoms a pass needs), so the memory a pass holds is a small multiple of one chunk, plus the
topology: the RMSD and RMSF passes hold about two chunks of the atoms they read; writing a
superposed trajectory two chunks of every atom (the one being read, its positions read
straight into one array and moved in place, and the one before, which the caller still
holds; velocities and forces as much again each, where the format has them), plus the
transform's working block (at most 2²⁰ values, a chunk where chunks are smaller): measured
3.3 chunks in ``tests/test_md.py`` on a trajectory of 20 chunks of 20 frames.

Examples
--------
>>> import shapematch.md as smd
>>> smd.ALIASES["ca"]
'name CA and not resname CA'
"""

from __future__ import annotations

import contextlib
import gc
import os
import sys
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

import shapematch as sm
from shapematch._procrustes import Pass, iterate
from shapematch._text import one_line
from shapematch._trajectory import apply_into, unconverged
from shapematch._validate import check_weights, count, positive
from shapematch.io import MD_COORDINATES_ONLY as COORDINATES_ONLY
from shapematch.io import MD_SUFFIXES as SUFFIXES
from shapematch.io import PointFileError
from shapematch.io import md_suffix as _suffix

try:
    import MDAnalysis as mda
except ImportError:  # pragma: no cover - the extra is a dev requirement
    raise ImportError(
        "shapematch.md reads trajectories with MDAnalysis: pip install 'shapematch[md]'"
    ) from None

__all__ = [
    "ALIASES",
    "COORDINATES_ONLY",
    "SUFFIXES",
    "Block",
    "MovedChunk",
    "Stamp",
    "check_finite",
    "chunk_size",
    "frame_in_file",
    "frame_positions",
    "has_coordinates",
    "load",
    "make_whole",
    "masses",
    "quiet",
    "read_chunks",
    "rmsd_trace",
    "rmsf",
    "select",
    "selection",
    "superposed_chunks",
    "write_frames",
]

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

_CHUNK_BYTES = 32 << 20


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


def chunk_size(atoms: int) -> int:
    """Frames per chunk: about 32 MiB of float32 coordinates of ``atoms`` atoms.

    Parameters
    ----------
    atoms : int
        Atoms per frame.

    Returns
    -------
    int
        At least 1.

    Examples
    --------
    >>> from shapematch import md
    >>> md.chunk_size(3341), md.chunk_size(10**8)
    (836, 1)
    """
    return max(1, _CHUNK_BYTES // max(1, 12 * atoms))


class Block(NamedTuple):
    """A chunk of frames, from :func:`read_chunks`.

    Attributes
    ----------
    start : int
        The first frame's index.
    times : ndarray or None
        Each frame's time (ps), ``None`` where the format has none.
    coordinates : list of ndarray
        ``(frames, k, 3)`` float32, one per atom set asked for.

    Examples
    --------
    >>> from MDAnalysisTests.datafiles import PSF, DCD  # MDAnalysis's test files
    >>> from shapematch import md
    >>> u = md.load(PSF, DCD)
    >>> block = next(md.read_chunks(u, md.select(u, "ca"), size=10))
    >>> block.start, block.coordinates[0].shape
    (0, (10, 214, 3))
    """

    start: int
    times: np.ndarray | None
    coordinates: list[np.ndarray]


Progress = Callable[[int], None]


def read_chunks(
    universe: Any,
    *atom_sets: np.ndarray,
    size: int | None = None,
    progress: Progress | None = None,
) -> Iterator[Block]:
    """The frames of ``universe``, chunk by chunk, as float32 coordinates of each index
    array in ``atom_sets``.

    Parameters
    ----------
    universe : MDAnalysis.Universe
        The trajectory.
    *atom_sets : ndarray of int
        The atoms of each coordinate array.
    size : int, optional
        Frames per chunk (default :func:`chunk_size` of all the atoms).
    progress : callable, optional
        Called with the chunk's number of frames after each chunk.

    Yields
    ------
    Block
        Each chunk.

    Raises
    ------
    PointFileError
        At a NaN or infinite coordinate (see :func:`check_finite`).

    Examples
    --------
    >>> from MDAnalysisTests.datafiles import PSF, DCD  # MDAnalysis's test files
    >>> from shapematch import md
    >>> u = md.load(PSF, DCD)
    >>> sum(len(b.coordinates[0]) for b in md.read_chunks(u, md.select(u, "all"), size=40))
    98
    """
    traj = universe.trajectory
    size = count(size, "size") if size is not None else chunk_size(sum(map(len, atom_sets)))
    has_time = "time" in traj.ts.data
    for start in range(0, len(traj), size):
        stop = min(start + size, len(traj))
        out = [np.empty((stop - start, len(a), 3), dtype=np.float32) for a in atom_sets]
        times = np.empty(stop - start)
        with quiet():
            for j, ts in enumerate(traj[start:stop]):
                for buf, a in zip(out, atom_sets):
                    buf[j] = ts.positions[a]
                if has_time:  # else MDAnalysis makes one up from dt = 1 ps, with a warning
                    times[j] = ts.time
        for buf, a in zip(out, atom_sets):
            check_finite(universe, buf, start, a)
        if progress is not None:
            progress(stop - start)
        yield Block(start, times if has_time else None, out)


def rmsd_trace(
    universe: Any,
    reference: np.ndarray,
    fit_atoms: np.ndarray,
    atoms: np.ndarray,
    *,
    ref_fit: np.ndarray | None = None,
    weights: np.ndarray | None = None,
    rmsd_weights: np.ndarray | None = None,
    fit: bool = True,
    size: int | None = None,
    progress: Progress | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Per-frame RMSD of ``atoms`` against ``reference`` (their reference positions,
    ``(k, 3)``) after the fit of ``fit_atoms`` onto ``ref_fit`` (their reference positions;
    ``reference`` by default, for the same atoms), weighted by ``weights``;
    with ``fit=False`` as the frames are, neither superposed nor centred.

    Parameters
    ----------
    universe : MDAnalysis.Universe
        The trajectory.
    reference : ndarray, shape (k, 3)
        The reference positions of ``atoms``.
    fit_atoms : ndarray of int
        The atoms fitted.
    atoms : ndarray of int
        The atoms measured.
    ref_fit : ndarray, shape (m, 3), optional
        The reference positions of ``fit_atoms`` (default ``reference``).
    weights : ndarray, shape (m,), optional
        The fit's weights.
    rmsd_weights : ndarray, shape (k,), optional
        The RMSD's weights.
    fit : bool
        Fit each frame first (the default).
    size : int, optional
        Frames per chunk.
    progress : callable, optional
        Called with each chunk's number of frames.

    Returns
    -------
    values : ndarray, shape (frames,)
        The RMSD of each frame.
    times : ndarray or None
        The frames' times, ``None`` where the format has none.

    Examples
    --------
    >>> from MDAnalysisTests.datafiles import PSF, DCD  # MDAnalysis's test files
    >>> from shapematch import md
    >>> u = md.load(PSF, DCD)
    >>> ca = md.select(u, "ca")
    >>> values, times = md.rmsd_trace(u, md.frame_positions(u, 0)[ca], ca, ca)
    >>> len(values), float(values[0]) < 1e-5
    (98, True)
    """
    same = np.array_equal(fit_atoms, atoms)
    target = reference if ref_fit is None else ref_fit
    values: list[np.ndarray] = []
    times: list[np.ndarray | None] = []
    sets = (atoms,) if same or not fit else (fit_atoms, atoms)
    for block in read_chunks(universe, *sets, size=size, progress=progress):
        rep = block.coordinates[-1]
        if not fit:
            v = sm.rmsd(rep, reference, weights=rmsd_weights, superpose=False)
        elif same:
            v = sm.rmsd(rep, reference, weights=weights)
        else:
            f = sm.align(block.coordinates[0], target, weights=weights)
            v = sm.rmsd(f.apply(rep), reference, weights=rmsd_weights, superpose=False)
        values.append(np.asarray(v, dtype=np.float64))
        times.append(block.times)
    stamps = [t for t in times if t is not None]
    return np.concatenate(values), np.concatenate(stamps) if len(stamps) == len(times) else None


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


class Stamp(NamedTuple):
    """What a frame's timestep holds besides its coordinates, kept for the writers.

    Attributes
    ----------
    frame : int
        The frame's index.
    data : dict
        Its timestep's ``data`` (time, step, dt, ...).
    dimensions : ndarray or None
        Its box, ``None`` where it has none.
    has_velocities, has_forces : bool
        Whether it has velocities, forces.

    Examples
    --------
    >>> from MDAnalysisTests.datafiles import PSF, DCD  # MDAnalysis's test files
    >>> from shapematch import md
    >>> u = md.load(PSF, DCD)
    >>> ca = md.select(u, "ca")
    >>> chunk = next(md.superposed_chunks(u, md.frame_positions(u, 0)[ca], ca, size=4))
    >>> chunk.stamps[1].frame, chunk.stamps[1].has_velocities
    (1, False)
    """

    frame: int
    data: dict[str, Any]
    dimensions: np.ndarray | None
    has_velocities: bool
    has_forces: bool


class MovedChunk(NamedTuple):
    """A chunk of frames moved onto the reference, from :func:`superposed_chunks`.

    Attributes
    ----------
    start : int
        The first frame's index.
    positions : ndarray, shape (frames, atoms, 3)
        float32, every atom moved by its frame's ``fit``.
    fit : Alignment
        Each frame's fit.
    velocities, forces : ndarray or None
        Turned with the atoms; ``None`` where no frame has them (rows of frames without
        them are zeros).
    stamps : list of Stamp
        Each frame's.
    timestep : MDAnalysis timestep
        The one that :func:`write_frames` fills with each frame in turn (shared by the
        chunks).

    Examples
    --------
    >>> from MDAnalysisTests.datafiles import PSF, DCD  # MDAnalysis's test files
    >>> from shapematch import md
    >>> u = md.load(PSF, DCD)
    >>> ca = md.select(u, "ca")
    >>> chunk = next(md.superposed_chunks(u, md.frame_positions(u, 0)[ca], ca, size=4))
    >>> chunk.positions.shape, float(chunk.fit.rmsd[0]) < 1e-5
    ((4, 3341, 3), True)
    """

    start: int
    positions: np.ndarray
    fit: sm.Alignment
    velocities: np.ndarray | None
    forces: np.ndarray | None
    stamps: list[Stamp]
    timestep: Any


def _stamp(ts: Any) -> Stamp:
    box = ts.dimensions
    # The values are numbers, but arrays are copied too: a reader may refill them in place.
    data = {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in ts.data.items()}
    return Stamp(
        ts.frame, data, None if box is None else box.copy(), ts.has_velocities, ts.has_forces
    )


def superposed_chunks(
    universe: Any,
    reference: np.ndarray,
    fit_atoms: np.ndarray,
    *,
    weights: np.ndarray | None = None,
    size: int | None = None,
    progress: Progress | None = None,
) -> Iterator[MovedChunk]:
    """Every frame of ``universe`` moved onto ``reference`` (the fit atoms' positions) by
    the fit of ``fit_atoms``, chunk by chunk (:class:`MovedChunk`): the positions are read
    straight into the chunk's array and moved in place; time, step and box are kept, and
    velocities and forces turned with the atoms.

    Parameters
    ----------
    universe : MDAnalysis.Universe
        The trajectory.
    reference : ndarray, shape (k, 3)
        The fit atoms' reference positions.
    fit_atoms : ndarray of int
        The atoms fitted.
    weights : ndarray, shape (k,), optional
        The fit's weights.
    size : int, optional
        Frames per chunk.
    progress : callable, optional
        Called with each chunk's number of frames.

    Yields
    ------
    MovedChunk
        Each chunk, moved.

    Examples
    --------
    >>> from MDAnalysisTests.datafiles import PSF, DCD  # MDAnalysis's test files
    >>> from shapematch import md
    >>> u = md.load(PSF, DCD)
    >>> ca = md.select(u, "ca")
    >>> chunks = md.superposed_chunks(u, md.frame_positions(u, 0)[ca], ca, size=50)
    >>> [len(c.positions) for c in chunks]
    [50, 48]
    """
    traj = universe.trajectory
    n = len(universe.atoms)
    size = count(size, "size") if size is not None else chunk_size(n)
    timestep = traj.ts.copy()
    for start in range(0, len(traj), size):
        stop = min(start + size, len(traj))
        positions = np.empty((stop - start, n, 3), dtype=np.float32)
        extra: dict[str, np.ndarray] = {}
        stamps = []
        with quiet():
            for j, ts in enumerate(traj[start:stop]):
                positions[j] = ts.positions
                for name, present in (
                    ("velocities", ts.has_velocities),
                    ("forces", ts.has_forces),
                ):
                    if present:
                        extra.setdefault(name, np.zeros_like(positions))[j] = getattr(ts, name)
                stamps.append(_stamp(ts))
        check_finite(universe, positions, start)
        fit = sm.superpose(
            positions, reference, fit_atoms=fit_atoms, weights=weights, out=positions
        ).fit
        for values in extra.values():
            apply_into(fit, values, values, translate=False)
        if progress is not None:
            progress(stop - start)
        yield MovedChunk(
            start,
            positions,
            fit,
            extra.get("velocities"),
            extra.get("forces"),
            stamps,
            timestep,
        )


class _Frame(NamedTuple):
    """What MDAnalysis's writers take a frame from: an object with a ``ts``."""

    ts: Any


def write_frames(writer: Any, chunk: MovedChunk, atoms: Any = None) -> None:
    """Write a chunk from :func:`superposed_chunks` with an MDAnalysis writer, frame by
    frame through the chunk's one timestep (its positions copied in, a copy the writers
    make again; no timestep per frame). Writers that take the topology from the atoms
    (PDB) are given ``atoms``, the universe's ``AtomGroup``: its reader's own timestep is
    filled instead (the chunk was read in full, so the reader no longer needs it).

    Parameters
    ----------
    writer : MDAnalysis writer
        Open, for the universe's atoms.
    chunk : MovedChunk
        The frames.
    atoms : MDAnalysis.AtomGroup, optional
        For writers that take the topology from the atoms.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> import MDAnalysis as mda
    >>> from MDAnalysisTests.datafiles import PSF, DCD  # MDAnalysis's test files
    >>> from shapematch import md
    >>> u = md.load(PSF, DCD)
    >>> ca = md.select(u, "ca")
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "fitted.dcd"
    >>> with mda.Writer(str(out), n_atoms=len(u.atoms)) as w:
    ...     for chunk in md.superposed_chunks(u, md.frame_positions(u, 0)[ca], ca):
    ...         md.write_frames(w, chunk)
    >>> len(md.load(PSF, out).trajectory)
    98
    """
    ts = chunk.timestep if atoms is None else atoms.universe.trajectory.ts
    frame = _Frame(ts) if atoms is None else atoms
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # DCD without a box, and the like
        for k, stamp in enumerate(chunk.stamps):
            ts.frame, ts.data, ts.dimensions = stamp.frame, stamp.data, stamp.dimensions
            ts.positions = chunk.positions[k]
            ts.has_velocities = stamp.has_velocities
            if stamp.has_velocities:
                ts.velocities = chunk.velocities[k]  # type: ignore[index]
            ts.has_forces = stamp.has_forces
            if stamp.has_forces:
                ts.forces = chunk.forces[k]  # type: ignore[index]
            writer.write(frame)


def rmsf(
    universe: Any,
    atoms: np.ndarray,
    *,
    weights: np.ndarray | None = None,
    superpose: bool = True,
    reference: np.ndarray | None = None,
    tol: float = 1e-6,
    max_iter: int = 100,
    size: int | None = None,
    progress: Progress | None = None,
) -> np.ndarray:
    """:func:`shapematch.rmsf` of the ``atoms`` of a trajectory, streamed: one pass over
    the frames as given (``superpose=False``) or fitted onto ``reference`` (their
    positions), else a pass per iteration of the average structure and one more.

    Parameters
    ----------
    universe : MDAnalysis.Universe
        The trajectory.
    atoms : ndarray of int
        The atoms fitted and reported.
    weights : ndarray, shape (k,), optional
        The fit's weights.
    superpose : bool
        Fit the frames first (the default).
    reference : ndarray, shape (k, 3), optional
        The positions to fit onto; the iterative average structure by default.
    tol : float
        The average structure's tolerance, as in :func:`shapematch.average_structure`.
    max_iter : int
        Its passes at most.
    size : int, optional
        Frames per chunk.
    progress : callable, optional
        Called with each chunk's number of frames.

    Returns
    -------
    ndarray, shape (k,)
        float64.

    Raises
    ------
    RuntimeError
        Where the average structure does not converge in ``max_iter`` passes.

    Examples
    --------
    >>> from MDAnalysisTests.datafiles import PSF, DCD  # MDAnalysis's test files
    >>> from shapematch import md
    >>> u = md.load(PSF, DCD)
    >>> ca = md.select(u, "ca")
    >>> values = md.rmsf(u, ca)
    >>> values.shape, bool(values.max() > values.min() > 0)
    ((214,), True)
    """
    tol, max_iter = positive(tol, "tol"), count(max_iter, "max_iter")

    def chunks():
        for block in read_chunks(universe, atoms, size=size, progress=progress):
            yield block.coordinates[0]

    def moved(ref):
        for c in chunks():
            yield c if ref is None else sm.superpose(c, ref, weights=weights, out=c).coordinates

    def step(ref: np.ndarray) -> Pass:
        """One pass of the iterative average: every chunk fitted onto ``ref``."""
        total, rmsds = np.zeros((len(atoms), 3)), []
        for c in chunks():
            rmsds.append(sm.superpose(c, ref, weights=weights, out=c).fit.rmsd)
            total += c.sum(axis=0, dtype=np.float64)
        mean = total / sum(map(len, rmsds))
        return Pass(np.concatenate(rmsds), lambda: mean)

    ref = None
    if superpose:
        if reference is None:
            # The iterative average structure (shapematch.average_structure's iteration,
            # streamed), then the frames fitted onto it, as MDAnalysis's recipe does.
            w = check_weights(weights, len(atoms), "fit atom")
            first = next(iter(read_chunks(universe, atoms, size=1))).coordinates[0][0]
            run = iterate(
                step, first, scale=False, weights=w, tol=tol, max_iter=max_iter, until="reference"
            )
            if not run.converged:
                raise unconverged(run.moves, tol, max_iter)
            reference = run.mean
        ref = np.asarray(reference, dtype=np.float64)
    # Sums of deviations from a fixed point near the mean (the first frame), so that the
    # variance does not cancel for atoms far from the origin.
    origin = None
    s1, s2, frames = np.zeros((len(atoms), 3)), np.zeros(len(atoms)), 0
    for c in moved(ref):
        if origin is None:
            origin = c[0].astype(np.float64)
        dev = c - origin
        s1 += dev.sum(axis=0, dtype=np.float64)
        s2 += np.einsum("fij,fij->i", dev, dev, dtype=np.float64)
        frames += len(c)
    m = s1 / frames
    return np.sqrt(np.maximum(s2 / frames - np.einsum("ij,ij->i", m, m), 0.0))
