"""``shapematch simulate``: a bundled soft-body scene, as an animation and metrics."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import click

from shapematch.cli._common import Failure, console, progress_display
from shapematch.cli._output import Outputs

#: The bundled scenes of `simulate` (shapematch.scenes.SCENES, named here so that the
#: command line does not import the simulator until a scene runs).
SCENE_NAMES = ("lion-unicorn", "cubes", "plastic", "inverted")

#: What the animations name each scene's bodies in their legends, in the scene's order.
BODY_LABELS = {
    "lion-unicorn": ("lion", "unicorn"),
    "cubes": ("rigid", "linear", "quadratic"),
    "plastic": ("plastic cube",),
    "inverted": ("inverted block",),
}
#: The ground height of the scenes that have one (the World keeps it in the core).
GROUND = {"lion-unicorn": 0.0, "cubes": 0.0, "plastic": 0.0}
#: The most frames an animation keeps: past it every other frame is dropped and the steps
#: between frames doubled, so a run of any length keeps 300-600 evenly spaced frames (the
#: GIF writer holds every frame's image, 640 x 480 bytes, until it has them all).
MAX_FRAMES = 600


@click.command()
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
    help="Steps between frames of the animation (doubled whenever 600 frames are reached).",
)
@click.option("--force", is_flag=True, help="Replace files that were not named (the .csv).")
def simulate(scene: str, steps: int | None, out: Path | None, every: int, force: bool) -> None:
    """Run a bundled soft-body scene and write an animation and per-step metrics.

    Scenes: lion-unicorn (2D, default) the seed's shapes dropped onto the ground and each
    other; cubes (3D) rigid, linear and quadratic bars under the same load; plastic (3D) a
    plastic cube pressed and released; inverted (3D) a body mirrored and flattened,
    recovering.

    Memory does not grow with --steps: at most 600 frames are kept (beyond that every other
    one is dropped and --every doubled), and the metrics go to a temporary file beside the
    CSV as they are computed (about 200 bytes a step on disk). A run needs at most about
    190 MB beyond the program itself (measured: 256 MB resident at 600 frames of
    lion-unicorn, the largest scene, 69 MB at 21): the frames' positions (600 x particles x
    24 bytes: 9 MB) and, while a .gif is written, its images (0.3 MB each).
    A failed allocation is one line on stderr and exit status 2.
    """
    named = out is not None
    out = out or Path(f"{scene}.gif")
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise Failure(f"{out}: animations are .gif or .mp4")
    if not out.parent.is_dir():
        raise Failure(f"{out}: folder {out.parent} does not exist")
    csv_path = out.with_suffix(".csv")
    # A file the user did not name is not replaced without being asked.
    for path, implicit in ((out, not named), (csv_path, True)):
        if implicit and not force and os.path.lexists(path):
            raise Failure(f"{path} exists and would be replaced; use --force to allow it")
    outputs = Outputs([], force)
    out_key = outputs.plan(out, "--out")
    csv_key = outputs.plan(csv_path, "--out (metrics)")
    if out.suffix.lower() == ".mp4":
        from shapematch.plot import ffmpeg_path

        if ffmpeg_path() is None:
            raise Failure(f"{out}: writing .mp4 needs ffmpeg on the PATH; write a .gif instead")

    # The metrics of every step go to disk as they come (a temporary beside the CSV, so
    # that the rename at commit stays on one file system), not into a list.
    try:
        table = tempfile.TemporaryFile("w+", dir=csv_path.parent, prefix=".shapematch-")
    except OSError as e:
        raise Failure(f"{csv_path}: cannot write ({e.strerror or e})") from None
    try:
        with table:
            _run(scene, steps, every, out, csv_path, outputs, out_key, csv_key, table)
    except (MemoryError, RuntimeError) as e:
        # A thread refused (the progress display's) is memory too: its stack cannot be had.
        if isinstance(e, RuntimeError) and "thread" not in str(e):
            raise
        raise Failure(
            f"out of memory running {scene} (see 'shapematch simulate --help' for what a "
            "run needs); nothing was written"
        ) from None


def _run(scene, steps, every, out, csv_path, outputs, out_key, csv_key, table) -> None:
    from shapematch.scenes import SCENES

    sc = SCENES[scene]()
    n = steps or sc.steps
    w = sc.world
    frames, times = [w.positions], [0.0]
    # "potential" is the shape-matching energy; "energy" adds gravity's (World.energy).
    header = ["step", "time", "kinetic", "potential", "energy", "max_speed"]
    header += [f"p{a}" for a in "xyz"[: w.dim]] + ["Lx", "Ly", "Lz"]
    table.write(",".join(header) + "\n")
    # One progress display for the two phases: stepping, then rendering (at commit).
    with progress_display() as progress:
        task = progress.add_task(f"simulating {scene}", total=n)
        render_task = progress.add_task("rendering the animation", total=None, start=False)
        for i in range(n):
            if sc.action is not None:
                sc.action(w, i)
            w.step(sc.dt)
            m = w.metrics(sc.dt)
            row = [
                i + 1,
                (i + 1) * sc.dt,
                m["kinetic"],
                m["potential"],
                w.energy(sc.dt),
                m["max_speed"],
                *m["linear_momentum"],
                *m["angular_momentum"],
            ]
            table.write(",".join(f"{v:.10g}" for v in row) + "\n")
            if (i + 1) % every == 0:
                frames.append(w.positions)
                times.append((i + 1) * sc.dt)
                if len(frames) > MAX_FRAMES:
                    # Frame k is at step k * every: the even ones are those of the doubled
                    # stride, the newest included (MAX_FRAMES is even).
                    frames, times, every = frames[::2], times[::2], 2 * every
            progress.advance(task)
        groups = [w.body_slice(b) for b in range(len(w.bodies))]

        def animate(path: str) -> None:
            progress.start_task(render_task)
            progress.update(render_task, total=len(frames))
            try:
                from shapematch.plot import write_animation

                write_animation(
                    frames,
                    groups,
                    path,
                    colors=sc.colors,
                    view=sc.view,
                    title=f"{scene} ({w.dim}D)",
                    ground=GROUND.get(scene),
                    labels=BODY_LABELS[scene],
                    times=times,
                    progress=lambda: progress.advance(render_task),
                )
            except ImportError as e:
                raise Failure(str(e)) from None

        def copy_table(path: str) -> None:
            table.seek(0)
            with open(path, "w") as f:
                shutil.copyfileobj(table, f)

        outputs.put_file(out_key, animate)
        outputs.put_file(csv_key, copy_table)
        outputs.commit()
    console().print(
        f"{scene}: {n} steps of {sc.dt:.4g} s, {len(w)} particles; "
        f"animation {out} ({len(frames)} frames), metrics {csv_path}"
    )
