"""UDMF TEXTMAP (namespace "zdoom"): a level model, rooms-to-lines, and the text writer.

Coordinates are Doom map units (x east, y north). A room is a simple polygon of
floor; obstacles (pillars, walls) are polygons cut out of it. Rooms may touch
along edges: a shared edge segment becomes a two-sided (passable) line, every other
edge a one-sided blocking wall. The engine builds its own nodes, so vertices,
lines, sides, sectors and things are all a map needs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

Point = tuple[int, int]


@dataclass(frozen=True)
class Sector:
    """Floor/ceiling heights in map units, flats, light 0-255, special (0 = none)."""

    floor: int = 0
    ceiling: int = 128
    floor_flat: str = "FLOOR4_8"
    ceiling_flat: str = "CEIL3_5"
    light: int = 224
    special: int = 0


@dataclass(frozen=True)
class Side:
    sector: int
    middle: str = "-"
    top: str = "-"
    bottom: str = "-"


@dataclass(frozen=True)
class Line:
    v1: int
    v2: int
    front: int  # side index; the front side is on the right walking v1 -> v2
    back: int = -1  # side index, -1 = one-sided
    blocking: bool = True


@dataclass(frozen=True)
class Thing:
    """type: doomednum; angle: degrees counter-clockwise from east; tid: thing id (0 = none)."""

    type: int
    x: int
    y: int
    angle: int = 0
    tid: int = 0


@dataclass
class Level:
    vertices: list[Point] = field(default_factory=list)
    lines: list[Line] = field(default_factory=list)
    sides: list[Side] = field(default_factory=list)
    sectors: list[Sector] = field(default_factory=list)
    things: list[Thing] = field(default_factory=list)


@dataclass(frozen=True)
class Room:
    """outline: polygon vertices (any winding); holes: obstacle polygons inside it."""

    outline: tuple[Point, ...]
    holes: tuple[tuple[Point, ...], ...] = ()
    sector: Sector = Sector()
    wall: str = "STARTAN2"
    obstacle_wall: str = "GRAY1"


def signed_area(poly: tuple[Point, ...]) -> float:
    """Shoelace area, positive for counter-clockwise polygons (map units squared)."""
    n = len(poly)
    return 0.5 * sum(
        poly[i][0] * poly[(i + 1) % n][1] - poly[(i + 1) % n][0] * poly[i][1] for i in range(n)
    )


def _on_segment(p: Point, a: Point, b: Point) -> bool:
    """p lies strictly between a and b on segment ab."""
    cross = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
    if cross != 0 or p in (a, b):
        return False
    return min(a[0], b[0]) <= p[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= p[1] <= max(a[1], b[1])


def level_from_rooms(rooms: list[Room]) -> Level:
    """Lines, sides and one sector per room; rooms touching along an edge are joined.

    Outlines are walked clockwise and holes counter-clockwise so the room is always
    on the front (right) side. Each edge is split at every vertex of any polygon that
    lies on it, so a corridor's end that meets part of a room's wall becomes a
    two-sided opening of exactly that width.
    """
    level = Level()
    # (a, b, room index, texture): directed edges with the room on the right.
    edges: list[tuple[Point, Point, int, str]] = []
    for ri, room in enumerate(rooms):
        level.sectors.append(room.sector)
        outline = room.outline if signed_area(room.outline) < 0 else room.outline[::-1]
        polys = [(outline, room.wall)]
        for hole in room.holes:
            polys.append((hole if signed_area(hole) > 0 else hole[::-1], room.obstacle_wall))
        for poly, tex in polys:
            for i, a in enumerate(poly):
                edges.append((a, poly[(i + 1) % len(poly)], ri, tex))
    points = sorted({p for a, b, _, _ in edges for p in (a, b)})
    split: list[tuple[Point, Point, int, str]] = []
    for a, b, ri, tex in edges:
        inner = [p for p in points if _on_segment(p, a, b)]
        inner.sort(key=lambda p: (p[0] - a[0]) ** 2 + (p[1] - a[1]) ** 2)
        chain = [a, *inner, b]
        split.extend((chain[i], chain[i + 1], ri, tex) for i in range(len(chain) - 1))
    by_segment: dict[tuple[Point, Point], list[tuple[Point, Point, int, str]]] = {}
    for e in split:
        by_segment.setdefault((min(e[0], e[1]), max(e[0], e[1])), []).append(e)
    index: dict[Point, int] = {}

    def vertex(p: Point) -> int:
        if p not in index:
            index[p] = len(level.vertices)
            level.vertices.append(p)
        return index[p]

    for key in sorted(by_segment):
        group = by_segment[key]
        a, b, ri, tex = group[0]
        if len(group) == 1:
            level.sides.append(Side(ri, middle=tex))
            level.lines.append(Line(vertex(a), vertex(b), len(level.sides) - 1))
        elif len(group) == 2 and group[1][0] == b and group[1][1] == a:
            other = group[1][2]
            level.sides.append(Side(ri, top=tex, bottom=tex))
            level.sides.append(Side(other, top=rooms[other].wall, bottom=rooms[other].wall))
            n = len(level.sides)
            level.lines.append(Line(vertex(a), vertex(b), n - 2, n - 1, blocking=False))
        else:
            raise ValueError(f"polygons overlap along the edge {key[0]}-{key[1]}")
    return level


def _block(kind: str, fields: list[tuple[str, object]]) -> str:
    body = []
    for key, value in fields:
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, str):
            text = '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
        elif isinstance(value, float):
            text = f"{value:.3f}"
        else:
            text = str(value)
        body.append(f"{key} = {text};")
    return kind + "\n{\n" + "".join(f"  {ln}\n" for ln in body) + "}\n"


def textmap(level: Level) -> str:
    """The TEXTMAP lump text for `level` (deterministic: same level, same text)."""
    out = ['namespace = "zdoom";\n']
    for x, y in level.vertices:
        out.append(_block("vertex", [("x", float(x)), ("y", float(y))]))
    for ln in level.lines:
        fields: list[tuple[str, object]] = [("v1", ln.v1), ("v2", ln.v2), ("sidefront", ln.front)]
        if ln.back >= 0:
            fields += [("sideback", ln.back), ("twosided", True)]
        if ln.blocking:
            fields.append(("blocking", True))
        out.append(_block("linedef", fields))
    for s in level.sides:
        fields = [("sector", s.sector)]
        fields += [
            (k, v) for k, v in (("texturetop", s.top), ("texturebottom", s.bottom)) if v != "-"
        ]
        if s.middle != "-":
            fields.append(("texturemiddle", s.middle))
        out.append(_block("sidedef", fields))
    for sec in level.sectors:
        fields = [
            ("heightfloor", sec.floor),
            ("heightceiling", sec.ceiling),
            ("texturefloor", sec.floor_flat),
            ("textureceiling", sec.ceiling_flat),
            ("lightlevel", sec.light),
        ]
        if sec.special:
            fields.append(("special", sec.special))
        out.append(_block("sector", fields))
    flags = [(f"skill{i}", True) for i in range(1, 6)] + [
        ("single", True),
        ("coop", True),
        ("dm", True),
    ]
    for t in level.things:
        fields = [("x", float(t.x)), ("y", float(t.y)), ("angle", t.angle), ("type", t.type)]
        if t.tid:
            fields.append(("id", t.tid))
        out.append(_block("thing", fields + flags))
    return "".join(out)
