"""The `qd` command line: parses, prints, and maps QdError to one line + exit code.

Sub-command groups live in cli/<group>.py files; each only parses and prints, the
work is done by library modules that tests call directly.
"""

from __future__ import annotations

from typing import Annotated

import typer
from typer.core import TyperGroup, TyperOption

from qdcli import __version__
from qdcli.cli.baseline import register as register_baseline
from qdcli.cli.bench import register as register_bench
from qdcli.cli.config import config_app
from qdcli.cli.experiment import register as register_experiment
from qdcli.cli.findings import register as register_findings
from qdcli.cli.init import register as register_init
from qdcli.cli.maps import maps_app
from qdcli.cli.plot import register as register_plot
from qdcli.cli.train import register as register_training
from qdcli.cli.video import register as register_video
from qdcli.errors import QdError

_type_shown = TyperOption.display_type_rich


def _no_type_for_a_flag(self: TyperOption, ctx) -> str | None:
    return "" if self.is_flag else _type_shown(self, ctx)


# typer's help shows every option's type, `<bool>` for a flag too (--resume, --dry-run,
# -h), as if it took a value: a flag shows none, as in click's own help.
TyperOption.display_type_rich = _no_type_for_a_flag  # type: ignore[method-assign]


class _QdGroup(TyperGroup):
    """Root group: every QdError raised by any sub-command becomes one line, exit 2."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except QdError as err:
            typer.echo(f"qd: error: {err}", err=True)
            raise typer.Exit(2) from None
        except OSError as err:  # a full or read-only disk: one line, not a traceback
            where = f"{err.filename}: " if err.filename else ""
            typer.echo(f"qd: error: {where}{err.strerror or err}", err=True)
            raise typer.Exit(2) from None


app = typer.Typer(
    cls=_QdGroup,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},  # inherited by every command
)


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"qd {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version", help="Print the version and exit.", is_eager=True, callback=_print_version
        ),
    ] = False,
) -> None:
    """qd: modular reinforcement learning (Q-decomposition) in Doom."""


register_init(app)
app.add_typer(maps_app, name="maps")
app.add_typer(config_app, name="config")
register_training(app)
register_baseline(app)
register_plot(app)
register_findings(app)
register_video(app)

register_experiment(app)  # the `experiment` group
register_bench(app)
