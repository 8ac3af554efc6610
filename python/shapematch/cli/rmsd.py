"""``shapematch rmsd``: per-frame RMSD of a trajectory against a reference."""

from __future__ import annotations

import csv
import io
import sys
from pathlib import Path

import click
import numpy as np

import shapematch as sm
from shapematch.cli._common import (
    Failure,
    console,
    fit_select_option,
    note,
    one_line,
    read,
    select_option,
    selections,
)
from shapematch.cli._output import Outputs
from shapematch.io import PointFile


@click.command()
@click.argument("reference", type=click.Path(dir_okay=False))
@click.argument("frames", nargs=-1, required=True, type=click.Path())
@click.option("-o", "--output", help="Write the CSV here instead of stdout.")
@click.option("--plot", help="Write a figure of RMSD over frames.")
@select_option
@fit_select_option
@click.option("--force", is_flag=True, help="Allow an output to overwrite an input.")
@click.option(
    "--dask",
    "use_dask",
    is_flag=True,
    help="Read one .zarr or .npy FRAMES lazily and compute chunk by chunk with Dask.",
)
@click.option(
    "--scheduler",
    metavar="ADDRESS",
    help="With --dask: a dask.distributed scheduler to run on (default: threads).",
)
def rmsd(reference, frames, output, plot, select, fit_select, force, use_dask, scheduler) -> None:
    """Per-frame RMSD of FRAMES against REFERENCE after optimal superposition.

    FRAMES are files, or one multi-frame file (XYZ, PDB models, or a (frames, n, d) .npy);
    with --dask, one .zarr store or .npy file that need not fit in memory. The fit uses the
    --fit-select atoms, the RMSD the --select atoms. Prints CSV (frame,source,rmsd).
    """
    if scheduler is not None and not use_dask:
        raise Failure("--scheduler needs --dask")
    outputs = Outputs([reference, *frames], force)
    out_key = outputs.plan(output, "-o") if output is not None else None
    plot_key = outputs.plan(plot, "--plot") if plot is not None else None
    ref = read(reference)
    r_sel = selections(ref, select, fit_select)
    if use_dask:
        if r_sel.fit.size != len(ref.points) or r_sel.report.size != len(ref.points):
            raise Failure("--dask reads plain coordinates: --select and --fit-select must be all")
        values = _rmsd_dask(ref, frames, scheduler)
        labels = [frames[0]] * len(values)
        fit_count = rep_count = len(ref.points)
    else:
        values, labels = _rmsd_files(ref, r_sel, frames, select, fit_select)
        fit_count, rep_count = len(r_sel.fit), len(r_sel.report)
    buf = io.StringIO()
    table = csv.writer(buf, lineterminator="\n")
    table.writerow(["frame", "source", "rmsd"])
    table.writerows([i, lab, f"{v:.10g}"] for i, (lab, v) in enumerate(zip(labels, values)))
    text = buf.getvalue()
    if plot_key is not None:
        outputs.put_file(plot_key, _rmsd_figure(values, f"against {Path(reference).name}"))
    if out_key is not None:
        outputs.put(out_key, text.encode())
    outputs.commit()
    note(f"fit on {fit_count} atoms, RMSD on {rep_count} atoms, {len(values)} frames")
    if output is None:
        sys.stdout.write(text)


def _rmsd_figure(values, title):
    def write(path: str) -> None:
        try:
            from shapematch.plot import plot_rmsd
        except ImportError as e:
            raise Failure(str(e)) from None
        plot_rmsd(values, path, title=title)

    return write


def _rmsd_files(ref: PointFile, r_sel, frames, select, fit_select):
    fits, reps, labels = [], [], []
    progress = None
    if len(frames) > 20:
        from rich.progress import Progress

        progress = Progress(console=console(stderr=True), transient=True)
        progress.start()
        task = progress.add_task("reading frames", total=len(frames))
    try:
        for f in frames:
            pf = read(f, all_frames=True)
            sel = selections(pf, select, fit_select)
            for what, a, b in (("fit", sel.fit, r_sel.fit), ("RMSD", sel.report, r_sel.report)):
                if len(a) != len(b) or pf.points.shape[2] != ref.points.shape[1]:
                    raise Failure(
                        f"{f} has frames of {len(a)} {what} atoms of dimension "
                        f"{pf.points.shape[2]}, the reference {len(b)} of dimension "
                        f"{ref.points.shape[1]}"
                    )
            fits.append(pf.points[:, sel.fit])
            reps.append(pf.points[:, sel.report])
            labels += [f] * len(pf.points)
            if progress is not None:
                progress.advance(task)
    finally:
        if progress is not None:
            progress.stop()
    stack_fit, stack_rep = np.concatenate(fits), np.concatenate(reps)
    ref_fit, ref_rep = ref.points[r_sel.fit], ref.points[r_sel.report]
    try:
        if np.array_equal(r_sel.fit, r_sel.report):
            return sm.rmsd(stack_fit, ref_fit), labels
        fit = sm.align(stack_fit, ref_fit)
        return sm.rmsd(fit.apply(stack_rep), ref_rep, superpose=False), labels
    except ValueError as e:
        raise Failure(str(e)) from None


def _rmsd_dask(ref: PointFile, frames: tuple[str, ...], scheduler: str | None) -> np.ndarray:
    """Per-frame RMSD of one lazily read .zarr/.npy input, chunk by chunk."""
    if len(frames) != 1:
        raise Failure("--dask takes one FRAMES input (a .zarr store or a .npy file)")
    path = Path(frames[0])
    try:
        import shapematch.dask as smd
    except ImportError as e:
        raise Failure(str(e)) from None
    if path.suffix.lower() not in (".zarr", ".npy"):
        raise Failure(f"{path}: --dask reads .zarr stores and .npy files")
    if not path.exists():
        raise Failure(f"{path}: no such file or store")
    try:
        zarr = path.suffix.lower() == ".zarr"
        lazy = smd.from_zarr(str(path)) if zarr else smd.from_npy(str(path))
    except Exception as e:  # the readers raise many kinds on a malformed store
        raise Failure(f"{path}: cannot read ({one_line(e)})") from None
    if lazy.dtype.kind not in "fiu":
        raise Failure(f"{path}: expected real coordinates, got dtype {lazy.dtype}")
    if lazy.ndim != 3 or lazy.shape[1:] != ref.points.shape:
        raise Failure(f"{path} has shape {lazy.shape}, the reference {ref.points.shape}")
    dtype = lazy.dtype if lazy.dtype.kind == "f" else np.float64
    result = smd.rmsd(lazy.astype(dtype), ref.points.astype(dtype))
    try:
        if scheduler is None:
            from dask.diagnostics import ProgressBar

            with ProgressBar(out=sys.stderr, minimum=1.0):
                return result.compute()
        from distributed import Client

        try:
            client = Client(scheduler, timeout="5s")
        except (OSError, TimeoutError) as e:
            raise Failure(f"cannot reach the scheduler at {scheduler}: {e}") from None
        with client:
            return client.compute(result).result()
    except ValueError as e:
        raise Failure(f"{path}: {e}") from None
