"""Build the project's maps: maps/<name>.toml source -> maps/<name>.wad PWAD.

A built WAD holds MAPINFO (our player class), DECORATE (the map's actors and
mechanics) and the level MAP01 (marker, UDMF TEXTMAP, ENDMAP). Building is
deterministic, so the committed WADs can be compared byte for byte with a rebuild.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from collections import Counter
from collections.abc import Callable
from pathlib import Path

from qdcli.atomic import publish, write_bytes
from qdcli.data import map_source_names, maps_dir
from qdcli.errors import QdError
from qdcli.world import decorate
from qdcli.world.decorate import DOOMEDNUM, START_TID
from qdcli.world.mapsource import ITEM_ACTORS, MONSTER_ACTORS, MapSource, load_source
from qdcli.world.udmf import Thing, level_from_rooms, textmap
from qdcli.world.wad import pack_wad

MAP_SOURCES_DIR = maps_dir()
"""The shipped maps (qdcli.data): <name>.toml sources and the built <name>.wad files.
`qd init DIR` copies them to DIR/maps/, which the functions below take as `src_dir`."""

LUMP = "MAP01"

# Stock doomednums (Doom II); our own actors' numbers are in decorate.DOOMEDNUM.
_STOCK = {"Medikit": 2012, "GreenArmor": 2018, "BlueArmor": 2019, "DoomImp": 3001}
PLAYER1_START = 1
TELEPORT_DEST = 14


def _doomednum(actor: str) -> int:
    return _STOCK.get(actor) or DOOMEDNUM[actor]


def source_path(name: str, src_dir: str | Path | None = None) -> Path:
    """<src_dir>/<name>.toml (default: the shipped maps) for a map whose source is there;
    QdError listing the names otherwise."""
    names = map_source_names(Path(src_dir or MAP_SOURCES_DIR))
    if name not in names:
        raise QdError(f"unknown map '{name}' (known: {', '.join(names)})")
    return Path(src_dir or MAP_SOURCES_DIR) / f"{name}.toml"


def load(name: str, src_dir: str | Path | None = None) -> MapSource:
    """The validated source of a known map (from `src_dir`, default the shipped maps)."""
    return load_source(source_path(name, src_dir))


def reach(src: MapSource) -> int:
    """A radius (map units) that covers the whole map from any point in it."""
    x0, y0, x1, y1 = src.bounds()
    return int(math.ceil(math.hypot(x1 - x0, y1 - y0))) + 64


def decorate_text(src: MapSource) -> str:
    """The DECORATE lump: only the actors this map uses, in a fixed order."""
    r = reach(src)
    parts = [decorate.shot_counter(), decorate.player_class(src.health, src.shells)]
    parts.append(decorate.item_classes())
    if any(t.kind == "passive_imp" for t in src.things) or (
        src.spawner and src.spawner.monster == "PassiveImp"
    ):
        parts.append(decorate.passive_imp())
    if src.ends == "all_items":
        classes = sorted({ITEM_ACTORS[t.kind] for t in src.things if t.kind in ITEM_ACTORS})
        parts.append(decorate.ender("QdItemEnder", tuple(classes), r))
    elif src.ends == "all_monsters":
        classes = sorted({MONSTER_ACTORS[t.kind] for t in src.things if t.kind in MONSTER_ACTORS})
        parts.append(decorate.ender("QdMonsterEnder", tuple(classes), r))
    parts += [decorate.drain(d, r) for d in src.drains]
    if src.spawner:
        parts.append(decorate.spawner(src.spawner, r))
    if len(src.starts) > 1:
        parts.append(decorate.random_start(src.starts, r))
    return "\n".join(parts)


def level_things(src: MapSource) -> list[Thing]:
    """Map things: player start, start TeleportDests, items, monsters, mechanics."""
    sx, sy, sa = src.starts[0]
    things = [Thing(PLAYER1_START, sx, sy, sa)]
    if len(src.starts) > 1:
        things += [
            Thing(TELEPORT_DEST, x, y, a, START_TID + i) for i, (x, y, a) in enumerate(src.starts)
        ]
    for t in src.things:
        actor = ITEM_ACTORS.get(t.kind) or MONSTER_ACTORS[t.kind]
        things.append(Thing(_doomednum(actor), t.x, t.y, t.angle))
    # Mechanics actors stand at the first start (always inside a room); they reach
    # the whole map, so where they stand does not matter.
    if src.ends == "all_items":
        things.append(Thing(DOOMEDNUM["QdItemEnder"], sx, sy))
    elif src.ends == "all_monsters":
        things.append(Thing(DOOMEDNUM["QdMonsterEnder"], sx, sy))
    for d in src.drains:
        things.append(Thing(DOOMEDNUM["QdDrain" + d.what.capitalize()], sx, sy))
    if src.spawner:
        x, y, _ = src.spawner.spots[0]
        things.append(Thing(DOOMEDNUM["QdSpawner"], x, y))
    if len(src.starts) > 1:
        things.append(Thing(DOOMEDNUM["QdRandomStart"], sx, sy))
    return things


def build_source(src: MapSource) -> bytes:
    """The PWAD bytes for a loaded source."""
    try:
        level = level_from_rooms(list(src.rooms))
    except ValueError as err:
        raise QdError(f"{src.path}: {err}") from None
    level.things = level_things(src)
    return pack_wad(
        [
            ("MAPINFO", decorate.mapinfo().encode()),
            ("DECORATE", decorate_text(src).encode()),
            (LUMP, b""),
            ("TEXTMAP", textmap(level).encode()),
            ("ENDMAP", b""),
        ]
    )


def build_map(name: str, src_dir: str | Path | None = None) -> bytes:
    """The PWAD bytes of map `name` built from <src_dir>/<name>.toml."""
    return build_source(load(name, src_dir))


def build_all(
    out_dir: str | Path | None = None,
    names=None,
    src_dir: str | Path | None = None,
    *,
    check: Callable[[Path, str], None] | None = None,
) -> list[Path]:
    """Build every map of `src_dir` (default: the shipped maps) into out_dir/<name>.wad
    (default: beside its source); returns the paths written.

    Nothing is replaced until every map is built and checked: the WADs are written to a
    temporary folder beside the targets, `check(wad, lump)` (e.g. engine.check_map) runs
    on each there, and only then are they renamed into place, so a bad source or a map
    the engine refuses leaves every existing WAD as it was."""
    names = list(names or map_source_names(Path(src_dir or MAP_SOURCES_DIR)))
    built = {name: build_map(name, src_dir) for name in names}  # every source checked first
    out = Path(out_dir or src_dir or MAP_SOURCES_DIR)
    out.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".qd-maps-", dir=out))
    try:
        for name, data in built.items():
            wad = staging / f"{name}.wad"
            write_bytes(wad, data)
            if check is not None:
                try:
                    check(wad, LUMP)
                except QdError as err:  # named as the WAD it would have replaced
                    text = str(err).replace(str(wad), str(out / f"{name}.wad"))
                    raise QdError(f"{text}; no WAD was replaced") from None
        paths = []
        for name in built:
            publish(staging / f"{name}.wad", out / f"{name}.wad")
            paths.append(out / f"{name}.wad")
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return paths


def map_summary(name: str, src_dir: str | Path | None = None) -> dict:
    """What `qd maps list` shows: purpose, size, items, enemies, starts, rules."""
    src = load(name, src_dir)
    x0, y0, x1, y1 = src.bounds()
    items = Counter(t.kind for t in src.things if t.kind in ITEM_ACTORS)
    placed = Counter(t.kind for t in src.things if t.kind in MONSTER_ACTORS)
    s = src.spawner
    if s is None:
        spawn = "placed" if placed else "none"
    elif s.kind == "batch":
        spawn = f"{s.count} at a time, the next {s.count} when all are dead"
    else:
        spawn = f"{s.count} at start, then 1 every {s.every} tics"
    return {
        "name": name,
        "purpose": src.purpose,
        "size": (x1 - x0, y1 - y0),
        "rooms": len(src.rooms),
        "items": dict(sorted(items.items())),
        "n_items": sum(items.values()),
        "monsters": dict(sorted(placed.items())),
        "enemies_at_start": sum(placed.values()) + (s.count if s else 0),
        "spawn": spawn,
        "starts": len(src.starts),
        "health": src.health,
        "shells": src.shells,
        "drains": [f"{d.amount} {d.what} / {d.every} tics" for d in src.drains],
        "ends": src.ends,
    }
