"""`qd init DIR`: editable copies of the shipped configs and maps."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from qdcli.data import write_copies


def init(
    folder: Annotated[Path, typer.Argument(help="Folder to write experiments/ and maps/ into.")],
) -> None:
    """Write editable copies of the shipped configs and maps into FOLDER.

    FOLDER/experiments/ gets the configs, FOLDER/maps/ the map sources and their WADs;
    the copied configs play the copied maps (their `wad` paths are relative to them).
    """
    written = write_copies(folder)
    configs = [p for p in written if p.parent.name == "experiments"]
    typer.echo(
        f"wrote {len(configs)} configs to {folder / 'experiments'} and "
        f"{len(written) - len(configs)} map files to {folder / 'maps'}"
    )
    typer.echo(
        f"  train with one:       qd pretrain --config {folder / 'experiments' / 'quick.toml'}"
    )
    typer.echo(f"  after editing a map:  qd maps build --src {folder / 'maps'}")


def register(app: typer.Typer) -> None:
    app.command("init")(init)
