"""``shapematch demo``: the bundled unicorn onto the bundled lion, with figures."""

from __future__ import annotations

from pathlib import Path

import click

import shapematch as sm
from shapematch.cli._common import Failure, console
from shapematch.cli._output import Outputs
from shapematch.cli.align import angle_degrees, figure_writer


@click.command()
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
    from shapematch.plot import outline_edges

    unicorn, lion = load_shape("unicorn"), load_shape("lion")
    rigid = sm.align(unicorn, lion)
    similar = sm.align(unicorn, lion, scale=True)
    before = float(sm.rmsd(unicorn, lion, superpose=False))
    con = console()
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
        con.print(f"  rotation angle = {angle_degrees(r):.3f} degrees")
        con.print(f"  t = [{fit.translation[0]:.6f} {fit.translation[1]:.6f}]")
        con.print(f"  scale = {float(fit.scale):.6f}")
        con.print(f"  RMSD before = {before:.6f}, after = {float(fit.rmsd):.6f}\n")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise Failure(f"{out_dir}: cannot create folder ({e.strerror or e})") from None
    outputs = Outputs([], force=False)
    written = []
    for tag, fit in (("rigid", rigid), ("similarity", similar)):
        title = f"{tag} alignment: RMSD {before:.3f} → {float(fit.rmsd):.3f}"
        for ext in ("png", "svg"):
            path = out_dir / f"unicorn_onto_lion_{tag}.{ext}"
            key = outputs.plan(path, "--out")
            writer = figure_writer(
                unicorn,
                lion,
                fit.apply(unicorn),
                names=("unicorn", "lion"),
                title=title,
                edges=outline_edges(len(unicorn)),
            )
            outputs.put_file(key, writer)
            written.append(path)
    outputs.commit()
    con.print("figures: " + ", ".join(str(p) for p in written))
