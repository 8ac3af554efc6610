"""``shapematch rmsd``: per-frame RMSD of a trajectory against a reference."""

from __future__ import annotations

import csv
import io
import json
import sys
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
    one_line,
    progress_bar,
    progress_display,
    read,
    ref_frame_option,
    selections,
    top_option,
    unwrap_option,
)
from shapematch.cli._output import STDOUT, Outputs
from shapematch.io import SELECTIONS, PointFile, PointFileError, needs_md


@click.command()
@click.argument("reference", type=click.Path(dir_okay=False))
@click.argument("frames", nargs=-1, required=True, type=click.Path())
@top_option
@ref_frame_option
@md_select_option
@md_fit_select_option
@mass_option
@click.option("--no-fit", is_flag=True, help="Measure as the frames are: no superposition.")
@unwrap_option
@chunk_option
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON on stdout.")
@click.option("-o", "--output", help="Write the CSV here instead of stdout.")
@click.option("--plot", help="Write a figure of RMSD over frames.")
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
def rmsd(
    reference,
    frames,
    top,
    ref_frame,
    select,
    fit_select,
    mass_weighted,
    no_fit,
    unwrap,
    per_chunk,
    as_json,
    output,
    plot,
    force,
    use_dask,
    scheduler,
) -> None:
    """Per-frame RMSD of FRAMES against frame --ref-frame of REFERENCE after optimal
    superposition (none with --no-fit).

    FRAMES are files, or multi-frame files (XYZ, PDB models, a (frames, n, d) .npy, and
    through MDAnalysis DCD, XTC, TRR, NetCDF, GRO, mmCIF); with --dask, one .zarr store or
    .npy file that need not fit in memory. The fit uses the --fit-select atoms, the RMSD
    the --select atoms. Prints CSV: frame,source,rmsd for point files;
    file,frame,time,rmsd,fit_atoms,rmsd_atoms for what MDAnalysis reads (trajectories,
    --top, --mass-weighted, --unwrap, --chunk, selections beyond all and ca).

    A REFERENCE without coordinates (a PSF or PRMTOP) is the topology of FRAMES, and the
    reference is then frame --ref-frame of the first FRAMES file.
    """
    if scheduler is not None and not use_dask:
        raise Failure("--scheduler needs --dask")
    if as_json and output == STDOUT:
        raise Failure("--json and -o - both write to standard output")
    light = {s.lower() for s in (select, fit_select) if s} <= set(SELECTIONS)
    if light:
        select, fit_select = select.lower(), fit_select and fit_select.lower()
    use_md = (
        top is not None
        or mass_weighted
        or unwrap
        or per_chunk is not None
        or not light
        or any(needs_md(p) for p in (reference, *frames))
    )
    if use_dask and (use_md or no_fit or ref_frame):
        raise Failure("--dask reads plain coordinates: none of the MDAnalysis inputs or options")
    outputs = Outputs([reference, *frames, *([top] if top else [])], force)
    out_key = outputs.plan(output, "-o") if output is not None else None
    plot_key = outputs.plan(plot, "--plot") if plot is not None else None
    if use_md:
        rows, fit_count, rep_count = _rmsd_md(
            reference,
            frames,
            top,
            ref_frame,
            select,
            fit_select,
            mass_weighted,
            no_fit,
            unwrap,
            per_chunk,
        )
    else:
        rows, fit_count, rep_count = _rmsd_light(
            reference, frames, ref_frame, select, fit_select, no_fit, use_dask, scheduler
        )
    values = [row["rmsd"] for row in rows]
    buf = io.StringIO()
    table = csv.writer(buf, lineterminator="\n")
    table.writerow(list(rows[0]))
    table.writerows([_cell(v) for v in row.values()] for row in rows)
    text = buf.getvalue()
    if plot_key is not None:
        outputs.put_file(
            plot_key, _rmsd_figure(values, f"against {Path(reference).name}", not no_fit)
        )
    if out_key is not None:
        outputs.put(out_key, text.encode())
    outputs.commit()
    fitted = "no fit" if no_fit else f"fit on {fit_count} atoms"
    note(f"{fitted}, RMSD on {rep_count} atoms, {len(values)} frames")
    if as_json:
        columns = [c for c in rows[0] if c not in ("fit_atoms", "rmsd_atoms")]
        report = {
            "reference": reference,
            "ref_frame": ref_frame,
            "fit": not no_fit,
            "fit_atoms": fit_count,
            "rmsd_atoms": rep_count,
            "frames": [{c: row[c] for c in columns} for row in rows],
        }
        click.echo(json.dumps(report, indent=2))
    elif output is None:
        sys.stdout.write(text)


def _cell(value) -> str:
    if value is None:
        return ""
    return f"{value:.10g}" if isinstance(value, float) else str(value)


def _rmsd_light(reference, frames, ref_frame, select, fit_select, no_fit, use_dask, scheduler):
    """Point files: rows of frame, source, rmsd."""
    ref = read(reference, frame=ref_frame)
    r_sel = selections(ref, select, fit_select)
    if use_dask:
        if r_sel.fit.size != len(ref.points) or r_sel.report.size != len(ref.points):
            raise Failure("--dask reads plain coordinates: --select and --fit-select must be all")
        values = _rmsd_dask(ref, frames, scheduler)
        labels = [frames[0]] * len(values)
        fit_count = rep_count = len(ref.points)
    else:
        values, labels = _rmsd_files(ref, r_sel, frames, select, fit_select, no_fit)
        fit_count, rep_count = len(r_sel.fit), len(r_sel.report)
    rows = [
        {"frame": i, "source": lab, "rmsd": float(v)}
        for i, (lab, v) in enumerate(zip(labels, values))
    ]
    return rows, fit_count, rep_count


def _rmsd_md(
    reference, frames, top, ref_frame, select, fit_select, mass_weighted, no_fit, unwrap, per_chunk
):
    """Through MDAnalysis, file by file, chunk by chunk: rows of file, frame, time, rmsd
    and the atom counts."""
    fit_select = fit_select or select
    top = default_top(reference, top)
    ref_u, ref_file = md_reference(reference, top, unwrap, frames[:1])
    r_fit = md_select(ref_u, fit_select, ref_file)
    r_rep = md_select(ref_u, select, ref_file)
    if unwrap:
        md_unwrap(ref_u, r_fit, r_rep)
    ref_pos = md_frame(ref_u, ref_frame, ref_file)
    universes = []
    for f in frames:
        u = md_load(f, top, unwrap)
        fit_idx, rep_idx = md_select(u, fit_select, f), md_select(u, select, f)
        if unwrap:
            md_unwrap(u, fit_idx, rep_idx)
        for what, a, b in (("fit", fit_idx, r_fit), ("RMSD", rep_idx, r_rep)):
            if len(a) != len(b):
                raise Failure(f"{f} has {len(a)} {what} atoms, the reference {len(b)}")
        universes.append((f, u, fit_idx, rep_idx))
    rows = []
    total = sum(len(u.trajectory) for _, u, _, _ in universes)
    with progress_bar(total, "RMSD") as bar:
        for f, u, fit_idx, rep_idx in universes:
            w = md_masses(u, fit_idx, f) if mass_weighted else None
            w_rep = md_masses(u, rep_idx, f) if mass_weighted else None
            try:
                values, times = md().rmsd_trace(
                    u,
                    ref_pos[r_rep],
                    fit_idx,
                    rep_idx,
                    ref_fit=ref_pos[r_fit],
                    weights=w,
                    rmsd_weights=w_rep,
                    fit=not no_fit,
                    size=per_chunk,
                    progress=bar.advance,
                )
            except PointFileError as e:  # names the file itself
                raise Failure(str(e)) from None
            except ValueError as e:
                raise Failure(f"{f}: {one_line(e)}") from None
            rows += [
                {
                    "file": f,
                    "frame": i,
                    "time": None if times is None else float(times[i]),
                    "rmsd": float(v),
                    "fit_atoms": len(fit_idx),
                    "rmsd_atoms": len(rep_idx),
                }
                for i, v in enumerate(values)
            ]
    return rows, len(r_fit), len(r_rep)


def _rmsd_figure(values, title, superposed):
    def write(path: str) -> None:
        try:
            from shapematch.plot import plot_rmsd
        except ImportError as e:
            raise Failure(str(e)) from None
        plot_rmsd(values, path, title=title, superposed=superposed)

    return write


def _rmsd_files(ref: PointFile, r_sel, frames, select, fit_select, no_fit: bool):
    fits, reps, labels = [], [], []
    progress = None
    if len(frames) > 20:
        progress = progress_display()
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
        if no_fit:
            return sm.rmsd(stack_rep, ref_rep, superpose=False), labels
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
    if lazy.ndim != 3:
        raise Failure(f"{path} has shape {lazy.shape}: --dask FRAMES must be (frames, atoms, dim)")
    if lazy.shape[1:] != ref.points.shape:
        raise Failure(
            f"{path} has frames of {lazy.shape[1]} atoms of dimension {lazy.shape[2]}, the "
            f"reference {ref.points.shape[0]} of dimension {ref.points.shape[1]}"
        )
    # float64, as without --dask (which reads every file as float64; float32 is exact in
    # it): the two give the same bits.
    result = smd.rmsd(lazy.astype(np.float64), ref.points.astype(np.float64))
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
