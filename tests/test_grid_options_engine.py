"""The grid options on the real engine (probe maps built by our own map code): object
memory keeps a medikit the player turned away from where it is, the approach layer holds
an imp's fireball on its way to the player, a split follows the player's health."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from test_game import IMP_ROOM, PROBE, probe_map

from qdcli.agent.modules import Module
from qdcli.config import GridSplit, ModuleConfig, ObjectGrid, RewardConfig, load_config
from qdcli.observation import Kind
from qdcli.world.session import GameSession

pytestmark = pytest.mark.engine

CFG = load_config("experiments/thesis.toml")
ACTIONS = CFG.game.actions
FORWARD, TURN_LEFT = ACTIONS.index("MOVE_FORWARD"), ACTIONS.index("TURN_LEFT")
ATTACK = ACTIONS.index("ATTACK")
MEDIKIT_AT = (-352.0, 0.0)  # PROBE's medikit, 160 units ahead of the player's start


def grid_module(**options) -> Module:
    grid = ObjectGrid(kinds=("medikit",), max_r=1024.0, n_dist=8, n_angle=9, **options)
    return Module(ModuleConfig("health", grid, (), RewardConfig()), CFG.game.fov, False)


def expected_cell(obs, at, *, n_angle=9, n_back=3, ring=128.0) -> int:
    """The memory cell of an object at `at` seen from obs's pose, by the geometry."""
    dx, dy = at[0] - obs.x, at[1] - obs.y
    bearing = (math.degrees(math.atan2(dy, dx)) - obs.angle + 180.0) % 360.0 - 180.0
    sector = int(((-45.0 - bearing) % 360.0) / ((360.0 - CFG.game.fov) / n_back))
    return int(math.hypot(dx, dy) // ring) * (n_angle + n_back) + n_angle + sector


def test_a_medikit_the_player_turned_away_from_is_remembered_where_it_is(tmp_path):
    m = grid_module(memory_steps=100, memory_bins=3)
    plain = grid_module()
    with GameSession(probe_map(tmp_path, PROBE, "probe"), CFG.game, memory=100) as s:
        obs = s.new_episode(1)
        # 160 units straight ahead: ring 1, the middle sector (rows 9 wide, 12 with memory)
        assert plain.features(obs).tolist() == [9 + 4] and m.features(obs).tolist() == [12 + 4]
        sectors = set()
        for _ in range(34):  # ~10.56 degrees a step: round once, back to the start
            obs = s.step(TURN_LEFT)
            medikits = obs.objects.kind == Kind.MEDIKIT
            ages = obs.objects.ages()[medikits]
            if abs(((math.degrees(math.atan2(-obs.y, MEDIKIT_AT[0] - obs.x)) - obs.angle + 180)
                    % 360) - 180) > 50:  # fmt: skip
                # well out of view: remembered, in the sector where it is
                assert ages.tolist() and ages[0] >= 1
                assert m.features(obs).tolist() == [expected_cell(obs, MEDIKIT_AT)]
                assert plain.features(obs).size == 0
                sectors.add(m.features(obs)[0] % 12)
        assert sectors == {9, 10, 11}  # right side, behind, left side
        # in view again (a sector of the view), and only what the labels show
        medikits = obs.objects.kind == Kind.MEDIKIT
        assert obs.objects.ages()[medikits].tolist() == [0] and (m.features(obs) % 12 < 9).all()
        # walk over it: taken, and not remembered once the player has turned away
        for _ in range(12):
            obs = s.step(FORWARD)
        assert obs.health > 50
        for _ in range(18):
            obs = s.step(TURN_LEFT)
            assert m.features(obs).size == 0


# test_game's imp room with an imp that shoots, across the room, and a player without
# shells (it stands still: ATTACK fires nothing)
IMP_AHEAD = (
    IMP_ROOM.replace('"passive_imp"', '"imp"')
    .replace("[[-96, 0, 180]]", "[[384, 0, 180]]")
    .replace("shells = 20", "shells = 0")
)


def test_the_approach_layer_holds_a_fireball_on_its_way_to_the_player(tmp_path):
    grid = ObjectGrid(kinds=("imp_fireball",), max_r=1024.0, n_dist=8, n_angle=9,
                      approach_radius=64.0)  # fmt: skip
    m = Module(ModuleConfig("projectile", grid, (), RewardConfig()), CFG.game.fov, False)
    layer = m.layout.n_cells // 2
    coming = []
    with GameSession(probe_map(tmp_path, IMP_AHEAD, "imp_ahead"), CFG.game) as s:
        obs = s.new_episode(3)
        for _ in range(300):
            obs = s.step(ATTACK)  # no shells: stands still
            if obs.done:
                break
            fireballs = obs.objects.kind == Kind.IMP_FIREBALL
            for d, miss in zip(obs.objects.distance[fireballs].tolist(),
                               obs.objects.misses()[fireballs].tolist(), strict=True):  # fmt: skip
                coming.append((d, miss, m.features(obs).tolist()))
        assert obs.health < 100  # it did shoot the player
    # Aimed at a player who stands still, a fireball in flight passes (within 64 units)
    # through the player: the approach layer. One that has burst on the player stays a
    # label there for its explosion, not moving: no longer coming.
    flying = [c for c in coming if c[0] > 128.0]
    assert len(flying) >= 5
    assert all(miss < 64.0 and min(cells) >= layer for _, miss, cells in flying), flying
    burst = [c for c in coming if math.isinf(c[1])]
    assert burst and all(d < 128.0 for d, _, _ in burst)


def test_a_split_on_health_moves_the_medikit_to_the_layer_of_the_health_now(tmp_path):
    m = grid_module(split=GridSplit("health", (60.0,)))
    with GameSession(probe_map(tmp_path, PROBE, "probe"), CFG.game) as s:
        obs = s.new_episode(1)
        assert obs.health == 50 and m.features(obs).tolist() == [13]  # layer 0: health < 60
        # the shellbox up and to the left, with the medikit taken: health 75, layer 1
        for _ in range(12):
            obs = s.step(FORWARD)
        assert obs.health == 75
        for _ in range(2):
            obs = s.step(TURN_LEFT)
        shellbox = replace(m.config.grid, kinds=("shellbox",))
        sm = Module(ModuleConfig("ammo", shellbox, (), RewardConfig()), CFG.game.fov, False)
        cells = sm.features(obs)
        assert cells.size == 1 and cells[0] >= 72  # the second layer of 8 x 9
        assert np.all(m.features(obs) >= 72)
