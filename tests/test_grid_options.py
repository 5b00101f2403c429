"""The grid options beyond the thesis, computed by hand: object memory (the session's
`remember` and the memory sectors), the approach layer (objects coming at the player) and
splits by a game variable (feature interactions). Off, each changes nothing (the thesis
modules' cells: tests/test_encoder.py).

Grids here: max_r 1000 in 4 bins of 250; fov 90 in 3 sectors of 30 degrees (column 0 =
left, 1 = centre, 2 = right), with memory 3 more sectors of 90 degrees outside the view
(3 = right side, 4 = behind, 5 = left side, clockwise from the view's right edge).
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from qdcli.agent.features import feature_layout
from qdcli.agent.modules import FeatureEncoder, Module, features_of
from qdcli.config import (
    DistanceGrid,
    GridSplit,
    ModuleConfig,
    ObjectGrid,
    RewardConfig,
    load_config,
    override,
)
from qdcli.config.writing import config_to_dict
from qdcli.errors import QdError
from qdcli.observation import Kind, Observation, VisibleObjects
from qdcli.world.engine_state import FORGET_WITHIN, new_memory, object_geometry, remember

FOV = 90.0
BASE = ObjectGrid(kinds=("medikit",), max_r=1000.0, n_dist=4, n_angle=3)


def module(grid, bias=False) -> Module:
    return Module(ModuleConfig("m", grid, (), RewardConfig()), FOV, bias)


def observe(objects, *, health=100.0, ages=None, miss=None):
    """An observation of medikits at (distance, bearing)."""
    n = len(objects)
    o = VisibleObjects(
        np.full(n, Kind.MEDIKIT, np.int8),
        np.array([d for d, _ in objects], np.float32),
        np.array([b for _, b in objects], np.float32),
        None if miss is None else np.array(miss, np.float32),
        None if ages is None else np.array(ages, np.int32),
    )
    return Observation(1, health, 0.0, 20, 0, 0.0, 0.0, 0.0, objects=o)


def test_remembered_objects_fill_the_sectors_outside_the_view():
    m = module(replace(BASE, memory_steps=10, memory_bins=3), bias=True)
    assert m.n_features == 4 * 6 + 1 and m.layout.shape == (4, 6)
    # in view: columns 0-2 as without memory (row width 6 now); remembered: 3-5
    seen = observe(
        [(100.0, 30.0), (300.0, -60.0), (600.0, 180.0), (900.0, 100.0), (100.0, -46.0)],
        ages=[0, 1, 2, 10, 11],
    )
    # 30 deg left in view: row 0 col 0; -60: 15 deg past the right edge, sector 3;
    # 180: behind, sector 4; 100: 55 deg past the left edge going round, sector 5;
    # age 11 > memory_steps: dropped
    assert m.features(seen).tolist() == [0, 1 * 6 + 3, 2 * 6 + 4, 3 * 6 + 5, 24]


def test_remembered_in_view_or_too_old_is_not_binned_and_a_module_without_memory_sees_none():
    m = module(replace(BASE, memory_steps=5, memory_bins=3))
    assert m.features(observe([(100.0, 10.0), (100.0, 120.0)], ages=[3, 6])).size == 0
    plain = module(BASE)
    obs = observe([(100.0, 0.0), (100.0, 120.0), (100.0, 10.0)], ages=[0, 1, 1])
    assert plain.features(obs).tolist() == [1]


def test_the_approach_layer_holds_what_comes_within_the_radius():
    m = module(replace(BASE, approach_radius=50.0))
    assert m.layout.layers == 2 and m.n_features == 24
    obs = observe([(100.0, 0.0), (600.0, 30.0), (300.0, -30.0)], miss=[0.0, 50.0, 50.5])
    # the first two come at the player (layer 1: + 12); the third passes 50.5 away
    assert m.features(obs).tolist() == [1 * 3 + 2, 0 * 3 + 1 + 12, 2 * 3 + 0 + 12]
    assert m.features(observe([(100.0, 0.0)])).tolist() == [1]  # no velocity known


@pytest.mark.parametrize(
    ("health", "layer"), [(0.0, 0), (49.9, 0), (50.0, 1), (79.0, 1), (80.0, 2), (200.0, 2)]
)
def test_a_split_repeats_the_grid_per_interval_of_its_variable(health, layer):
    m = module(replace(BASE, split=GridSplit("health", (50.0, 80.0))), bias=True)
    assert m.n_features == 3 * 12 + 1 and m.layout.shape == (12, 3)
    assert m.features(observe([(100.0, 0.0)], health=health)).tolist() == [layer * 12 + 1, 36]


def test_split_and_approach_together_and_on_a_distance_grid():
    m = module(replace(BASE, approach_radius=10.0, split=GridSplit("health", (50.0,))))
    obs = observe([(100.0, 0.0)], miss=[1.0], health=60.0)
    assert m.n_features == 48 and m.features(obs).tolist() == [2 * 12 + 12 + 1]
    rays = DistanceGrid(rays=2, row=0.5, bins=4, max_dist=400.0, split=GridSplit("armor", (1.0,)))
    d = Module(ModuleConfig("d", rays, (), RewardConfig()), FOV, False)
    o = Observation(1, 100.0, 5.0, 20, 0, 0.0, 0.0, 0.0, rays=np.array([50.0, 390.0], "f4"))
    assert d.n_features == 16 and d.features(o).tolist() == [8 + 0, 8 + 4 + 3]


def test_the_encoder_packs_the_options_as_each_module_gives_them():
    modules = [
        module(replace(BASE, memory_steps=3, memory_bins=2)),
        module(replace(BASE, approach_radius=20.0, split=GridSplit("health", (30.0,)))),
        module(BASE, bias=True),
    ]
    rng = np.random.default_rng(3)
    encoder = FeatureEncoder(modules)
    for _ in range(500):
        n = int(rng.integers(0, 8))
        objects = list(zip(rng.uniform(0, 1100, n), rng.uniform(-180, 180, n), strict=True))
        obs = observe(objects, health=float(rng.choice([10.0, 30.0, 90.0])),
                      ages=rng.integers(0, 5, n), miss=rng.uniform(0, 40, n))  # fmt: skip
        packed = encoder.encode(obs)
        want = features_of(modules, obs)
        assert packed[:3].tolist() == [len(f) for f in want]
        assert packed[3:].tolist() == np.concatenate(want).tolist()


def rows(*objects):
    """Label rows (kind, x, y, vx, vy, age) of medikits at (x, y)."""
    return np.array([[Kind.MEDIKIT, x, y, 0.0, 0.0, 0.0] for x, y in objects]).reshape(-1, 6)


def test_memory_keeps_what_left_the_view_and_forgets_what_returns_or_is_reached():
    memory, half = new_memory(), 45.0
    # a medikit 200 east of the player, who faces east: in view, remembered from now on
    out = remember(memory, rows((200.0, 0.0)), 0.0, 0.0, 0.0, half, 10)
    assert out.tolist() == rows((200.0, 0.0)).tolist()
    # the player turns to face north: the medikit is 90 deg to the right, out of view
    out = remember(memory, rows(), 0.0, 0.0, 90.0, half, 10)
    assert out[:, [0, 1, 2, 5]].tolist() == [[Kind.MEDIKIT, 200.0, 0.0, 1.0]]
    kind, distance, bearing, miss, age = object_geometry(out, 0.0, 0.0, 90.0)
    assert (distance[0], bearing[0], age[0]) == (200.0, -90.0, 1) and math.isinf(miss[0])
    # back in view (facing east again) but not on screen: taken, or behind a wall: gone
    assert remember(memory, rows(), 0.0, 0.0, 0.0, half, 10).shape[0] == 0
    assert remember(memory, rows(), 0.0, 0.0, 90.0, half, 10).shape[0] == 0


def test_memory_forgets_after_keep_steps_and_under_the_player():
    memory, half = new_memory(), 45.0
    remember(memory, rows((200.0, 0.0), (0.0, FORGET_WITHIN + 1.0)), 0.0, 0.0, 0.0, half, 2)
    # facing west now: both out of view (the second is 90 deg to the right)
    assert remember(memory, rows(), 0.0, 0.0, 180.0, half, 2).shape[0] == 2
    # the player steps next to the second one: it is gone; the first lasts 2 steps
    out = remember(memory, rows(), 0.0, 2.0, 180.0, half, 2)
    assert out[:, 1].tolist() == [200.0]
    assert remember(memory, rows(), 0.0, 2.0, 180.0, half, 2).shape[0] == 0


def test_a_full_memory_makes_room_by_forgetting_the_oldest():
    memory, half = new_memory(), 45.0
    slots = memory.shape[0]
    remember(memory, rows(*((1000.0, float(y)) for y in range(slots))), 0.0, 0.0, 0.0, half, 99)
    # facing west now: those are out of view, and a new one in view takes the place of one
    # of the oldest
    assert remember(memory, rows((-1000.0, 0.0)), 0.0, 0.0, 180.0, half, 99).shape[0] == 65
    out = remember(memory, rows(), 0.0, 0.0, 90.0, half, 99)  # facing north: none in view
    assert out.shape[0] == slots and -1000.0 in out[:, 1].tolist()
    assert [1000.0, 0.0] not in out[:, 1:3].tolist()  # the first slot made room


THESIS = load_config("thesis")


@pytest.mark.parametrize(
    ("changes", "problem"),
    [
        ({"modules.health.grid.memory_bins": 2}, "needs memory_steps > 0"),
        ({"modules.health.grid.memory_steps": 5, "modules.health.grid.memory_bins": 0},
         "must be >= 1 with memory_steps > 0"),
        ({"modules.health.grid.split": {"variable": "health", "at": [50, 40]}},
         "strictly ascending"),
        ({"modules.health.grid.split": {"variable": "health", "at": []}}, "1 to 64 numbers"),
        ({"modules.health.grid.split": {"variable": "mana", "at": [1]}}, "'mana'"),
        ({"modules.health.grid.approach_radius": -1.0}, "must be >= 0"),
        ({"modules.exploration.grid.memory_steps": 5}, "unknown key"),
        ({"modules.health.grid.n_dist": 300, "modules.health.grid.n_angle": 300}, "at most 65536"),
    ],
)  # fmt: skip
def test_bad_options_are_one_line_naming_the_key(changes, problem):
    with pytest.raises(QdError, match=problem) as err:
        override(THESIS, changes)
    assert "\n" not in str(err.value)


def test_the_options_round_trip_and_are_left_out_of_a_thesis_config():
    cfg = override(
        THESIS,
        {
            "modules.health.grid.memory_steps": 70,
            "modules.shooting.grid.approach_radius": 64.0,
            "modules.exploration.grid.split": {"variable": "health", "at": [50]},
        },
    )
    grid = cfg.modules["health"].grid
    assert (grid.memory_steps, grid.memory_bins) == (70, 3)  # three sectors by default
    d = config_to_dict(cfg)
    assert d["modules"]["exploration"]["grid"]["split"] == {"variable": "health", "at": [50.0]}
    assert override(THESIS, {}) == THESIS
    assert "memory_steps" not in config_to_dict(THESIS)["modules"]["health"]["grid"]
    assert feature_layout(cfg.modules["exploration"].grid, bias=False).n_cells == 2 * 9 * 6
