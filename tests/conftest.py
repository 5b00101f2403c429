"""Shared fixtures: a factory for real-engine games on the project's maps."""

from __future__ import annotations

import pytest

from qdcli.run.machine.cores import SLOTS_ENV
from qdcli.world.engine import create_game
from qdcli.world.map_build import MAP_SOURCES_DIR


def pytest_collection_modifyitems(items):
    """Engine tests first (stable within each kind): run on several workers
    (pytest-xdist), the long ones then start early and the quick ones fill the end."""
    items.sort(key=lambda item: item.get_closest_marker("engine") is None)


@pytest.fixture(autouse=True)
def _core_slots_of_its_own(tmp_path_factory, monkeypatch):
    """Each test's qd processes take core slots in a folder of the test's own: a test
    never finds its cores held by another test (or a qd run beside the suite)."""
    monkeypatch.setenv(SLOTS_ENV, str(tmp_path_factory.mktemp("core-slots")))


@pytest.fixture
def map_game():
    """make(name, **create_game kwargs) -> an initialized game on maps/<name>.wad with
    objects info and console cheats on; every game made is closed after the test."""
    games = []

    def make(name: str, **kwargs):
        kwargs.setdefault("objects", True)
        kwargs.setdefault("args", ("+sv_cheats 1",))
        game = create_game(MAP_SOURCES_DIR / f"{name}.wad", **kwargs)
        games.append(game)
        return game

    yield make
    for game in games:
        game.close()
