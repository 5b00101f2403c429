"""`qd maps ...`: build, list, show and check the maps. Parses and prints only."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

from qdcli.config import DEFAULT_CONFIG
from qdcli.data import map_source_names
from qdcli.errors import QdError
from qdcli.world import map_build as maps

maps_app = typer.Typer(no_args_is_help=True, help="Build, list, draw and check the maps.")

SrcOpt = Annotated[
    Path | None,
    typer.Option(
        "--src",
        help="Folder of map sources <name>.toml and their WADs, e.g. DIR/maps from "
        "`qd init DIR` (default: the maps shipped with qd).",
        show_default=False,
    ),
]


@maps_app.command("build")
def build(
    src: SrcOpt = None,
    out: Annotated[
        Path | None,
        typer.Option(help="Folder for the built WADs (default: beside their sources)."),
    ] = None,
) -> None:
    """Build every map from SRC/<name>.toml into OUT/<name>.wad and check it loads.

    Every map is built and loaded by the engine before any WAD is replaced."""
    from qdcli.world.engine import check_map  # vizdoom: only where a map is checked

    for path in maps.build_all(out, src_dir=src, check=check_map):
        typer.echo(f"built {path}")


@maps_app.command("list")
def list_maps(
    config: Annotated[
        str,
        typer.Option(
            help="Experiment config (a path or a shipped name) with the maps' episode rules."
        ),
    ] = DEFAULT_CONFIG,
    src: SrcOpt = None,
) -> None:
    """Each map: purpose, size, items and enemies, spawn rule, start, and how episodes end."""
    from qdcli.config import load_config

    rules = load_config(config).maps
    console = Console(markup=False)
    sources = map_source_names(src)
    # The config's maps in its order, then any other source in the folder.
    for name in [*(m for m in rules if m in sources), *(m for m in sources if m not in rules)]:
        s = maps.map_summary(name, src)
        table = Table(
            title=Text(name, style="bold"),
            title_justify="left",
            show_header=False,
            box=None,
            padding=(0, 2),
        )
        table.add_column(style="dim", no_wrap=True)
        table.add_column(overflow="fold")
        table.add_row("purpose", s["purpose"])
        table.add_row(
            "size",
            f"{s['size'][0]} x {s['size'][1]} map units, {s['rooms']} "
            f"room{'s' if s['rooms'] > 1 else ''}",
        )
        items = ", ".join(f"{n} {k}" for k, n in s["items"].items())
        table.add_row("items", f"{s['n_items']}: {items}" if items else "none")
        table.add_row(
            "enemies",
            f"{s['enemies_at_start']} at start, {s['spawn']}" if s["enemies_at_start"] else "none",
        )
        table.add_row(
            "player",
            f"{s['health']} health, {s['shells']} shells, "
            f"{s['starts']} start spot{'s' if s['starts'] > 1 else ''}",
        )
        table.add_row("drains", ", ".join(s["drains"]) or "none")
        if name in rules:
            r = rules[name]
            table.add_row(
                "episode ends",
                f"{', '.join(r.ends_on)}; timeout {r.timeout} tics ({r.timeout / 35:.0f} s)",
            )
        console.print(table)
        console.print()


@maps_app.command("show")
def show(
    name: Annotated[str, typer.Argument(help="A map whose source is in --src (qd maps list).")],
    out: Annotated[
        Path | None, typer.Option(help="PNG file (default results/maps/NAME.png).")
    ] = None,
    src: SrcOpt = None,
) -> None:
    """Draw a top view of map NAME (walls, items, spawn spots, starts) as a PNG."""
    from qdcli.world import mapview  # matplotlib only when drawing

    source = maps.load(name, src)
    path = mapview.save_png(source, out or Path("results") / "maps" / f"{name}.png")
    typer.echo(f"wrote {path}")


@maps_app.command("check")
def check(
    target: Annotated[str, typer.Argument(help="A map name or a path to a .wad file.")],
    src: SrcOpt = None,
) -> None:
    """Load a map in a child process and report whether the engine accepts it."""
    if target in map_source_names(src):
        maps.load(target, src)  # the source's own rules first (e.g. no overlapping rooms)
        path = Path(src or maps.MAP_SOURCES_DIR) / f"{target}.wad"
    elif target.endswith(".wad") or Path(target).is_file():
        path = Path(target)
    else:
        known = ", ".join(map_source_names(src))
        raise QdError(f"unknown map '{target}' (known: {known}, or a .wad path)")
    from qdcli.world.engine import check_map

    check_map(path, maps.LUMP)
    typer.echo(f"ok {path}")
