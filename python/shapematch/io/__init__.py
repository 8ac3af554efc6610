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

from shapematch.io._base import PointFileError
from shapematch.io._formats import (
    FORMATS,
    MD_COORDINATES_ONLY,
    MD_SUFFIXES,
    SELECTIONS,
    detect_format,
    md_suffix,
    needs_md,
)
from shapematch.io._points import PointFile, read_points

__all__ = [
    "FORMATS",
    "MD_COORDINATES_ONLY",
    "MD_SUFFIXES",
    "SELECTIONS",
    "PointFile",
    "PointFileError",
    "detect_format",
    "md_suffix",
    "needs_md",
    "read_points",
]
