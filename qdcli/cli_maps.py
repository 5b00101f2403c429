"""`qd maps ...`: build, list, show and check the maps. Parses and prints only."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from qdcli import maps
from qdcli.config import MAP_NAMES
from qdcli.engine import check_map
from qdcli.errors import QdError

maps_app = typer.Typer(no_args_is_help=True, help="Build, list, draw and check the maps.")


@maps_app.command("build")
def build(
    out: Annotated[Path, typer.Option(help="Folder for the built WADs.")] = maps.MAP_SOURCES_DIR,
) -> None:
    """Build every map from maps/<name>.toml into OUT/<name>.wad and check it loads."""
    for path in maps.build_all(out):
        check_map(path, maps.LUMP)
        typer.echo(f"built {path}")


@maps_app.command("list")
def list_maps() -> None:
    """A table of the maps: size, items, enemies, start spots, rules; then each purpose."""
    table = Table(title="qd maps")
    for col in ("map", "size", "items", "enemies", "starts", "player", "drain", "ends"):
        table.add_column(col, no_wrap=col in ("map", "size"), overflow="fold")
    purposes = []
    for name in MAP_NAMES:
        s = maps.map_summary(name)
        items = ", ".join(f"{n} {k}" for k, n in s["items"].items()) or "-"
        table.add_row(
            name,
            f"{s['size'][0]}x{s['size'][1]}",
            items,
            f"{s['enemies_at_start']}: {s['spawn']}" if s["enemies_at_start"] else "-",
            str(s["starts"]),
            f"{s['health']} hp, {s['shells']} shells",
            ", ".join(s["drains"]) or "-",
            s["ends"],
        )
        purposes.append(f"{name}: {s['purpose']}")
    console = Console()
    console.print(table)
    for line in purposes:
        console.print(line, highlight=False)


@maps_app.command("show")
def show(
    name: Annotated[str, typer.Argument(help=f"One of: {', '.join(MAP_NAMES)}.")],
    out: Annotated[
        Path | None, typer.Option(help="PNG file (default results/maps/NAME.png).")
    ] = None,
) -> None:
    """Draw a top view of map NAME (walls, items, spawn spots, starts) as a PNG."""
    from qdcli import mapview  # matplotlib only when drawing

    src = maps.load(name)
    path = mapview.save_png(src, out or Path("results") / "maps" / f"{name}.png")
    typer.echo(f"wrote {path}")


@maps_app.command("check")
def check(
    target: Annotated[str, typer.Argument(help="A map name or a path to a .wad file.")],
) -> None:
    """Load a map in a child process and report whether the engine accepts it."""
    if target in MAP_NAMES:
        path = maps.MAP_SOURCES_DIR / f"{target}.wad"
    elif target.endswith(".wad") or Path(target).is_file():
        path = Path(target)
    else:
        raise QdError(f"unknown map '{target}' (known: {', '.join(MAP_NAMES)}, or a .wad path)")
    check_map(path, maps.LUMP)
    typer.echo(f"ok {path}")
