"""Declarative map sources (maps/<name>.toml): load, validate, and model.

A source holds geometry (rooms as rectangles or polygons, with obstacles cut out;
rooms may touch along edges, where they open into each other, but never overlap),
things (items and monsters by kind at fixed spots), player start spots, the monster
spawner's spots, and the in-map rules (player start health and shells, drains, the
spawner, what ends the map). Distances are map units, angles degrees
counter-clockwise from east. Every mistake raises QdError naming the file.

Limits: every coordinate is within ±COORD_LIMIT (16384) map units. The engine keeps
positions as 16.16 fixed-point numbers (±32767 units), and differences of two positions
(line lengths, distances, the blockmap's extent) must fit too, so a map spans at most
32768 units along each axis; a larger one loads but makes the engine spin or misbehave
(a room of [-40000, -40000, 40000, 40000] did). A polygon has at most MAX_POINTS
points and a source at most MAX_ROOMS rooms: the checks that walls do not cross are
quadratic in them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from qdcli.bounded import loads_toml, read_text_bounded
from qdcli.errors import QdError
from qdcli.world.decorate import DRAINS, Drain, Spawner
from qdcli.world.udmf import Point, Room, Sector, signed_area

# Source kind name -> engine actor class (names as in observation.KIND_BY_ACTOR).
ITEM_ACTORS = {
    "medikit": "Medikit",
    "shell": "QdShell",
    "shellbox": "QdShellBox",
    "green_armor": "GreenArmor",
    "blue_armor": "BlueArmor",
}
MONSTER_ACTORS = {"imp": "DoomImp", "passive_imp": "PassiveImp"}
ENDS = ("all_items", "all_monsters", "none")
COORD_LIMIT = 16384
MAX_POINTS = 256
MAX_ROOMS = 256


@dataclass(frozen=True)
class Thing:
    kind: str  # a key of ITEM_ACTORS or MONSTER_ACTORS
    x: int
    y: int
    angle: int = 0


@dataclass(frozen=True)
class MapSource:
    name: str
    path: Path
    purpose: str
    rooms: tuple[Room, ...]
    room_names: tuple[str, ...]
    things: tuple[Thing, ...]
    starts: tuple[tuple[int, int, int], ...]  # (x, y, angle); one is picked per episode
    health: int  # player start health
    shells: int  # player start shells
    drains: tuple[Drain, ...]
    spawner: Spawner | None
    ends: str  # one of ENDS: the map exits by itself when ...
    notes: tuple[str, ...]  # one-line reasons for the rules

    def bounds(self) -> tuple[int, int, int, int]:
        """(xmin, ymin, xmax, ymax) of all rooms, map units."""
        pts = [p for r in self.rooms for p in r.outline]
        return (
            min(p[0] for p in pts),
            min(p[1] for p in pts),
            max(p[0] for p in pts),
            max(p[1] for p in pts),
        )

    def room_of(self, x: float, y: float) -> int | None:
        """Index of the room whose floor (outside its obstacles) holds (x, y), else None."""
        for i, room in enumerate(self.rooms):
            if _inside(room.outline, x, y) and not any(_inside(h, x, y) for h in room.holes):
                return i
        return None


def _inside(poly: tuple[Point, ...], x: float, y: float) -> bool:
    """Even-odd point-in-polygon test."""
    inside = False
    n = len(poly)
    for i in range(n):
        (x1, y1), (x2, y2) = poly[i], poly[(i + 1) % n]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def _segments_cross(a: Point, b: Point, c: Point, d: Point) -> bool:
    """Proper crossing of segments ab and cd (touching at ends does not count)."""

    def orient(p, q, r):
        v = (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
        return (v > 0) - (v < 0)

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    return o1 * o2 < 0 and o3 * o4 < 0


def _edge_cuts(a: Point, b: Point, poly: tuple[Point, ...]) -> list[float]:
    """Sorted parameters t in [0, 1] where segment ab meets an edge of `poly`."""
    rx, ry = b[0] - a[0], b[1] - a[1]
    ts = {0.0, 1.0}
    n = len(poly)
    for i in range(n):
        c, d = poly[i], poly[(i + 1) % n]
        sx, sy = d[0] - c[0], d[1] - c[1]
        qx, qy = c[0] - a[0], c[1] - a[1]
        denom = rx * sy - ry * sx
        if denom:
            t, u = (qx * sy - qy * sx) / denom, (qx * ry - qy * rx) / denom
            if 0 <= t <= 1 and 0 <= u <= 1:
                ts.add(t)
        elif qx * ry - qy * rx == 0:  # collinear: cut where the other edge's ends lie
            for px, py in (c, d):
                t = ((px - a[0]) * rx + (py - a[1]) * ry) / (rx * rx + ry * ry)
                if 0 <= t <= 1:
                    ts.add(t)
    return sorted(ts)


def _enters(p: tuple[Point, ...], q: tuple[Point, ...]) -> bool:
    """Does floor just inside p's boundary lie inside q? Tested at the middle of every
    piece of p's edges between their meetings with q, a hair towards p's inside."""
    side = 1 if signed_area(p) > 0 else -1  # counter-clockwise: the inside is on the left
    n = len(p)
    for i in range(n):
        a, b = p[i], p[(i + 1) % n]
        rx, ry = b[0] - a[0], b[1] - a[1]
        norm = (rx * rx + ry * ry) ** 0.5
        nx, ny = -ry / norm * side * 1e-6, rx / norm * side * 1e-6
        ts = _edge_cuts(a, b, q)
        for t0, t1 in zip(ts, ts[1:], strict=False):
            t = (t0 + t1) / 2
            if t1 - t0 > 1e-9 and _inside(q, a[0] + rx * t + nx, a[1] + ry * t + ny):
                return True
    return False


def _overlap(p: tuple[Point, ...], q: tuple[Point, ...]) -> bool:
    """The floors of two simple polygons share area (touching edges or corners do not).

    Either boundary then passes through the other's inside, or one polygon holds the
    other (or both are the same): in every case floor just inside one boundary lies
    inside the other polygon.
    """
    return _enters(p, q) or _enters(q, p)


class _Reader:
    """Typed access to one TOML table, with errors naming the file and the key."""

    def __init__(self, path: Path, table: dict, where: str = ""):
        self.path, self.table, self.where = path, table, where

    def fail(self, msg: str):
        raise QdError(f"{self.path}: {self.where}{msg}")

    def get(self, key: str, typ, default=None):
        if key not in self.table:
            if default is None:
                self.fail(f"missing key '{key}'")
            return default
        value = self.table[key]
        if typ is int and isinstance(value, bool) or not isinstance(value, typ):
            self.fail(f"'{key}' must be {getattr(typ, '__name__', typ)}, got {value!r}")
        return value

    def sub(self, key: str, table: dict) -> _Reader:
        if not isinstance(table, dict):
            self.fail(f"'{key}' must be a table")
        return _Reader(self.path, table, f"{self.where}{key}: ")

    def point(self, value, key: str, n: int = 2) -> tuple[int, ...]:
        ok = isinstance(value, list) and len(value) in (2, n)
        if not ok or not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            self.fail(f"'{key}' entries must be [x, y] integers (map units), got {value!r}")
        coords = value if key == "rect" else value[:2]  # a third value is an angle
        if any(abs(v) > COORD_LIMIT for v in coords):
            self.fail(
                f"'{key}' {value!r}: coordinates must be within ±{COORD_LIMIT} map units "
                "(the engine's fixed-point limit for a map's extent)"
            )
        return tuple(value) + (0,) * (n - len(value))

    def polygon(self, t: _Reader) -> tuple[Point, ...]:
        if "rect" in t.table:
            x0, y0, x1, y1 = self.point(t.table["rect"], "rect", 4)
            if x0 >= x1 or y0 >= y1:
                t.fail(f"rect {[x0, y0, x1, y1]} must be [xmin, ymin, xmax, ymax]")
            return ((x0, y0), (x1, y0), (x1, y1), (x0, y1))
        pts = t.get("polygon", list)
        if len(pts) > MAX_POINTS:
            t.fail(f"polygon has {len(pts)} points, at most {MAX_POINTS}")
        poly = tuple(self.point(p, "polygon") for p in pts)
        if len(poly) > 1 and poly[0] == poly[-1]:
            poly = poly[:-1]  # an explicitly closed ring
        if len(poly) < 3 or len(set(poly)) != len(poly) or signed_area(poly) == 0:
            t.fail("polygon is not closed: needs 3 or more distinct points enclosing an area")
        n = len(poly)
        for i in range(n):
            for j in range(i + 1, n):
                a, b = poly[i], poly[(i + 1) % n]
                c, d = poly[j], poly[(j + 1) % n]
                if _segments_cross(a, b, c, d):
                    t.fail(f"polygon crosses itself at edges {i} and {j}")
        return poly


def load_source(path: str | Path) -> MapSource:
    """Parse and validate one map source file."""
    path = Path(path)
    try:
        text = read_text_bounded(path)
    except FileNotFoundError:
        raise QdError(f"{path}: map source not found") from None
    except OSError as err:
        raise QdError(f"{path}: cannot read the map source ({err.strerror})") from None
    except ValueError as err:  # random bytes, a device, a huge file
        raise QdError(f"{path}: {err}, not a map source") from None
    try:
        raw = loads_toml(text)
    except ValueError as err:  # tomllib.TOMLDecodeError too
        raise QdError(f"{path}: not valid TOML: {err}") from None
    top = _Reader(path, raw)
    known = {"purpose", "notes", "player", "rooms", "items", "monsters", "spawner", "drains"}
    known |= {"ends"}
    for key in raw:
        if key not in known:
            top.fail(f"unknown key '{key}' (known: {', '.join(sorted(known))})")

    rooms, names = [], []
    if len(top.get("rooms", list)) > MAX_ROOMS:
        top.fail(f"more than {MAX_ROOMS} rooms")
    for i, r in enumerate(top.get("rooms", list)):
        t = top.sub(f"rooms[{i}]", r)
        outline = top.polygon(t)
        holes = tuple(
            top.polygon(t.sub(f"obstacles[{j}]", o)) for j, o in enumerate(r.get("obstacles", []))
        )
        for j, h in enumerate(holes):
            if not all(_inside(outline, *p) for p in h):
                t.fail(f"obstacles[{j}] is not inside the room")
        sector = Sector(
            floor=t.get("floor", int, 0),
            ceiling=t.get("ceiling", int, 128),
            floor_flat=t.get("floor_flat", str, "FLOOR4_8"),
            ceiling_flat=t.get("ceiling_flat", str, "CEIL3_5"),
            light=t.get("light", int, 224),
        )
        wall = t.get("wall", str, "STARTAN2")
        rooms.append(Room(outline, holes, sector, wall, t.get("obstacle_wall", str, "GRAY1")))
        names.append(t.get("name", str, f"room{i}"))
    # Rooms may touch along edges but not share floor: each room becomes its own
    # sector, and overlapping rooms would build crossing walls.
    for i, room in enumerate(rooms):
        for j in range(i):
            if _overlap(rooms[j].outline, room.outline):
                top.fail(f"rooms '{names[j]}' and '{names[i]}' overlap")

    def place(kinds: dict, key: str) -> list[Thing]:
        out = []
        for i, g in enumerate(raw.get(key, [])):
            t = top.sub(f"{key}[{i}]", g)
            kind = t.get("kind", str)
            if kind not in kinds:
                t.fail(f"unknown kind '{kind}' (known: {', '.join(kinds)})")
            for p in t.get("at", list):
                x, y, a = t.point(p, "at", 3)
                out.append(Thing(kind, x, y, a))
        return out

    things = place(ITEM_ACTORS, "items") + place(MONSTER_ACTORS, "monsters")

    player = top.sub("player", top.get("player", dict))
    starts = tuple(player.point(p, "starts", 3) for p in player.get("starts", list))
    if not starts:
        player.fail("needs at least one start spot in 'starts'")
    health = player.get("health", int, 100)
    shells = player.get("shells", int, 0)
    if not 1 <= health <= 100:
        player.fail(f"health must be 1-100, got {health}")
    if not 0 <= shells <= 50:
        player.fail(f"shells must be 0-50 (the cap), got {shells}")

    drains = []
    for i, d in enumerate(raw.get("drains", [])):
        t = top.sub(f"drains[{i}]", d)
        what = t.get("what", str)
        if what not in DRAINS:
            t.fail(f"unknown drain '{what}' (known: {', '.join(DRAINS)})")
        drain = Drain(what, t.get("amount", int), t.get("every", int))
        if drain.amount < 1 or drain.every < 1:
            t.fail("amount and every must be positive integers")
        drains.append(drain)
    if len({d.what for d in drains}) != len(drains):
        top.fail("at most one drain per quantity")

    spawner = None
    if "spawner" in raw:
        t = top.sub("spawner", top.get("spawner", dict))
        kind = t.get("kind", str)
        if kind not in ("batch", "timed"):
            t.fail(f"unknown spawner kind '{kind}' (known: batch, timed)")
        monster = t.get("monster", str)
        if monster not in MONSTER_ACTORS:
            t.fail(f"unknown monster '{monster}' (known: {', '.join(MONSTER_ACTORS)})")
        spots = tuple(t.point(p, "spots", 3) for p in t.get("spots", list))
        count = t.get("count", int)
        every = t.get("every", int, 150) if kind == "timed" else 35
        if count < 1 or not spots or (kind == "batch" and len(spots) < count):
            t.fail("needs count >= 1 and at least count spots")
        spawner = Spawner(kind, MONSTER_ACTORS[monster], count, every, spots)

    ends = top.get("ends", str, "none")
    if ends not in ENDS:
        top.fail(f"unknown ends '{ends}' (known: {', '.join(ENDS)})")

    src = MapSource(
        name=path.stem,
        path=path,
        purpose=top.get("purpose", str),
        rooms=tuple(rooms),
        room_names=tuple(names),
        things=tuple(things),
        starts=starts,
        health=health,
        shells=shells,
        drains=tuple(drains),
        spawner=spawner,
        ends=ends,
        notes=tuple(top.get("notes", list, [])),
    )
    spots = [(f"{t.kind} at", t.x, t.y) for t in src.things]
    spots += [("start", x, y) for x, y, _ in src.starts]
    spots += [("spawn spot", x, y) for x, y, _ in (spawner.spots if spawner else ())]
    for what, x, y in spots:
        if src.room_of(x, y) is None:
            top.fail(f"{what} ({x}, {y}) is outside every room (or inside an obstacle)")
    if ends == "all_items" and not any(t.kind in ITEM_ACTORS for t in src.things):
        top.fail("ends = 'all_items' but the map has no items")
    if ends == "all_monsters" and not any(t.kind in MONSTER_ACTORS for t in src.things):
        top.fail("ends = 'all_monsters' but the map places no monsters")
    return src
