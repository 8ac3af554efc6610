"""Trajectories streamed chunk by chunk: coordinates read into float32 blocks, the
per-frame RMSD, frames superposed and written back, the RMSF."""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

import numpy as np

import shapematch as sm
from shapematch._procrustes import Pass, iterate
from shapematch._trajectory import apply_into, unconverged
from shapematch._validate import check_weights, count, positive
from shapematch.md._files import check_finite, quiet

_CHUNK_BYTES = 32 << 20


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
