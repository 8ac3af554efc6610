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

from shapematch.io import MD_SUFFIXES as SUFFIXES
from shapematch.io import PointFileError as PointFileError  # the error every reader raises
from shapematch.md._files import (
    ALIASES,
    COORDINATES_ONLY,
    check_finite,
    frame_in_file,
    frame_positions,
    has_coordinates,
    load,
    make_whole,
    masses,
    quiet,
    select,
    selection,
)
from shapematch.md._frames import (
    Block,
    MovedChunk,
    Stamp,
    chunk_size,
    read_chunks,
    rmsd_trace,
    rmsf,
    superposed_chunks,
    write_frames,
)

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
