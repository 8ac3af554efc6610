"""The ``shapematch`` command line: ``demo``, ``align`` and ``rmsd``.

Bad input (a missing file, an unparsable line, mismatched point counts, NaN, an unknown
format, an unwritable output) ends with exit status 2 and one line on stderr, never a
traceback, and leaves no partial output file.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import click
import numpy as np

import shapematch as sm
from shapematch.io import PointFile, PointFileError, atomic_write, read_points, write_points

_FAIL = 2
#: The bundled scenes of `simulate` (shapematch.scenes.SCENES, named here so that the
#: command line does not import the simulator until a scene runs).
SCENE_NAMES = ("lion-unicorn", "cubes", "plastic", "inverted")


class _Failure(click.ClickException):
    """A one-line error with exit status 2."""

    exit_code = _FAIL

    def show(self, file=None) -> None:
        click.echo(f"shapematch: error: {self.message}", err=True)


def _console(stderr: bool = False):
    from rich.console import Console

    return Console(stderr=stderr, highlight=False)


def _read(path: str, **kw) -> PointFile:
    try:
        return read_points(path, **kw)
    except PointFileError as e:
        raise _Failure(str(e)) from None


def _read_frame(path: str, frame: int, select: str | None) -> PointFile:
    """Frame ``frame`` of a multi-frame file; a single-frame file is used as it is."""
    if frame != 0 and len(_read(path, all_frames=True, select=select).points) == 1:
        frame = 0
    return _read(path, frame=frame, select=select)


def _check_output(out: Path, inputs: list[Path], force: bool) -> None:
    if not force and any(out.resolve() == p.resolve() for p in inputs):
        raise _Failure(f"{out}: would overwrite an input; use --force to allow it")


def _angle_degrees(r: np.ndarray) -> float:
    return math.degrees(math.atan2(float(r[1, 0]), float(r[0, 0])))


def _figures(source, target, aligned, paths, names, title) -> None:
    try:
        from shapematch.plot import plot_alignment

        plot_alignment(source, target, aligned, paths, names=names, title=title)
    except ImportError as e:
        raise _Failure(str(e)) from None
    except (OSError, ValueError) as e:
        raise _Failure(f"cannot write figure: {e}") from None


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(sm.__version__, prog_name="shapematch")
def main() -> None:
    """Fast, accurate shape matching: align point sets, measure RMSD."""


@main.command()
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("shapematch-demo"),
    show_default=True,
    help="Folder for the before/after figures.",
)
def demo(out_dir: Path) -> None:
    """Align the bundled unicorn onto the bundled lion and draw before/after figures."""
    from shapematch._data import load_shape

    unicorn, lion = load_shape("unicorn"), load_shape("lion")
    rigid = sm.align(unicorn, lion)
    similar = sm.align(unicorn, lion, scale=True)
    before = float(sm.rmsd(unicorn, lion, superpose=False))
    con = _console()
    con.print(
        f"[bold]shapematch {sm.__version__}[/]: the unicorn ({len(unicorn)} points) "
        f"onto the lion ({len(lion)} points), corresponding by index\n"
    )
    for name, fit in (("rigid (Kabsch)", rigid), ("similarity (Umeyama)", similar)):
        r = fit.rotation
        con.print(f"[bold]{name}[/]")
        con.print(
            f"  R = [[{r[0, 0]: .6f} {r[0, 1]: .6f}]\n       [{r[1, 0]: .6f} {r[1, 1]: .6f}]]"
        )
        con.print(f"  rotation angle = {_angle_degrees(r):.3f} degrees")
        con.print(f"  t = [{fit.translation[0]:.6f} {fit.translation[1]:.6f}]")
        con.print(f"  scale = {float(fit.scale):.6f}")
        con.print(f"  RMSD before = {before:.6f}, after = {float(fit.rmsd):.6f}\n")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise _Failure(f"{out_dir}: cannot create folder ({e.strerror or e})") from None
    written = []
    for tag, fit in (("rigid", rigid), ("similarity", similar)):
        paths = [out_dir / f"unicorn_onto_lion_{tag}.{ext}" for ext in ("png", "svg")]
        _figures(
            unicorn,
            lion,
            fit.apply(unicorn),
            paths,
            ("unicorn", "lion"),
            f"{tag} alignment: RMSD {before:.3f} → {float(fit.rmsd):.3f}",
        )
        written += paths
    con.print("figures: " + ", ".join(str(p) for p in written))


@main.command()
@click.argument("source", type=click.Path(dir_okay=False))
@click.argument("target", type=click.Path(dir_okay=False))
@click.option("--scale", is_flag=True, help="Also fit a uniform scale (Umeyama).")
@click.option("--reflection", is_flag=True, help="Allow an improper rotation (a mirror).")
@click.option("--weights", type=click.Path(dir_okay=False), help="One weight per point (text).")
@click.option(
    "-o",
    "--output",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Write the aligned source here, in the format of SOURCE.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON on stdout.")
@click.option(
    "--plot",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Write a before/after figure (PNG, SVG, PDF).",
)
@click.option(
    "--frame",
    type=int,
    default=0,
    show_default=True,
    help="Frame (model) of multi-frame XYZ/PDB/NPY inputs.",
)
@click.option(
    "--select", type=click.Choice(["ca"], case_sensitive=False), help="PDB: alpha carbons only."
)
@click.option("--force", is_flag=True, help="Allow the output to overwrite an input.")
def align(
    source, target, scale, reflection, weights, output, as_json, plot, frame, select, force
) -> None:
    """Find the rotation, translation (and scale) moving SOURCE onto TARGET.

    Points correspond by order. Formats: text/CSV (x y [z] per line), .npy, .xyz, .pdb,
    .ply, .obj.
    """
    src = _read_frame(source, frame, select)
    tgt = _read_frame(target, frame, select)
    inputs = [src.path, tgt.path]
    w = None
    if weights is not None:
        try:
            w = np.loadtxt(weights, ndmin=1, comments="#", delimiter=None)
        except OSError:
            raise _Failure(f"{weights}: no such file") from None
        except ValueError as e:
            raise _Failure(f"{weights}: cannot parse weights ({e})") from None
        inputs.append(Path(weights))
    if output is not None:
        _check_output(output, inputs, force)
    if src.points.shape != tgt.points.shape:
        raise _Failure(
            f"{source} has {len(src.points)} points of dimension {src.points.shape[1]}, "
            f"{target} has {len(tgt.points)} of dimension {tgt.points.shape[1]}"
        )
    try:
        fit = sm.align(src.points, tgt.points, weights=w, scale=scale, reflection=reflection)
    except ValueError as e:
        raise _Failure(str(e)) from None
    aligned = fit.apply(src.points)
    before = float(sm.rmsd(src.points, tgt.points, superpose=False))
    if output is not None:
        try:
            write_points(output, aligned, src)
        except PointFileError as e:
            raise _Failure(str(e)) from None
    if plot is not None:
        _figures(
            src.points,
            tgt.points,
            aligned,
            [plot],
            (Path(source).name, Path(target).name),
            f"RMSD {before:.4g} → {float(fit.rmsd):.4g}",
        )
    report = {
        "rotation": fit.rotation.tolist(),
        "translation": fit.translation.tolist(),
        "scale": float(fit.scale),
        "rmsd_before": before,
        "rmsd_after": float(fit.rmsd),
        "rank": int(fit.rank),
    }
    if src.points.shape[1] == 2:
        report["angle_degrees"] = _angle_degrees(fit.rotation)
    if as_json:
        click.echo(json.dumps(report, indent=2))
        return
    con = _console()
    con.print(f"rotation:\n{np.array2string(fit.rotation, precision=6, suppress_small=True)}")
    if "angle_degrees" in report:
        con.print(f"angle: {report['angle_degrees']:.4f} degrees")
    con.print(f"translation: {np.array2string(fit.translation, precision=6)}")
    con.print(f"scale: {float(fit.scale):.6g}   rank: {int(fit.rank)}")
    con.print(f"RMSD before: {before:.6g}   after: {float(fit.rmsd):.6g}")
    if output is not None:
        con.print(f"aligned source written to {output}")


@main.command()
@click.argument("reference", type=click.Path(dir_okay=False))
@click.argument("frames", nargs=-1, required=True, type=click.Path())
@click.option(
    "-o",
    "--output",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Write the CSV here instead of stdout.",
)
@click.option(
    "--plot",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Write a figure of RMSD over frames.",
)
@click.option(
    "--select", type=click.Choice(["ca"], case_sensitive=False), help="PDB: alpha carbons only."
)
@click.option("--force", is_flag=True, help="Allow the output to overwrite an input.")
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
def rmsd(reference, frames, output, plot, select, force, use_dask, scheduler) -> None:
    """Per-frame RMSD of FRAMES against REFERENCE after optimal superposition.

    FRAMES are files, or one multi-frame file (XYZ, PDB models, or a (frames, n, d) .npy);
    with --dask, one .zarr store or .npy file that need not fit in memory. Prints CSV
    (frame,source,rmsd).
    """
    ref = _read(reference, select=select)
    if output is not None:
        _check_output(output, [ref.path, *map(Path, frames)], force)
    if scheduler is not None and not use_dask:
        raise _Failure("--scheduler needs --dask")
    if use_dask:
        values = _rmsd_dask(ref, frames, scheduler)
        labels = [frames[0]] * len(values)
        _write_rmsd(values, labels, output, plot, reference)
        return
    stacks, labels = [], []
    progress = None
    if len(frames) > 20:
        from rich.progress import Progress

        progress = Progress(console=_console(stderr=True), transient=True)
        progress.start()
        task = progress.add_task("reading frames", total=len(frames))
    try:
        for f in frames:
            pf = _read(f, all_frames=True, select=select)
            if pf.points.shape[1:] != ref.points.shape:
                raise _Failure(
                    f"{f} has frames of {pf.points.shape[1]} points of dimension "
                    f"{pf.points.shape[2]}, the reference {len(ref.points)} of dimension "
                    f"{ref.points.shape[1]}"
                )
            stacks.append(pf.points)
            labels += [f] * len(pf.points)
            if progress is not None:
                progress.advance(task)
    finally:
        if progress is not None:
            progress.stop()
    stack = np.concatenate(stacks)
    try:
        values = sm.rmsd(stack, ref.points)
    except ValueError as e:
        raise _Failure(str(e)) from None
    _write_rmsd(values, labels, output, plot, reference)


def _write_rmsd(values, labels, output, plot, reference) -> None:
    """The per-frame CSV (stdout or an atomically written file) and the optional figure."""
    lines = ["frame,source,rmsd"] + [
        f"{i},{_csv_field(lab)},{v:.10g}" for i, (lab, v) in enumerate(zip(labels, values))
    ]
    text = "\n".join(lines) + "\n"
    if plot is not None:
        try:
            from shapematch.plot import plot_rmsd

            plot_rmsd(values, plot, title=f"against {Path(reference).name}")
        except ImportError as e:
            raise _Failure(str(e)) from None
        except (OSError, ValueError) as e:
            raise _Failure(f"cannot write figure: {e}") from None
    if output is None:
        sys.stdout.write(text)
        return

    try:
        atomic_write(output, lambda fh: fh.write(text))
    except PointFileError as e:
        raise _Failure(str(e)) from None


@main.command()
@click.argument(
    "scene",
    required=False,
    default="lion-unicorn",
    type=click.Choice(list(SCENE_NAMES)),
)
@click.option("--steps", type=click.IntRange(min=1), help="Number of steps (default: the scene's).")
@click.option(
    "--out",
    "out",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Animation file, .gif or .mp4 (default: SCENE.gif); metrics go beside it as .csv.",
)
@click.option(
    "--every",
    type=click.IntRange(min=1),
    default=5,
    show_default=True,
    help="Steps between frames of the animation.",
)
def simulate(scene: str, steps: int | None, out: Path | None, every: int) -> None:
    """Run a bundled soft-body scene and write an animation and per-step metrics.

    Scenes: lion-unicorn (2D, default) the seed's shapes dropped onto the ground and each
    other; cubes (3D) rigid, linear and quadratic bars under the same load; plastic (3D) a
    plastic cube pressed and released; inverted (3D) a body mirrored and flattened,
    recovering.
    """
    from rich.progress import Progress

    from shapematch.scenes import SCENES

    sc = SCENES[scene]()
    n = steps or sc.steps
    out = out or Path(f"{scene}.gif")
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise _Failure(f"{out}: animations are .gif or .mp4")
    if not out.parent.is_dir():
        raise _Failure(f"{out}: folder {out.parent} does not exist")
    csv_path = out.with_suffix(".csv")
    w = sc.world
    frames = [w.positions]
    header = ["step", "time", "kinetic", "potential", "energy", "max_speed"]
    header += [f"p{a}" for a in "xyz"[: w.dim]] + ["Lx", "Ly", "Lz"]
    rows = []
    with Progress(console=_console(stderr=True), transient=True) as progress:
        task = progress.add_task(f"simulating {scene}", total=n)
        for i in range(n):
            if sc.action is not None:
                sc.action(w, i)
            w.step(sc.dt)
            m = w.metrics(sc.dt)
            rows.append(
                [
                    i + 1,
                    (i + 1) * sc.dt,
                    m["kinetic"],
                    m["potential"],
                    m["kinetic"] + m["potential"],
                    m["max_speed"],
                    *m["linear_momentum"],
                    *m["angular_momentum"],
                ]
            )
            if (i + 1) % every == 0:
                frames.append(w.positions)
            progress.advance(task)
    lines = [",".join(header)] + [",".join(f"{v:.10g}" for v in r) for r in rows]
    groups = [w.body_slice(b) for b in range(len(w.bodies))]
    ground = 0.0 if scene in ("lion-unicorn", "plastic") else None
    try:
        from shapematch.plot import write_animation

        write_animation(
            frames, groups, out, colors=sc.colors, view=sc.view, title=scene, ground=ground
        )
        atomic_write(csv_path, lambda f: f.write("\n".join(lines) + "\n"))
    except ImportError as e:
        raise _Failure(str(e)) from None
    except (OSError, ValueError) as e:
        raise _Failure(f"cannot write {out}: {e}") from None
    _console().print(
        f"{scene}: {n} steps of {sc.dt:.4g} s, {len(w)} particles; "
        f"animation {out} ({len(frames)} frames), metrics {csv_path}"
    )


def _rmsd_dask(ref: PointFile, frames: tuple[str, ...], scheduler: str | None) -> np.ndarray:
    """Per-frame RMSD of one lazily read .zarr/.npy input, chunk by chunk."""
    if len(frames) != 1:
        raise _Failure("--dask takes one FRAMES input (a .zarr store or a .npy file)")
    path = Path(frames[0])
    try:
        import shapematch.dask as smd
    except ImportError as e:
        raise _Failure(str(e)) from None
    try:
        if path.suffix.lower() == ".zarr":
            lazy = smd.from_zarr(str(path))
        elif path.suffix.lower() == ".npy":
            lazy = smd.from_npy(str(path))
        else:
            raise _Failure(f"{path}: --dask reads .zarr stores and .npy files")
    except _Failure:
        raise
    except Exception as e:  # the readers raise many kinds on a missing or malformed store
        raise _Failure(f"{path}: cannot read ({e})") from None
    if lazy.ndim != 3 or lazy.shape[1:] != ref.points.shape:
        raise _Failure(f"{path} has shape {lazy.shape}, the reference {ref.points.shape}")
    result = smd.rmsd(lazy, ref.points.astype(lazy.dtype))
    try:
        if scheduler is None:
            from dask.diagnostics import ProgressBar

            with ProgressBar(out=sys.stderr, minimum=1.0):
                return result.compute()
        from distributed import Client

        try:
            client = Client(scheduler, timeout="5s")
        except (OSError, TimeoutError) as e:
            raise _Failure(f"cannot reach the scheduler at {scheduler}: {e}") from None
        with client:
            return client.compute(result).result()
    except ValueError as e:
        raise _Failure(str(e)) from None


def _csv_field(s: str) -> str:
    return f'"{s}"' if any(c in s for c in ',"\n') else s


if __name__ == "__main__":
    main()
