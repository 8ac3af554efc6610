"""``shapematch rmsf``: per-atom fluctuation over a trajectory."""

from __future__ import annotations

import csv
import io
import sys

import click
import numpy as np

from shapematch.cli._common import (
    MD_SELECT_HELP,
    Failure,
    chunk_option,
    mass_option,
    md,
    md_frame,
    md_load,
    md_masses,
    md_reference,
    md_select,
    md_unwrap,
    note,
    one_line,
    progress_bar,
    top_option,
    unwrap_option,
)
from shapematch.cli._output import Outputs
from shapematch.io import PointFileError


@click.command()
@click.argument("frames", nargs=-1, required=True, type=click.Path())
@top_option
@click.option(
    "--select",
    default="ca",
    show_default=True,
    help=f"Atoms fitted and reported: {MD_SELECT_HELP}.",
)
@click.option(
    "--superpose/--no-superpose",
    default=True,
    show_default=True,
    help="Fit the frames first: onto --reference, else onto their iterative average.",
)
@click.option("--reference", type=click.Path(dir_okay=False), help="Structure to fit onto.")
@click.option("--ref-frame", type=int, default=0, show_default=True, help="Frame of --reference.")
@mass_option
@unwrap_option
@chunk_option
@click.option("-o", "--output", help="Write the CSV here instead of stdout.")
@click.option("--force", is_flag=True, help="Allow an output to overwrite an input.")
def rmsf(
    frames,
    top,
    select,
    superpose,
    reference,
    ref_frame,
    mass_weighted,
    unwrap,
    per_chunk,
    output,
    force,
) -> None:
    """Root-mean-square fluctuation of each --select atom over FRAMES (one trajectory, file
    after file), read chunk by chunk through MDAnalysis.

    With --superpose (the default) the frames are fitted on the --select atoms first: onto
    --reference, else onto their iterative average structure (one pass over the frames per
    iteration). Prints CSV: chain,resid,resname,name,rmsf. A --reference without
    coordinates (a PSF or PRMTOP) stands for frame --ref-frame of FRAMES.
    """
    if reference is not None and not superpose:
        raise Failure("--reference is the structure to fit onto: it needs --superpose")
    inputs = [*frames, *([top] if top else []), *([reference] if reference else [])]
    outputs = Outputs(inputs, force)
    out_key = outputs.plan(output, "-o") if output is not None else None
    u = md_load(frames[0], top, unwrap, more=frames[1:])
    idx = md_select(u, select, frames[0])
    if unwrap:
        md_unwrap(u, idx)
    ref = None
    if reference is not None:
        ref_u, ref_file = md_reference(reference, top, unwrap, frames)
        r_idx = md_select(ref_u, select, ref_file)
        if unwrap:
            md_unwrap(ref_u, r_idx)
        if len(r_idx) != len(idx):
            raise Failure(
                f"{frames[0]} has {len(idx)} atoms in '{select}', {ref_file} {len(r_idx)}"
            )
        ref = md_frame(ref_u, ref_frame, ref_file)[r_idx]
    weights = md_masses(u, idx, frames[0]) if mass_weighted else None
    passes = 1 if not superpose or ref is not None else 4
    with progress_bar(passes * len(u.trajectory), "RMSF") as bar:
        try:
            values = md().rmsf(
                u,
                idx,
                weights=weights,
                superpose=superpose,
                reference=ref,
                size=per_chunk,
                progress=bar.advance,
            )
        except PointFileError as e:  # names the file itself
            raise Failure(str(e)) from None
        except (ValueError, RuntimeError) as e:
            raise Failure(f"{frames[0]}: {one_line(e)}") from None
    atoms = u.atoms[idx]
    chains = getattr(atoms, "chainIDs", None)
    if chains is None or not all(chains):
        chains = atoms.segids
    buf = io.StringIO()
    table = csv.writer(buf, lineterminator="\n")
    table.writerow(["chain", "resid", "resname", "name", "rmsf"])
    table.writerows(
        [c, int(r), rn, n, f"{v:.10g}"]
        for c, r, rn, n, v in zip(chains, atoms.resids, atoms.resnames, atoms.names, values)
    )
    text = buf.getvalue()
    if out_key is not None:
        outputs.put(out_key, text.encode())
    outputs.commit()
    note(f"RMSF of {len(idx)} atoms over {len(u.trajectory)} frames (max {np.max(values):.4g})")
    if output is None:
        sys.stdout.write(text)
