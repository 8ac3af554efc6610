"""What the commands share: the one-line failure, reading inputs, selections, weights."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import click
import numpy as np

from shapematch.io import SELECTIONS, PointFile, PointFileError, read_points

FAIL = 2


def one_line(msg: object) -> str:
    return " ".join(str(msg).split())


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
    try:
        return read_points(path, **kw)
    except PointFileError as e:
        raise Failure(str(e)) from None


select_option = click.option(
    "--select",
    type=click.Choice(SELECTIONS, case_sensitive=False),
    default="all",
    show_default=True,
    help="Atoms the RMSD is reported on (ca: PDB alpha carbons).",
)
fit_select_option = click.option(
    "--fit-select",
    type=click.Choice(SELECTIONS, case_sensitive=False),
    help="Atoms that decide the fit (default: --select).",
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
