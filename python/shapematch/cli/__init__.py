"""The ``shapematch`` command line: ``demo``, ``align``, ``rmsd``, ``rmsd-matrix``,
``superpose``, ``rmsf``, ``procrustes`` and ``simulate``.

One module per command; the rules every command follows are shared: selections and
one-line failures in ``_common``, outputs (checked against inputs, all-or-nothing, modes,
signals) in ``_output``. Every expected failure, click's usage errors included, is one line
on stderr with exit status 2, never a traceback.
"""

from __future__ import annotations

import sys

import click

import shapematch as sm
from shapematch.cli import _output
from shapematch.cli._common import FAIL, one_line
from shapematch.cli.align import align
from shapematch.cli.demo import demo
from shapematch.cli.procrustes import procrustes
from shapematch.cli.rmsd import rmsd
from shapematch.cli.rmsd_matrix import rmsd_matrix
from shapematch.cli.rmsf import rmsf
from shapematch.cli.simulate import SCENE_NAMES, simulate
from shapematch.cli.superpose import superpose

__all__ = ["SCENE_NAMES", "main"]


class _Group(click.Group):
    """click's handling, with usage errors folded into one line and temporaries removed on
    every way out."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        _output.install_signal_handlers()
        try:
            rv = super().main(args, prog_name or "shapematch", complete_var, False, **extra)
        except click.UsageError as e:
            path = e.ctx.command_path if e.ctx else "shapematch"
            click.echo(
                f"{path}: error: {one_line(e.format_message())} (see '{path} --help')", err=True
            )
            sys.exit(FAIL)
        except click.ClickException as e:
            e.show()
            sys.exit(e.exit_code)
        except click.Abort:
            click.echo("shapematch: interrupted", err=True)
            sys.exit(130)
        finally:
            _output.cleanup()
        sys.exit(rv if isinstance(rv, int) else 0)

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:
            # As click.Abort, before click's own handling, which prints an empty line first.
            raise click.Abort() from None


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(sm.__version__, prog_name="shapematch")
def main() -> None:
    """Fast, accurate shape matching: align point sets and trajectories, measure RMSD."""


for _command in (demo, align, rmsd, rmsd_matrix, superpose, rmsf, procrustes, simulate):
    main.add_command(_command)
