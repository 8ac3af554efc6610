"""What every format shares: the error, the write-back protocol, and the tokens, numbers
and element symbols of the text formats."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

Transform = Callable[[np.ndarray], np.ndarray]

BOM = b"\xef\xbb\xbf"
FLOAT_DIGITS = {2: 5, 4: 9, 8: 17}  # significant digits that round-trip each float size


class PointFileError(ValueError):
    """A point file could not be read or written; the message names the file (and line).

    Examples
    --------
    >>> from shapematch.io import PointFileError, read_points
    >>> try:
    ...     read_points("shape.unknown")
    ... except PointFileError as e:
    ...     print(str(e).split(";")[0])
    shape.unknown: unknown format '.unknown'
    """


@runtime_checkable
class Context(Protocol):
    """What a reader keeps of a file to write it back: each format's own class."""

    def line_of(self, frame: int, atom: int) -> int | str:
        """Where atom ``atom`` of frame ``frame`` is in the file, for messages: a line
        number, or words where lines say nothing (``[frame, atom]``, ``vertex 3``)."""
        ...

    def render(self, path: Path, transform: Transform) -> tuple[bytes, str | None]:
        """The file's bytes with ``transform`` applied to every coordinate, and a note where
        the coordinates' type had to change."""
        ...


@runtime_checkable
class Reorderable(Context, Protocol):
    """A context that can also write the atoms in another order (one record per atom)."""

    def render_reordered(
        self, path: Path, transform: Transform, order: np.ndarray
    ) -> tuple[bytes, str | None]:
        """As :meth:`render`, then each frame's atoms put in ``order``."""
        ...


def need(module: str, fmt: str):
    try:
        return __import__(module)
    except ImportError:
        raise PointFileError(
            f"reading {fmt.upper()} files needs {module}: pip install 'shapematch[io]'"
        ) from None


def face_edges(faces: list[np.ndarray], n: int) -> np.ndarray:
    """The undirected edges of polygons given as vertex-index arrays, each once."""
    pairs = [np.column_stack([f, np.roll(f, -1)]) for f in faces if len(f) >= 2]
    if not pairs:
        return np.zeros((0, 2), dtype=np.intp)
    e = np.sort(np.concatenate(pairs), axis=1)
    e = e[(e[:, 0] != e[:, 1]) & (e >= 0).all(axis=1) & (e < n).all(axis=1)]
    return np.unique(e, axis=0)


TOKEN = re.compile(r"[^\s,;]+")

#: A number as the text formats define it, what ``numpy.loadtxt`` reads: ASCII digits with
#: an optional sign, decimal point and exponent, or inf/infinity/nan in any case. Not
#: Python's ``float`` syntax, which also takes ``1_0`` (as 10) and non-ASCII digits.
NUMBER = re.compile(
    r"[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|inf(?:inity)?|nan)",
    re.IGNORECASE | re.ASCII,
)


def number(token: str) -> float:
    """One coordinate token as a float; ``ValueError`` naming it where it is no number."""
    if not NUMBER.fullmatch(token):
        raise ValueError(f"'{token}' is not a number")
    return float(token)


def python_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def decode(p: Path) -> tuple[bytes, str]:
    """The BOM (kept on writing, never read as data) and the text."""
    raw = p.read_bytes()
    bom = BOM if raw.startswith(BOM) else b""
    return bom, raw[len(bom) :].decode("utf-8")


def sig_digits(token: str) -> int:
    mantissa = re.split("[eE]", token)[0].lstrip("+-")
    return len(mantissa.replace(".", "").lstrip("0"))


# Element symbols by atomic number, for XYZ files that give numbers.
SYMBOLS = (
    "H He Li Be B C N O F Ne Na Mg Al Si P S Cl Ar K Ca Sc Ti V Cr Mn Fe Co Ni Cu Zn Ga Ge "
    "As Se Br Kr Rb Sr Y Zr Nb Mo Tc Ru Rh Pd Ag Cd In Sn Sb Te I Xe Cs Ba La Ce Pr Nd Pm Sm "
    "Eu Gd Tb Dy Ho Er Tm Yb Lu Hf Ta W Re Os Ir Pt Au Hg Tl Pb Bi Po At Rn Fr Ra Ac Th Pa U "
    "Np Pu Am Cm Bk Cf Es Fm Md No Lr Rf Db Sg Bh Hs Mt Ds Rg Cn Nh Fl Mc Lv Ts Og"
).split()


def element(token: str) -> str:
    """An XYZ species as a symbol capitalised like ``Cl``; atomic numbers become symbols."""
    if token.isascii() and token.isdigit() and 1 <= int(token) <= len(SYMBOLS):
        return SYMBOLS[int(token) - 1]
    return token[:1].upper() + token[1:].lower()
