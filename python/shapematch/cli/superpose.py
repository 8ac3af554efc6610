"""``shapematch superpose``: a trajectory moved onto a reference, streamed to a file."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import click
import numpy as np

import shapematch as sm
from shapematch.cli._common import (
    Failure,
    chunk_option,
    default_top,
    mass_option,
    md,
    md_fit_select_option,
    md_frame,
    md_load,
    md_masses,
    md_reference,
    md_select,
    md_select_option,
    md_unwrap,
    note,
    progress_bar,
    read,
    ref_frame_option,
    top_option,
    unwrap_option,
)
from shapematch.cli._output import STDOUT, Outputs
from shapematch.io import PointFileError, md_suffix

#: Output suffixes and MDAnalysis's writer for them (None: written here).
WRITERS = {".xtc": "XTC", ".dcd": "DCD", ".trr": "TRR", ".pdb": None, ".ent": None, ".npy": None}


@click.command()
@click.argument("reference", type=click.Path(dir_okay=False))
@click.argument("frames", nargs=-1, required=True, type=click.Path())
@click.option(
    "-o", "--output", required=True, help="The superposed frames: .xtc, .dcd, .trr, .pdb or .npy."
)
@top_option
@ref_frame_option
@md_select_option
@md_fit_select_option
@mass_option
@unwrap_option
@chunk_option
@click.option("--force", is_flag=True, help="Allow an output to overwrite an input.")
def superpose(
    reference,
    frames,
    output,
    top,
    ref_frame,
    select,
    fit_select,
    mass_weighted,
    unwrap,
    per_chunk,
    force,
) -> None:
    """Move every frame of FRAMES (one trajectory, file after file) onto frame --ref-frame
    of REFERENCE, and write them to -o.

    Each frame is fitted on its --fit-select atoms and all of its atoms are moved (with
    velocities and forces, where the format has them); the RMSD after the fit, on the
    --select atoms, goes to stderr. Frames are read and written chunk by chunk. XTC, DCD
    and TRR are written by MDAnalysis; a PDB output of one PDB input keeps that file's
    layout, model by model, and of any other input is MDAnalysis's multi-model PDB; .npy
    holds (frames, atoms, 3) float32.

    A REFERENCE without coordinates (a PSF or PRMTOP) is the topology of FRAMES, and the
    reference is then their frame --ref-frame.
    """
    suffix = md_suffix(output)
    if output == STDOUT:
        raise Failure("-o -: a trajectory is written to a file, not to standard output")
    if suffix not in WRITERS or output.lower().endswith(".gz"):
        raise Failure(f"-o {output}: unknown trajectory format; known: {', '.join(WRITERS)}")
    outputs = Outputs([reference, *frames, *([top] if top else [])], force)
    key = outputs.plan(output, "-o")
    top = default_top(reference, top)
    ref_u, ref_file = md_reference(reference, top, unwrap, frames)
    fit_select = fit_select or select
    r_fit, r_rep = md_select(ref_u, fit_select, ref_file), md_select(ref_u, select, ref_file)
    if unwrap:
        md_unwrap(ref_u, r_fit, r_rep)
    ref_pos = md_frame(ref_u, ref_frame, ref_file)
    u = md_load(frames[0], top, unwrap, more=frames[1:])
    fit_idx, rep_idx = md_select(u, fit_select, frames[0]), md_select(u, select, frames[0])
    if unwrap:
        md_unwrap(u, fit_idx, rep_idx)
    for what, a, b in (("fit", fit_idx, r_fit), ("RMSD", rep_idx, r_rep)):
        if len(a) != len(b):
            raise Failure(f"{frames[0]} has {len(a)} {what} atoms, the reference {len(b)}")
    weights = md_masses(u, fit_idx, frames[0]) if mass_weighted else None
    layout = None
    if suffix in (".pdb", ".ent") and len(frames) == 1 and md_suffix(frames[0]) in (".pdb", ".ent"):
        layout = read(frames[0], all_frames=True) if not frames[0].endswith(".gz") else None
    values: list[np.ndarray] = []

    def write(path: str) -> None:
        try:
            _write(path)
        except PointFileError as e:  # a frame's NaN, not a failure to write
            raise Failure(str(e)) from None

    def _write(path: str) -> None:
        chunks = md().superposed_chunks(
            u, ref_pos[r_fit], fit_idx, weights=weights, size=per_chunk, progress=bar.advance
        )
        n_atoms, n_frames = len(u.atoms), len(u.trajectory)
        if layout is not None:
            fits = []
            for chunk in chunks:
                values.append(_rmsd(chunk, rep_idx, ref_pos[r_rep]))
                fits += [_frame_fit(chunk.fit, k) for k in range(len(chunk.positions))]
            try:
                Path(path).write_bytes(layout.render_models(fits))
            except PointFileError as e:
                raise Failure(str(e)) from None
        elif suffix == ".npy":
            with open(path, "wb") as fh:
                header = {"descr": "<f4", "fortran_order": False, "shape": (n_frames, n_atoms, 3)}
                np.lib.format.write_array_header_2_0(fh, header)
                for chunk in chunks:
                    values.append(_rmsd(chunk, rep_idx, ref_pos[r_rep]))
                    fh.write(chunk.positions.astype("<f4", copy=False).data)
        else:
            import MDAnalysis as mda

            fmt = WRITERS[suffix] or "PDB"
            multi = {"multiframe": True} if fmt == "PDB" else {}
            with mda.Writer(path, n_atoms, format=fmt, **multi) as writer:
                for chunk in chunks:
                    values.append(_rmsd(chunk, rep_idx, ref_pos[r_rep]))
                    md().write_frames(writer, chunk, u.atoms if fmt == "PDB" else None)
            if fmt == "DCD":
                _check_dcd(path, n_frames, n_atoms)

    with progress_bar(len(u.trajectory), "superposing") as bar:
        outputs.put_file(key, write)
        outputs.commit()
    v = np.concatenate(values)
    note(
        f"fit on {len(fit_idx)} atoms, RMSD on {len(rep_idx)} atoms: mean {v.mean():.4g}, "
        f"max {v.max():.4g}; {len(v)} frames written to {output}"
    )


def _check_dcd(path: str, frames: int, atoms: int) -> None:
    """MDAnalysis's DCD writer does not check its writes (a full disk leaves a short file
    in silence): the file must read back as every frame of every atom."""
    from MDAnalysis.lib.formats.libdcd import DCDFile

    size = os.path.getsize(path)
    try:
        with DCDFile(path) as dcd:
            # Its frame count is the whole frames the file's length holds.
            ok = dcd.n_frames == frames and dcd.header["natoms"] == atoms
    except (OSError, ValueError, RuntimeError):
        ok = False
    if not ok:
        raise OSError(errno.EIO, f"the file system kept only {size} bytes of the DCD")


def _frame_fit(fit: sm.Alignment, k: int):
    one = sm.Alignment(*(np.asarray(x)[k] for x in fit))
    return one.apply


def _rmsd(chunk, idx: np.ndarray, reference: np.ndarray) -> np.ndarray:
    # Selections are ascending: all of them (the default) are the chunk itself, no copy.
    every = len(idx) == chunk.positions.shape[1]
    moved = chunk.positions if every else chunk.positions[:, idx]
    return np.atleast_1d(sm.rmsd(moved, reference, superpose=False))
