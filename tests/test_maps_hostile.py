"""Hostile map sources (issue 22): random bytes, coordinates beyond the engine's limits,
and builds that must leave the existing WADs alone until every map is built and checked."""

from __future__ import annotations

import random
import shutil
from pathlib import Path

import pytest

from qdcli.errors import QdError
from qdcli.world.map_build import MAP_SOURCES_DIR, build_all
from qdcli.world.mapsource import COORD_LIMIT, load_source


def _sources(tmp_path: Path) -> Path:
    src = tmp_path / "maps"
    src.mkdir()
    for p in MAP_SOURCES_DIR.glob("*.toml"):
        shutil.copy(p, src / p.name)
    return src


def test_random_bytes_as_a_source_are_one_line(tmp_path):
    path = tmp_path / "noise.toml"
    path.write_bytes(random.Random(0).randbytes(4096))
    with pytest.raises(QdError, match="noise.toml: not UTF-8 text, not a map source"):
        load_source(path)


@pytest.mark.parametrize("rect", [[-40000, -40000, 40000, 40000], [0, 0, COORD_LIMIT + 1, 10]])
def test_coordinates_beyond_the_limit_are_refused(tmp_path, rect):
    path = tmp_path / "big.toml"
    path.write_text(f'purpose = "x"\n[[rooms]]\nrect = {rect}\n')
    with pytest.raises(QdError, match=rf"coordinates must be within ±{COORD_LIMIT} map units"):
        load_source(path)


def test_a_polygon_of_too_many_points_is_refused(tmp_path):
    path = tmp_path / "many.toml"
    pts = [[i, (i * i) % 97] for i in range(300)]
    path.write_text(f'purpose = "x"\n[[rooms]]\npolygon = {pts}\n')
    with pytest.raises(QdError, match="polygon has 300 points, at most 256"):
        load_source(path)


def test_a_bad_source_replaces_no_wad(tmp_path):
    src = _sources(tmp_path)
    good = build_all(src_dir=src)
    before = {p: p.read_bytes() for p in good}
    last = sorted(src.glob("*.toml"))[-1]  # the last built: every other one built already
    lines = last.read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("rect = "))
    lines[at] = "rect = [-40000, -40000, 40000, 40000]"
    last.write_text("\n".join(lines) + "\n")
    with pytest.raises(QdError):
        build_all(src_dir=src)
    assert {p: p.read_bytes() for p in good} == before
    assert not list(src.glob(".qd-maps-*"))


def test_a_refused_check_replaces_no_wad_and_names_the_target(tmp_path):
    src = _sources(tmp_path)
    good = build_all(src_dir=src)
    (src / good[0].name).write_bytes(b"old")
    checked = []

    def check(wad: Path, lump: str) -> None:
        checked.append(wad.name)
        if len(checked) == 3:  # the third map: the engine refuses it
            raise QdError(f"{wad}: engine refused the map: Script error")

    with pytest.raises(QdError) as err:
        build_all(src_dir=src, check=check)
    assert str(err.value) == (
        f"{src / checked[2]}: engine refused the map: Script error; no WAD was replaced"
    )
    assert (src / good[0].name).read_bytes() == b"old"
    assert not list(src.glob(".qd-maps-*"))
