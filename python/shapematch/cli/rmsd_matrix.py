"""``shapematch rmsd-matrix``: the RMSD of every pair of frames, to .npy or a Zarr store."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import click
import numpy as np

from shapematch._rmsd_matrix import compute, gigabytes
from shapematch.cli._common import (
    Failure,
    chunk_option,
    md,
    md_load,
    md_select,
    md_select_option,
    note,
    one_line,
    progress_bar,
    read,
    selections,
    top_option,
)
from shapematch.cli._output import Outputs
from shapematch.io import SELECTIONS, needs_md


@click.command("rmsd-matrix")
@click.argument("frames", nargs=-1, required=True, type=click.Path())
@top_option
@md_select_option
@click.option("-o", "--output", required=True, help="M.npy (in memory) or M.zarr (with Dask).")
@click.option(
    "--condensed",
    is_flag=True,
    help="Write .npy in scipy's pdist order (for linkage) rather than the square matrix.",
)
@click.option(
    "--block",
    type=click.IntRange(min=1),
    default=1000,
    show_default=True,
    metavar="T",
    help="With -o M.zarr: frames per side of a block (one Dask task, one Zarr chunk).",
)
@chunk_option
@click.option("--force", is_flag=True, help="Allow an output to overwrite an input.")
def rmsd_matrix(frames, top, select, output, condensed, block, per_chunk, force) -> None:
    """The RMSD after optimal superposition of every pair of FRAMES, on the --select atoms.

    FRAMES are files or multi-frame files (XYZ, PDB models, a (frames, n, d) .npy, and
    through MDAnalysis DCD, XTC, TRR, NetCDF, GRO, mmCIF), all frames of all files in
    order. -o M.npy writes the square (frames, frames) matrix (or, with --condensed, pdist's
    order); -o M.zarr computes it block by block with Dask into a new Zarr store of
    (--block, --block) chunks. float32 coordinates give a float32 matrix.
    """
    suffix = Path(output).suffix.lower()
    if suffix not in (".npy", ".zarr"):
        raise Failure(f"-o {output}: the matrix goes to a .npy file or a .zarr store")
    if condensed and suffix == ".zarr":
        raise Failure("--condensed writes .npy: a Zarr store holds the square matrix")
    outputs = Outputs([*frames, *([top] if top else [])], force)
    key = outputs.plan(output, "-o", store=suffix == ".zarr")
    light = top is None and select.lower() in SELECTIONS and not any(map(needs_md, frames))
    if light and per_chunk is not None:
        raise Failure("--chunk sets how MDAnalysis reads: these inputs are point files")
    if light:
        stack = _read_light(frames, select.lower())
    else:
        stack = _read_md(frames, top, select, per_chunk)
    count = len(stack)
    pairs = count * (count - 1) // 2
    if suffix == ".npy":
        shape = (pairs,) if condensed else (count, count)
        try:  # before the progress bar, which a failure would leave as a blank line
            m = np.empty(shape, dtype=stack.dtype)
        except MemoryError:
            need = gigabytes(math.prod(shape) * stack.dtype.itemsize)
            raise Failure(
                f"-o {output}: the {stack.dtype} matrix of {count} frames needs {need} in "
                "memory, more than is available; -o M.zarr writes it block by block"
            ) from None
        with progress_bar(pairs, "RMSD matrix", minimum=1_000_000) as bar:
            try:
                compute(stack, None, None, None, condensed, m, bar.advance)
            except ValueError as e:
                raise Failure(str(e)) from None
        # Straight to the file: a buffer in between would hold a second copy of the matrix.
        outputs.put_file(key, lambda path: _save(path, m))
    else:
        outputs.put_file(key, lambda path: _to_zarr(stack, block, path))
    outputs.commit()
    note(f"{count} frames of {stack.shape[1]} atoms, {pairs} pairs")


def _save(path: str, m: np.ndarray) -> None:
    """``m`` as .npy, through Python's checked writes: ``np.save`` to a file writes with
    C's ``fwrite`` and a short write (a full disk) goes unreported."""
    with open(path, "wb") as fh:
        np.lib.format.write_array_header_1_0(fh, np.lib.format.header_data_from_array_1_0(m))
        fh.write(np.ascontiguousarray(m).data)


def _to_zarr(stack: np.ndarray, block: int, path: str) -> None:
    try:
        from dask.diagnostics import ProgressBar

        import shapematch.dask as smd
    except ImportError as e:
        raise Failure(str(e)) from None
    try:
        with ProgressBar(out=sys.stderr, minimum=1.0):
            smd.rmsd_matrix(stack, chunk=block, store=path, overwrite=True)
    except ValueError as e:
        raise Failure(str(e)) from None
    except MemoryError as e:
        raise Failure(f"--block {block}: {e}; a smaller --block needs less") from None


def _read_light(frames, select: str) -> np.ndarray:
    """Every frame of every point file, on the selected atoms."""
    parts, first = [], None
    with progress_bar(len(frames), "reading frames", minimum=20) as bar:
        for f in frames:
            pf = read(f, all_frames=True)
            pts = pf.points[:, selections(pf, select, None).report]
            if getattr(pf.context, "dtype", None) == np.float32:
                pts = pts.astype(np.float32)  # a float32 .npy, read as float64: exact
            if first is None:
                first = (f, pts.shape[1:])
            elif pts.shape[1:] != first[1]:
                raise Failure(
                    f"{f} has frames of {pts.shape[1]} atoms of dimension {pts.shape[2]}, "
                    f"{first[0]} {first[1][0]} of dimension {first[1][1]}"
                )
            parts.append(pts)
            bar.advance()
    return _one_dtype(parts)


def _read_md(frames, top, select: str, per_chunk: int | None) -> np.ndarray:
    """Every frame of every file through MDAnalysis, on the selected atoms (float32)."""
    universes: list[tuple[str, Any, np.ndarray]] = []
    for f in frames:
        u = md_load(f, top)
        idx = md_select(u, select, f)
        if universes and len(idx) != len(universes[0][2]):
            raise Failure(f"{f} selects {len(idx)} atoms, {universes[0][0]} {len(universes[0][2])}")
        universes.append((f, u, idx))
    parts = []
    total = sum(len(u.trajectory) for _, u, _ in universes)
    with progress_bar(total, "reading frames") as bar:
        for f, u, idx in universes:
            try:
                chunks = md().read_chunks(u, idx, size=per_chunk, progress=bar.advance)
                parts += [b.coordinates[0] for b in chunks]
            except (OSError, ValueError) as e:
                raise Failure(f"{f}: {one_line(e)}") from None
    return _one_dtype(parts)


def _one_dtype(parts: list[np.ndarray]) -> np.ndarray:
    """The frames as one array: float32 where every file is float32, else float64."""
    f32 = all(p.dtype == np.float32 for p in parts)
    return np.concatenate(parts).astype(np.float32 if f32 else np.float64, copy=False)
