"""``shapematch procrustes``: generalized Procrustes analysis of many point files."""

from __future__ import annotations

import csv
import io
import json
import sys
import warnings
from pathlib import Path

import click
import numpy as np

import shapematch as sm
from shapematch._procrustes import MAX_ITER
from shapematch._shape_space import DISTANCES
from shapematch.cli._common import (
    Failure,
    console,
    note,
    one_line,
    read,
    read_weights,
    select_option,
    selections,
)
from shapematch.cli._output import STDOUT, Outputs

#: Files up to this many get a colour and a legend entry each in the figure.
_LEGEND_FILES = 10


@click.command()
@click.argument("files", nargs=-1, required=True, type=click.Path())
@click.option(
    "-o", "--output", help="Write the aligned shapes as one (K, n, d) .npy array ('-': stdout)."
)
@click.option("--plot", help="Write a figure of the aligned shapes and the consensus.")
@click.option(
    "--no-scale",
    is_flag=True,
    help="Keep size: rigid fits, the consensus their mean (size-and-shape).",
)
@click.option("--reflection", is_flag=True, help="Allow mirror-image fits.")
@click.option("--weights", type=click.Path(dir_okay=False), help="One weight per landmark (text).")
@click.option(
    "--distance",
    type=click.Choice(DISTANCES),
    help="Procrustes distance reported (default full; not with --no-scale).",
)
@click.option(
    "--tol",
    type=click.FloatRange(min=0),
    default=1e-7,
    show_default=True,
    help="Stop when the objective changes by at most this.",
)
@click.option(
    "--max-iter",
    type=click.IntRange(min=1, max=MAX_ITER),
    default=2000,
    show_default=True,
    help=f"Most alignment passes (at most {MAX_ITER:,}).",
)
@select_option
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON on stdout.")
@click.option("--force", is_flag=True, help="Allow an output to overwrite an input.")
def procrustes(
    files,
    output,
    plot,
    no_scale,
    reflection,
    weights,
    distance,
    tol,
    max_iter,
    select,
    as_json,
    force,
) -> None:
    """Superpose the shapes in FILES onto their consensus (generalized Procrustes analysis).

    Every frame of every file is one shape (an XYZ or PDB file's frames, a (K, n, d) .npy);
    points correspond by order. Prints CSV (shape,source,frame,distance,centroid_size): the
    Procrustes distance of each shape to the consensus and its centroid size; -o writes the
    aligned shapes.
    """
    if as_json and output == STDOUT:
        raise Failure("--json and -o - both write to standard output")
    if no_scale and distance:
        raise Failure("--distance chooses a shape distance: not with --no-scale")
    if output is not None and output != STDOUT and Path(output).suffix.lower() != ".npy":
        raise Failure(f"-o {output}: the aligned shapes are written as one .npy array")
    inputs = [*files] + ([weights] if weights else [])
    outputs = Outputs(inputs, force)
    out_key = outputs.plan(output, "-o") if output is not None else None
    plot_key = outputs.plan(plot, "--plot") if plot is not None else None
    stacks: list[np.ndarray] = []
    sources: list[str] = []
    frames: list[int] = []
    edges = None
    for f in files:
        pf = read(f, all_frames=True)
        idx = selections(pf, select, None).report
        pts = pf.points[:, idx]
        if stacks and pts.shape[1:] != stacks[0].shape[1:]:
            raise Failure(
                f"{f} has {pts.shape[1]} points of dimension {pts.shape[2]}, {files[0]} has "
                f"{stacks[0].shape[1]} of dimension {stacks[0].shape[2]}"
            )
        if edges is None:
            edges = pf.edges(idx)
        stacks.append(pts)
        sources += [f] * len(pts)
        frames += list(range(len(pts)))
    shapes = np.concatenate(stacks)
    w = read_weights(weights, shapes.shape[1]) if weights else None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        try:
            result = sm.procrustes(
                shapes,
                scale=not no_scale,
                reflection=reflection,
                weights=w,
                tol=tol,
                max_iter=max_iter,
                distance=distance,
            )
        except (ValueError, TypeError) as e:
            raise Failure(str(e)) from None
    if out_key is not None:
        buf = io.BytesIO()
        np.save(buf, result.aligned)
        outputs.put(out_key, buf.getvalue())
    if plot_key is not None:
        groups = np.repeat(np.arange(len(stacks)), [len(s) for s in stacks])
        few = len(stacks) <= _LEGEND_FILES
        writer = _figure(
            result,
            edges,
            groups if few else None,
            [Path(f).name for f in files] if few else ["shapes"],
            f"{len(shapes)} shapes, {result.iterations} iterations",
        )
        outputs.put_file(plot_key, writer)
    outputs.commit()
    for warning in caught:
        note(f"warning: {one_line(warning.message)}")
    kind = "size-and-shape" if no_scale else (distance or "full")
    note(
        f"{len(shapes)} shapes of {shapes.shape[1]} points, {result.iterations} iterations, "
        f"{kind} distances"
    )
    if as_json:
        report = {
            "iterations": result.iterations,
            "consensus": result.consensus.tolist(),
            "distances": result.distances.tolist(),
            "centroid_sizes": result.centroid_sizes.tolist(),
            "sources": sources,
            "frames": frames,
            "distance": kind,
        }
        click.echo(json.dumps(report, indent=2))
        return
    buf_csv = io.StringIO()
    table = csv.writer(buf_csv, lineterminator="\n")
    table.writerow(["shape", "source", "frame", "distance", "centroid_size"])
    table.writerows(
        [i, src, fr, f"{d:.10g}", f"{c:.10g}"]
        for i, (src, fr, d, c) in enumerate(
            zip(sources, frames, result.distances, result.centroid_sizes)
        )
    )
    (sys.stderr if output == STDOUT else sys.stdout).write(buf_csv.getvalue())
    if output is not None and output != STDOUT:
        console(stderr=True).print(f"aligned shapes written to {output}")


def _figure(result, edges, groups, labels, title):
    def write(path: str) -> None:
        try:
            from shapematch.plot import plot_procrustes
        except ImportError as e:
            raise Failure(str(e)) from None
        plot_procrustes(
            result.aligned,
            result.consensus,
            [path],
            edges=edges,
            groups=groups,
            labels=labels,
            title=title,
        )

    return write
