"""``shapematch align``: one source onto one target."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click
import numpy as np

import shapematch as sm
from shapematch.cli._common import (
    Failure,
    Selections,
    console,
    fit_select_option,
    note,
    read,
    read_weights,
    select_option,
    selections,
)
from shapematch.cli._icp import register
from shapematch.cli._output import STDOUT, Outputs
from shapematch.io import PointFileError


def angle_degrees(r: np.ndarray) -> float:
    return math.degrees(math.atan2(float(r[1, 0]), float(r[0, 0])))


def figure_writer(source, target, aligned, names: tuple[str, str], title: str, edges=None):
    """A writer for ``Outputs.put_file`` drawing the before/after figure."""

    def write(path: str) -> None:
        try:
            from shapematch.plot import plot_alignment
        except ImportError as e:
            raise Failure(str(e)) from None
        plot_alignment(source, target, aligned, [path], names=names, title=title, edges=edges)

    return write


def plotted_atoms(src, tgt, select: str, s_report, t_report):
    """The atoms a figure draws: those the RMSD is on, except that two PDB files with every
    atom selected are drawn as their CA traces (every atom is an unreadable blob)."""
    if select == "all" and src.fmt == tgt.fmt == "pdb":
        s_ca, t_ca = np.flatnonzero(src.context.is_ca), np.flatnonzero(tgt.context.is_ca)
        if len(s_ca) and len(s_ca) == len(t_ca):
            return s_ca, t_ca
    return s_report, t_report


def matched(src, tgt, reflection: bool):
    """``sm.reorder`` of two files' atoms, by element where both files name them."""
    named = src.elements is not None and tgt.elements is not None
    elements = (src.elements, tgt.elements) if named else None
    try:
        found = sm.reorder(src.points, tgt.points, elements=elements, reflection=reflection)
    except (ValueError, ImportError) as e:
        raise Failure(str(e)) from None
    if not named:
        without = src.path if src.elements is None else tgt.path
        note(f"note: {without} names no elements: atoms were matched by position alone")
    moved = int(np.count_nonzero(found.permutation != np.arange(len(found.permutation))))
    note(f"reordered: {moved} of {len(found.permutation)} atoms matched to another position")
    return found.permutation, found.alignment


@click.command()
@click.argument("source", type=click.Path(dir_okay=False))
@click.argument("target", type=click.Path(dir_okay=False))
@click.option("--scale", is_flag=True, help="Also fit a uniform scale (Umeyama).")
@click.option(
    "--icp",
    is_flag=True,
    help="Points do not correspond: iterative closest points (any counts).",
)
@click.option(
    "--plane",
    is_flag=True,
    help="With --icp: point-to-plane (the target file's normals, else estimated ones).",
)
@click.option(
    "--max-distance",
    type=click.FloatRange(min=0, min_open=True),
    help="With --icp: pairs farther apart do not count (default 3× the target's spacing).",
)
@click.option(
    "--starts",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="With --icp: starting poses (principal axes, then random rotations).",
)
@click.option("--reflection", is_flag=True, help="Allow an improper rotation (a mirror).")
@click.option(
    "--reorder",
    "reorder_atoms",
    is_flag=True,
    help="Match atoms by position (and element, where both files name them) before "
    "aligning: for files listing the same atoms in different orders. -o writes SOURCE in "
    "TARGET's atom order; --json gives the permutation (SOURCE atom i is TARGET atom "
    "permutation[i], from 0).",
)
@click.option("--weights", type=click.Path(dir_okay=False), help="One weight per fit atom (text).")
@click.option(
    "-o",
    "--output",
    help="Write SOURCE here with the transform applied to every atom ('-': stdout).",
)
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON on stdout.")
@click.option("--plot", help="Write a before/after figure (PNG, SVG, PDF).")
@click.option(
    "--frame",
    type=int,
    default=0,
    show_default=True,
    help="Frame (model) of SOURCE and TARGET in multi-frame files.",
)
@click.option("--source-frame", type=int, help="Frame of SOURCE (default: --frame).")
@click.option("--target-frame", type=int, help="Frame of TARGET (default: --frame).")
@select_option
@fit_select_option
@click.option("--force", is_flag=True, help="Allow an output to overwrite an input.")
def align(
    source,
    target,
    scale,
    icp,
    plane,
    max_distance,
    starts,
    reflection,
    reorder_atoms,
    weights,
    output,
    as_json,
    plot,
    frame,
    source_frame,
    target_frame,
    select,
    fit_select,
    force,
) -> None:
    """Find the rotation, translation (and scale) moving SOURCE onto TARGET.

    Points correspond by order (by position and element with --reorder); with --icp they
    need not (nor be as many), and each source point pairs with its nearest target point
    (--json then also reports fitness, inlier_rmse and status). --fit-select chooses the
    atoms that decide the fit, --select those the RMSD is reported on; -o writes SOURCE with
    the transform applied to every atom and nothing but coordinates changed. Formats:
    text/CSV (x y [z] per line), .npy, .xyz, .pdb, .ply, .obj.
    """
    if as_json and output == STDOUT:
        raise Failure("--json and -o - both write to standard output")
    if not icp and (plane or max_distance is not None or starts != 1):
        raise Failure("--plane, --max-distance and --starts need --icp")
    if icp and (weights or reflection or reorder_atoms):
        raise Failure("--icp takes neither --weights, --reflection nor --reorder")
    if reorder_atoms:
        refused = [
            name
            for name, given in (
                ("--scale", scale),
                ("--weights", weights),
                ("--select", select != "all"),
                ("--fit-select", fit_select not in (None, "all")),
            )
            if given
        ]
        if refused:
            raise Failure(f"--reorder matches every atom: {', '.join(refused)} cannot go with it")
    inputs = [source, target] + ([weights] if weights else [])
    outputs = Outputs(inputs, force)
    out_key = outputs.plan(output, "-o") if output is not None else None
    plot_key = outputs.plan(plot, "--plot") if plot is not None else None
    src = read(source, frame=frame if source_frame is None else source_frame)
    tgt = read(target, frame=frame if target_frame is None else target_frame)
    if reorder_atoms and out_key is not None:
        try:
            src.check_reorderable()
        except PointFileError as e:
            raise Failure(str(e)) from None
    s_sel = selections(src, select, fit_select)
    t_sel = selections(tgt, select, fit_select)
    if icp:
        reg, report = register(
            src,
            tgt,
            s_sel.fit,
            t_sel.fit,
            plane=plane,
            max_distance=max_distance,
            scale=scale,
            starts=starts,
        )
        _finish_icp(src, tgt, (s_sel.fit, t_sel.fit), reg, report, outputs, (out_key, plot_key))
        _print_icp(reg, report, as_json, output)
        return
    for what, a, b in (("fit", s_sel.fit, t_sel.fit), ("RMSD", s_sel.report, t_sel.report)):
        if len(a) != len(b) or src.points.shape[1] != tgt.points.shape[1]:
            raise Failure(
                f"{source} has {len(a)} {what} atoms of dimension {src.points.shape[1]}, "
                f"{target} has {len(b)} of dimension {tgt.points.shape[1]}"
            )
    w = read_weights(weights, len(s_sel.fit)) if weights else None
    permutation = None
    if reorder_atoms:
        permutation, fit = matched(src, tgt, reflection)
        t_sel = Selections(permutation, permutation)  # the target's atoms in matched order
    s_fit, t_fit = src.points[s_sel.fit], tgt.points[t_sel.fit]
    s_rep, t_rep = src.points[s_sel.report], tgt.points[t_sel.report]
    if permutation is None:
        try:
            fit = sm.align(s_fit, t_fit, weights=w, scale=scale, reflection=reflection)
        except ValueError as e:
            raise Failure(str(e)) from None
    # The fit's weights weigh the reported RMSD only where it is over the same atoms.
    w_rep = w if np.array_equal(s_sel.fit, s_sel.report) else None
    aligned = fit.apply(s_rep)
    before = float(sm.rmsd(s_rep, t_rep, weights=w_rep, superpose=False))
    after = float(sm.rmsd(aligned, t_rep, weights=w_rep, superpose=False))
    if out_key is not None:
        # Reordered, the source is written in the target's order: its atom inverse[j] is
        # matched to the target's atom j.
        inverse = None if permutation is None else np.argsort(permutation)
        try:
            data, dtype_note = src.render(fit.apply, inverse)
        except PointFileError as e:
            raise Failure(str(e)) from None
        if dtype_note:
            note(f"note: {dtype_note}")
        outputs.put(out_key, data)
    if plot_key is not None:
        names = (Path(source).name, Path(target).name)
        title = f"RMSD {before:.4g} → {after:.4g}"
        s_plot, t_plot = (
            (s_sel.report, t_sel.report)
            if permutation is not None
            else plotted_atoms(src, tgt, select, s_sel.report, t_sel.report)
        )
        if len(s_plot) != len(s_sel.report):
            title += f" (on {len(s_sel.report)} atoms; drawn: the CA trace)"
        writer = figure_writer(
            src.points[s_plot],
            tgt.points[t_plot],
            fit.apply(src.points[s_plot]),
            names=names,
            title=title,
            edges=src.edges(s_plot),
        )
        outputs.put_file(plot_key, writer)
    outputs.commit()
    note(f"fit on {len(s_fit)} atoms, RMSD on {len(s_rep)} atoms")
    report = {
        "rotation": fit.rotation.tolist(),
        "translation": fit.translation.tolist(),
        "scale": float(fit.scale),
        "rmsd_before": before,
        "rmsd_after": after,
        "rank": int(fit.rank),
        "fit_atoms": len(s_fit),
        "rmsd_atoms": len(s_rep),
    }
    if permutation is not None:
        report["permutation"] = permutation.tolist()
    if src.points.shape[1] == 2:
        report["angle_degrees"] = angle_degrees(fit.rotation)
    if as_json:
        click.echo(json.dumps(report, indent=2))
        return
    con = _print_pose(fit, report, output)
    con.print(f"scale: {float(fit.scale):.6g}   rank: {int(fit.rank)}")
    con.print(f"RMSD before: {before:.6g}   after: {after:.6g}")
    if output is not None and output != STDOUT:
        con.print(f"aligned source written to {output}")


def _print_pose(fit, report: dict, output):
    """Print the rotation (and its angle in 2D) and translation for people; returns the
    console, on stderr when the aligned source goes to stdout."""
    con = console(stderr=output == STDOUT)
    con.print(f"rotation:\n{np.array2string(fit.rotation, precision=6, suppress_small=True)}")
    if "angle_degrees" in report:
        con.print(f"angle: {report['angle_degrees']:.4f} degrees")
    con.print(f"translation: {np.array2string(fit.translation, precision=6)}")
    return con


def _finish_icp(src, tgt, fit_atoms, fit, report, outputs: Outputs, keys) -> None:
    """Write the outputs of ``align --icp``: SOURCE transformed, and a figure of the source
    points that found a partner, with their partners."""
    out_key, plot_key = keys
    if out_key is not None:
        try:
            data, dtype_note = src.render(fit.apply)
        except PointFileError as e:
            raise Failure(str(e)) from None
        if dtype_note:
            note(f"note: {dtype_note}")
        outputs.put(out_key, data)
    if plot_key is not None:
        s_fit, t_fit = fit_atoms
        paired = fit.correspondences >= 0
        s_plot, t_plot = s_fit[paired], t_fit[fit.correspondences[paired]]
        title = f"ICP: fitness {report['fitness']:.3g}, {report['status']}"
        names = (Path(src.path).name, Path(tgt.path).name)
        writer = figure_writer(
            src.points[s_plot], tgt.points[t_plot], fit.apply(src.points[s_plot]), names, title
        )
        outputs.put_file(plot_key, writer)
    outputs.commit()
    note(f"ICP of {len(fit.correspondences)} source atoms onto {len(fit_atoms[1])} target atoms")


def _print_icp(fit, report, as_json: bool, output) -> None:
    full = {
        "rotation": fit.rotation.tolist(),
        "translation": fit.translation.tolist(),
        "scale": float(fit.scale),
        **report,
    }
    if fit.rotation.shape == (2, 2):
        full["angle_degrees"] = angle_degrees(fit.rotation)
    if as_json:
        click.echo(json.dumps(full, indent=2))
        return
    con = _print_pose(fit, full, output)
    con.print(f"scale: {float(fit.scale):.6g}")
    con.print(
        f"fitness: {full['fitness']:.6g}   inlier RMSE: {full['inlier_rmse']}   "
        f"status: {full['status']} after {full['iterations']} iterations"
    )
    if output is not None and output != STDOUT:
        con.print(f"aligned source written to {output}")
