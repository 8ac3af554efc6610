"""What the commands share: the one-line failure, reading inputs, selections, weights."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from shapematch._text import one_line
from shapematch.io import (
    MD_COORDINATES_ONLY,
    SELECTIONS,
    PointFile,
    PointFileError,
    md_suffix,
    read_points,
)

FAIL = 2


class Failure(click.ClickException):
    """An expected failure: one line on stderr, exit status 2."""

    exit_code = FAIL

    def show(self, file=None) -> None:
        click.echo(f"shapematch: error: {one_line(self.message)}", err=True)


def console(stderr: bool = False):
    from rich.console import Console

    # soft_wrap: lines are never broken at the (guessed, 80 when piped) width, which would
    # split paths and numbers.
    return Console(stderr=stderr, highlight=False, soft_wrap=True)


def note(message: str) -> None:
    click.echo(f"shapematch: {message}", err=True)


def read(path: str, **kw) -> PointFile:
    if Path(path).suffix.lower() == ".zarr":
        raise Failure(f"{path}: a Zarr store is read with --dask")
    try:
        return read_points(path, **kw)
    except PointFileError as e:
        raise Failure(str(e)) from None


def _selection_name(ctx, param, value: str | None) -> str | None:
    """The point files' names (all, ca) in any case; MDAnalysis strings as given."""
    if value is not None and value.strip().lower() in SELECTIONS:
        return value.strip().lower()
    if value is not None and not value.strip():
        raise click.BadParameter("empty selection: give atoms to select, or 'all'")
    return value


select_option = click.option(
    "--select",
    default="all",
    show_default=True,
    callback=_selection_name,
    help="Atoms the RMSD is reported on: all, ca (PDB alpha carbons), or for mmCIF, GRO, "
    "TPR and gzipped structures (through MDAnalysis) one of its selection strings.",
)
fit_select_option = click.option(
    "--fit-select",
    callback=_selection_name,
    help="Atoms that decide the fit (default: --select); as --select.",
)


@dataclass(frozen=True)
class Selections:
    """Indices (into a file's atoms) of the fit atoms and of the RMSD atoms."""

    fit: np.ndarray
    report: np.ndarray


def selections(pf: PointFile, select: str, fit_select: str | None) -> Selections:
    try:
        return Selections(pf.select(fit_select or select), pf.select(select))
    except PointFileError as e:
        raise Failure(str(e)) from None


def read_weights(path: str, count: int) -> np.ndarray:
    """One weight per fit atom from a text file (one number per line, ``#`` comments)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # an empty file warns: that is an error here
            w = np.loadtxt(path, ndmin=2, comments="#")
    except FileNotFoundError:
        raise Failure(f"{path}: no such file") from None
    except IsADirectoryError:
        raise Failure(f"{path}: is a directory") from None
    except OSError as e:
        raise Failure(f"{path}: {e.strerror or e}") from None
    except UserWarning:
        raise Failure(f"{path}: no weights") from None
    except ValueError as e:
        raise Failure(f"{path}: cannot parse weights ({one_line(e)})") from None
    if w.shape[1] != 1:
        raise Failure(f"{path}: expected one weight per line, got {w.shape[1]} columns")
    w = w[:, 0]
    if len(w) != count:
        raise Failure(f"{path}: {len(w)} weights for {count} fit atoms")
    return w


# --- trajectories through MDAnalysis (shapematch.md, the extra shapematch[md]) ----------

MD_SELECT_HELP = (
    "all, ca, backbone, heavy, protein, or an MDAnalysis selection string (ca: PDB alpha "
    "carbons without MDAnalysis)"
)

md_select_option = click.option(
    "--select", default="all", show_default=True, help=f"Atoms the RMSD is on: {MD_SELECT_HELP}."
)
md_fit_select_option = click.option(
    "--fit-select", help="Atoms that decide the fit (default: --select); as --select."
)
top_option = click.option(
    "--top",
    type=click.Path(dir_okay=False),
    help="Topology (PSF, TPR, PRMTOP, PDB, GRO, ...) of the frames: needed for "
    "coordinate-only files (DCD, XTC, TRR, NetCDF, mdcrd), and it gives an XYZ or PDB its "
    "names, masses and bonds too; default: REFERENCE, where it is one.",
)
ref_frame_option = click.option(
    "--ref-frame", type=int, default=0, show_default=True, help="Frame of REFERENCE to fit onto."
)
mass_option = click.option(
    "--mass-weighted", is_flag=True, help="Weigh atoms by the topology's masses."
)
chunk_option = click.option(
    "--chunk",
    "per_chunk",
    type=click.IntRange(min=1),
    metavar="N",
    help="Frames read at a time through MDAnalysis (default: about 32 MiB of coordinates); "
    "memory grows with it.",
)
unwrap_option = click.option(
    "--unwrap",
    is_flag=True,
    help="Make the molecules of the selected atoms whole across periodic boundaries first "
    "(needs bonds in the topology).",
)


def default_top(reference: str, top: str | None) -> str | None:
    """--top, or else REFERENCE where it is a topology itself (PDB, GRO, mmCIF, ...)."""
    if top is not None or md_suffix(reference) in MD_COORDINATES_ONLY:
        return top
    return reference


def md():
    """``shapematch.md``, or a one-line failure naming the extra."""
    try:
        import shapematch.md as smd
    except ImportError as e:
        raise Failure(str(e)) from None
    return smd


def md_load(
    path: str,
    top: str | None,
    unwrap: bool = False,
    more: tuple[str, ...] = (),
    coordinates: bool = True,
    own: bool = False,
):
    """A universe (``shapematch.md.load``); with ``unwrap``, checked for bonds
    (``md_unwrap`` picks the atoms)."""
    smd = md()
    try:
        u = smd.load(path, *more, top=top, coordinates=coordinates, own=own)
    except PointFileError as e:
        raise Failure(str(e)) from None
    if unwrap and (not hasattr(u, "bonds") or not len(u.bonds)):
        raise Failure(
            f"{path}: --unwrap needs bonds in the topology (TPR, PSF, PRMTOP, or PDB CONECT "
            "records); give one with --top"
        )
    return u


def md_reference(reference: str, top: str | None, unwrap: bool, frames: tuple[str, ...]):
    """The universe the reference frame comes from, and the file named for it: REFERENCE's
    own, or, where REFERENCE is a topology without coordinates (PSF, PRMTOP), the FRAMES'
    (it is then their topology, and the reference their frame --ref-frame, as MDAnalysis's
    ``RMSD(u)`` does). A REFERENCE that is a topology itself (PDB, GRO, ...) keeps its own;
    --top is the FRAMES'."""
    u = md_load(reference, top, unwrap, coordinates=False, own=True)
    if md().has_coordinates(u):
        return u, reference
    return md_load(frames[0], top, unwrap, more=frames[1:]), frames[0]


def md_unwrap(universe, *atom_sets: np.ndarray) -> None:
    """Make whole the molecules that hold the atoms a command fits and measures."""
    md().make_whole(universe, np.unique(np.concatenate(atom_sets)))


def md_select(universe, name: str, path: str) -> np.ndarray:
    try:
        return md().select(universe, name)
    except PointFileError as e:
        raise Failure(f"{path}: {e}") from None


def md_frame(universe, frame: int, path: str) -> np.ndarray:
    """Every atom's position (float64) in one frame of ``universe``."""
    try:
        return md().frame_positions(universe, frame)
    except IndexError as e:
        raise Failure(f"{path}: {e}") from None
    except PointFileError as e:  # its message names the file and frame
        raise Failure(str(e)) from None


def md_masses(universe, idx: np.ndarray, path: str) -> np.ndarray:
    masses = md().masses(universe, idx)
    if masses is None:
        raise Failure(f"{path}: --mass-weighted needs a positive mass for every atom")
    return masses


def progress_display():
    """A transient rich progress display on stderr; disabled where stderr is not a
    terminal, where it would draw nothing useful and print an empty line as it stops."""
    from rich.progress import Progress

    con = console(stderr=True)
    return Progress(console=con, transient=True, disable=not con.is_terminal)


class progress_bar:
    """A transient rich progress bar on stderr for long work (``total`` frames or files at
    least ``minimum``); ``advance(k)`` moves it on, and does nothing for short work."""

    def __init__(self, total: int, label: str, minimum: int = 500) -> None:
        self._bar = None
        if total >= minimum:
            self._bar = progress_display()
            self._task = self._bar.add_task(label, total=total)

    def __enter__(self) -> progress_bar:
        if self._bar is not None:
            self._bar.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.stop()

    def advance(self, k: int = 1) -> None:
        if self._bar is not None:
            self._bar.advance(self._task, k)
