"""The `qd` command line: parses, prints, and maps QdError to one line + exit code.

Sub-command groups live in cli_<group>.py files; each only parses and prints, the
work is done by library modules that tests call directly.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from typer.core import TyperGroup

from qdcli.cli_config import config_app
from qdcli.cli_maps import maps_app
from qdcli.cli_plot import register as register_plot
from qdcli.cli_train import register as register_training
from qdcli.cli_video import register as register_video
from qdcli.errors import QdError


class _QdGroup(TyperGroup):
    """Root group: every QdError raised by any sub-command becomes one line, exit 2."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except QdError as err:
            typer.echo(f"qd: error: {err}", err=True)
            raise typer.Exit(2) from None


app = typer.Typer(
    cls=_QdGroup,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    help="qd: modular reinforcement learning (Q-decomposition) in Doom.",
)
app.add_typer(maps_app, name="maps")
app.add_typer(config_app, name="config")
register_training(app)
register_plot(app)
register_video(app)


@app.command()
def bench(
    config: Annotated[Path, typer.Option("--config", help="Experiment config.")] = Path(
        "experiments/thesis.toml"
    ),
    map_name: Annotated[str, typer.Option("--map", help="Map to measure on.")] = (
        "deathmatch_practice"
    ),
    steps: Annotated[int, typer.Option("--steps", help="Learning steps per measurement.")] = 3000,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Measure engine vs. learning-loop speed (steps/s) on one pinned core."""
    import json

    from qdcli.bench import run_bench
    from qdcli.config import load_config

    cfg = load_config(config)
    if map_name not in cfg.maps:
        raise QdError(f"--map: unknown map {map_name!r} (known: {', '.join(cfg.maps)})")
    if steps < 100:
        raise QdError(f"--steps: must be >= 100, got {steps}")
    result = run_bench(cfg, map_name, steps)
    if as_json:
        typer.echo(json.dumps(result))
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"qd bench on {map_name}, {steps} steps, one pinned core")
    t.add_column("measurement")
    t.add_column("value", justify="right")
    for k, v in result.items():
        t.add_row(k, str(v))
    Console().print(t)
