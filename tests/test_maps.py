"""Map sources, builds, summaries, the map CLI and check_map (no engine in this process)."""

from __future__ import annotations

import textwrap

import pytest
from thesis_names import MAP_NAMES
from typer.testing import CliRunner

from qdcli.cli.app import app
from qdcli.config import load_config
from qdcli.data import map_source_names
from qdcli.errors import QdError
from qdcli.world.engine import check_map
from qdcli.world.map_build import MAP_SOURCES_DIR, build_all, build_map, load, map_summary
from qdcli.world.mapsource import load_source
from qdcli.world.udmf import level_from_rooms, signed_area
from qdcli.world.wad import pack_wad, read_wad

SHIPPED = map_source_names()  # every shipped source: the thesis's maps and the ones beyond it


@pytest.mark.parametrize("name", SHIPPED)
def test_committed_wad_equals_a_fresh_build(name):
    committed = (MAP_SOURCES_DIR / f"{name}.wad").read_bytes()
    assert build_map(name) == committed, f"maps/{name}.wad is stale: run `qd maps build`"


def test_build_all_writes_identical_bytes_twice(tmp_path):
    first = {p.name: p.read_bytes() for p in build_all(tmp_path / "a")}
    second = {p.name: p.read_bytes() for p in build_all(tmp_path / "b")}
    assert first == second and len(first) == len(SHIPPED)
    assert not list((tmp_path / "a").glob(".*tmp"))  # no temp files left behind


def test_wad_holds_decorate_mapinfo_and_one_udmf_level():
    names = [n for n, _ in read_wad(build_map("validation"))]
    assert names == ["MAPINFO", "DECORATE", "MAP01", "TEXTMAP", "ENDMAP"]
    lumps = dict(read_wad(build_map("validation")))
    assert lumps["TEXTMAP"].startswith(b'namespace = "zdoom";')
    assert b'PlayerClasses = "QdPlayer"' in lumps["MAPINFO"]


EXPECTED = {
    "health_gathering": {"medikit": 20},
    "ammo_gathering": {"shell": 12, "shellbox": 8},
    "armor_gathering": {"blue_armor": 10, "green_armor": 10},
    "deathmatch_practice": {
        "blue_armor": 1,
        "green_armor": 2,
        "medikit": 4,
        "shell": 4,
        "shellbox": 2,
    },
}


@pytest.mark.parametrize("name", MAP_NAMES)
def test_summary_counts(name):
    s = map_summary(name)
    if name in EXPECTED:
        assert s["items"] == EXPECTED[name]
    if name.endswith("_gathering"):
        assert s["n_items"] == 20 and s["ends"] == "all_items" and s["enemies_at_start"] == 0
        assert len(s["drains"]) == 1
    if name == "shooting_practice":
        assert s["monsters"] == {"passive_imp": 8} and s["ends"] == "all_monsters"
        assert 8 <= s["shells"] <= 24  # limited, but enough for 8 kills
    if name in ("deathmatch_practice", "validation"):
        assert s["enemies_at_start"] == 6 and s["health"] == 100 and s["shells"] == 20
        assert set(s["items"]) == {"medikit", "shell", "shellbox", "green_armor", "blue_armor"}
    if name == "navigation_practice":
        assert s["rooms"] == 2 and s["starts"] >= 4 and s["n_items"] == 0


def test_dodge_practice_is_a_hall_below_an_unreachable_ledge_of_imps():
    """No items, no shells, imps only on the ledge; each step from the hall up to the
    ledge is higher than the 24 units a player (or an imp, down) can step."""
    src = load("dodge_practice")
    s = map_summary("dodge_practice")
    assert s["n_items"] == 0 and s["shells"] == 0 and s["health"] == 100
    assert s["monsters"] == {"imp": 4} and s["spawn"] == "placed" and s["ends"] == "none"
    hall, kerb, ledge = (src.room_names.index(n) for n in ("hall", "kerb", "ledge"))
    floors = [src.rooms[i].sector.floor for i in (hall, kerb, ledge)]
    assert floors[1] - floors[0] > 24 and floors[2] - floors[1] > 24
    assert {src.room_of(t.x, t.y) for t in src.things} == {ledge}
    assert all(src.room_of(x, y) == hall for x, y, _ in src.starts)
    groups, level = _components("dodge_practice")
    assert len(groups) == 1  # one space: the imps see (and shoot) the player across the steps


def test_dodge_practice_config_ends_on_death_or_timeout_not_no_ammo():
    """The player starts without shells: the runner's no_ammo rule would end every
    episode at once, so the map's config must not name it."""
    cfg = load_config("projectile")
    m = cfg.maps["dodge_practice"]
    assert load("dodge_practice").shells == 0 and m.ends_on == ("death", "timeout")
    assert m.score.survival == 1.0 and m.timeout == 2100
    assert cfg.pretrain_maps["projectile"] == "dodge_practice"
    assert cfg.modules["projectile"].grid.kinds == ("imp_fireball",)


def _floor_area(name):
    return sum(
        abs(signed_area(r.outline)) - sum(abs(signed_area(h)) for h in r.holes)
        for r in load(name).rooms
    )


def _components(name):
    """Groups of rooms joined by two-sided lines (union-find over sectors)."""
    src = load(name)
    level = level_from_rooms(list(src.rooms))
    parent = list(range(len(src.rooms)))

    def find(i):
        while parent[i] != i:
            i = parent[i]
        return i

    for line in level.lines:
        if line.back >= 0:
            a, b = level.sides[line.front].sector, level.sides[line.back].sector
            parent[find(a)] = find(b)
    return {find(i) for i in range(len(src.rooms))}, level


def test_navigation_rooms_are_unconnected_and_starts_use_both():
    groups, level = _components("navigation_practice")
    assert len(groups) == 2
    assert not [ln for ln in level.lines if ln.back >= 0]
    src = load("navigation_practice")
    rooms = {src.room_of(x, y) for x, y, _ in src.starts}
    assert rooms == {0, 1}
    assert all(len(r.holes) >= 3 for r in src.rooms)  # walls and pillars in each
    assert len({len(r.outline) for r in src.rooms}) == 2  # different shapes


@pytest.mark.parametrize("name", ["deathmatch_practice", "validation"])
def test_full_task_maps_are_one_connected_space(name):
    groups, level = _components(name)
    assert len(groups) == 1
    assert any(ln.back >= 0 for ln in level.lines)


def test_validation_is_larger_and_more_complex_than_training():
    dm, val = load("deathmatch_practice"), load("validation")
    assert _floor_area("validation") > 1.3 * _floor_area("deathmatch_practice")
    assert len(val.rooms) > len(dm.rooms)
    assert sum(len(r.holes) for r in val.rooms) > sum(len(r.holes) for r in dm.rooms)
    assert sorted((t.kind, t.x, t.y) for t in dm.things) != sorted(
        (t.kind, t.x, t.y) for t in val.things
    )


GOOD = """
purpose = "test"
ends = "all_items"
[player]
starts = [[0, 0, 90]]
[[rooms]]
rect = [-500, -500, 500, 500]
obstacles = [{ rect = [100, 100, 200, 200] }]
[[items]]
kind = "medikit"
at = [[-300, -300]]
"""


def _write(tmp_path, text):
    path = tmp_path / "bad_map.toml"
    path.write_text(textwrap.dedent(text))
    return path


def test_good_source_loads(tmp_path):
    src = load_source(_write(tmp_path, GOOD))
    assert len(src.things) == 1 and src.room_of(150, 150) is None and src.room_of(0, 0) == 0


@pytest.mark.parametrize(
    "old, new, message",
    [
        ('kind = "medikit"', 'kind = "megasphere"', "unknown kind 'megasphere'"),
        ("at = [[-300, -300]]", "at = [[900, 0]]", "(900, 0) is outside every room"),
        ("at = [[-300, -300]]", "at = [[150, 150]]", "(150, 150) is outside every room"),
        ("rect = [-500, -500, 500, 500]", "polygon = [[0, 0], [500, 0]]", "polygon is not closed"),
        (
            "rect = [-500, -500, 500, 500]",
            "polygon = [[-500, -500], [500, 400], [500, -500], [-500, 500]]",
            "crosses itself",
        ),
        ('purpose = "test"', 'purpose = "test"\ncolour = 3', "unknown key 'colour'"),
        ("starts = [[0, 0, 90]]", "starts = []", "at least one start"),
        ('ends = "all_items"', 'ends = "never"', "unknown ends 'never'"),
        ("rect = [100, 100, 200, 200]", "rect = [400, 400, 600, 600]", "not inside the room"),
        ('purpose = "test"', 'purpose = "test', "not valid TOML"),
    ],
)
def test_source_mistakes_raise_one_line_naming_the_file(tmp_path, old, new, message):
    assert old in GOOD
    path = _write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(QdError) as err:
        load_source(path)
    text = str(err.value)
    assert str(path) in text and message in text and "\n" not in text


def test_rooms_overlapping_along_an_edge_are_refused(tmp_path):
    text = GOOD + "[[rooms]]\nrect = [-500, -500, 500, 500]\n"
    from qdcli.world.map_build import build_source

    with pytest.raises(QdError, match="overlap"):
        build_source(load_source(_write(tmp_path, text)))


@pytest.mark.parametrize(
    "annex, overlaps",
    [
        ("[400, 400, 900, 900]", True),  # corners cross
        ("[-200, -200, 0, 0]", True),  # inside the first room
        ("[-600, -600, 600, 600]", True),  # holds the first room
        ("[-500, -500, 500, 500]", True),  # the same floor
        ("[500, -100, 900, 100]", False),  # a corridor touching an edge: an opening
        ("[500, 500, 900, 900]", False),  # touching at a corner only
    ],
)
def test_overlapping_rooms_are_refused_naming_the_file_and_both_rooms(tmp_path, annex, overlaps):
    text = GOOD + f'[[rooms]]\nname = "annex"\nrect = {annex}\n'
    path = _write(tmp_path, text)
    if not overlaps:
        assert len(load_source(path).rooms) == 2
        return
    with pytest.raises(QdError) as err:
        load_source(path)
    assert str(err.value) == f"{path}: rooms 'room0' and 'annex' overlap"


def test_overlap_is_found_between_polygons_too(tmp_path):
    triangle = "polygon = [[0, 600], [700, -100], [700, 600]]"  # cuts the room's corner
    path = _write(tmp_path, GOOD + f'[[rooms]]\nname = "wedge"\n{triangle}\n')
    with pytest.raises(QdError, match="rooms 'room0' and 'wedge' overlap"):
        load_source(path)


def _broken_wad(tmp_path, extra: str):
    lumps = read_wad(build_map("health_gathering"))
    lumps = [(n, d + extra.encode() if n == "DECORATE" else d) for n, d in lumps]
    path = tmp_path / "broken.wad"
    path.write_bytes(pack_wad(lumps))
    return path


@pytest.mark.engine
def test_check_map_reports_the_engines_reason_for_a_bad_parent(tmp_path):
    path = _broken_wad(tmp_path, "\nactor Broken : NoSuchParent\n{\n}\n")
    with pytest.raises(QdError) as err:
        check_map(path)
    text = str(err.value)
    assert text.startswith(f"{path}: engine refused the map: ")
    assert "Parent type 'NoSuchParent' not found" in text and "\n" not in text


@pytest.mark.engine
def test_check_map_survives_a_segfaulting_decorate(tmp_path):
    # An unknown action function segfaults init() before the engine logs a reason.
    bad = "\nactor Broken\n{\n  States\n  {\n  Spawn:\n    TNT1 A 1 A_NoSuch\n    Loop\n  }\n}\n"
    with pytest.raises(QdError, match=r"engine refused the map: crashed \(signal 11\)"):
        check_map(_broken_wad(tmp_path, bad))


@pytest.mark.engine
def test_check_map_accepts_a_good_map_and_missing_file_is_an_error(tmp_path):
    check_map(MAP_SOURCES_DIR / "health_gathering.wad")
    with pytest.raises(QdError, match="not found"):
        check_map(tmp_path / "nope.wad")


runner = CliRunner()


def test_cli_list_shows_every_map():
    result = runner.invoke(app, ["maps", "list"], env={"COLUMNS": "200"})  # no wrapping
    assert result.exit_code == 0, result.output
    for name in MAP_NAMES:
        assert name in result.output
    assert "2000 x 2000 map units" in result.output
    assert "20: 20 medikit" in result.output  # item counts
    assert "6 at start, 6 at a time, the next 6 when all are dead" in result.output  # spawn rules
    assert "death, timeout; timeout 10500 tics" in result.output  # end rules (config)


def test_cli_show_writes_a_png(tmp_path):
    out = tmp_path / "v.png"
    result = runner.invoke(app, ["maps", "show", "validation", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000


def test_cli_unknown_map_is_one_error_line_listing_names():
    result = runner.invoke(app, ["maps", "show", "e1m1"])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qd: error: unknown map 'e1m1'")
    assert "navigation_practice" in lines[0]


@pytest.mark.engine
def test_cli_check_broken_wad_exits_2(tmp_path):
    path = _broken_wad(tmp_path, "\nactor Broken : NoSuchParent\n{\n}\n")
    result = runner.invoke(app, ["maps", "check", str(path)])
    assert result.exit_code == 2 and "Parent type 'NoSuchParent'" in result.output


@pytest.mark.engine
def test_cli_build_into_a_folder_matches_committed(tmp_path):
    result = runner.invoke(app, ["maps", "build", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    for name in SHIPPED:
        assert (tmp_path / f"{name}.wad").read_bytes() == (
            MAP_SOURCES_DIR / f"{name}.wad"
        ).read_bytes()
