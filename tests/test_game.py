"""The game session on the real engine: observations, end reasons, and module rewards
from real pickups, kills and sight lines (a probe map built by our own map code)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from thesis_names import MODULE_NAMES

from qdcli.agent.modules import build_modules, step_events
from qdcli.config import MapConfig, ScoreRule, load_config
from qdcli.observation import Kind
from qdcli.world.map_build import build_source
from qdcli.world.mapsource import load_source
from qdcli.world.session import GameSession, RaySpec, episode_seed

pytestmark = pytest.mark.engine

CFG = load_config("experiments/thesis.toml")
FORWARD = CFG.game.actions.index("MOVE_FORWARD")
ATTACK = CFG.game.actions.index("ATTACK")
TURN_LEFT = CFG.game.actions.index("TURN_LEFT")

# A 1536 x 1024 room; the player at the west end facing east (angle 0), 50 health so a
# medikit can be taken. Straight ahead a medikit; a pillar hides a green armor behind
# it; a shellbox stands in plain view up and to the left (bearing +26.6 degrees).
PROBE = """
purpose = "probe map for session tests"
ends = "none"

[player]
health = 50
shells = 20
starts = [[-512, 0, 0]]

[[rooms]]
name = "room"
rect = [-768, -512, 768, 512]
wall = "STARTAN2"
obstacles = [{ rect = [0, -64, 64, 64] }]

[[items]]
kind = "medikit"
at = [[-352, 0]]

[[items]]
kind = "green_armor"
at = [[256, 0]]

[[items]]
kind = "shellbox"
at = [[-112, 200]]
"""

IMP_ROOM = """
purpose = "probe map: one harmless imp straight ahead"
ends = "none"

[player]
health = 100
shells = 20
starts = [[-256, 0, 0]]

[[rooms]]
name = "room"
rect = [-512, -256, 512, 256]
wall = "STARTAN2"

[[monsters]]
kind = "passive_imp"
at = [[-96, 0, 180]]
"""


def probe_map(tmp_path: Path, text: str, name: str, **rules) -> MapConfig:
    src = tmp_path / f"{name}.toml"
    src.write_text(text)
    wad = tmp_path / f"{name}.wad"
    wad.write_bytes(build_source(load_source(src)))
    defaults = dict(
        name=name,
        wad=str(wad),
        lump="MAP01",
        timeout=2100,
        ends_on=("death", "timeout"),
        score=ScoreRule(items=10.0),
        purpose="probe",
    )
    defaults.update(rules)
    return MapConfig(**defaults)


@pytest.fixture
def probe(tmp_path):
    with GameSession(probe_map(tmp_path, PROBE, "probe"), CFG.game, rays=RaySpec(9, 0.5)) as s:
        yield s


def test_observation_has_the_player_state_and_what_is_on_screen(probe):
    obs = probe.new_episode(1)
    assert (obs.health, obs.armor, obs.shells, obs.kills) == (50, 0, 20, 0)
    assert (obs.x, obs.y) == (-512, 0) and obs.angle == pytest.approx(0, abs=1e-6)
    kinds = sorted(Kind(k).name for k in obs.objects.kind)
    # The green armor is behind the pillar: not seen. The weapon sprite is never an object.
    assert kinds == ["MEDIKIT", "SHELLBOX"]
    by_kind = {
        Kind(k): (d, b)
        for k, d, b in zip(obs.objects.kind, obs.objects.distance, obs.objects.bearing, strict=True)
    }
    d, b = by_kind[Kind.MEDIKIT]
    assert d == pytest.approx(160, abs=1) and b == pytest.approx(0, abs=1)
    d, b = by_kind[Kind.SHELLBOX]
    assert d == pytest.approx(math.hypot(400, 200), abs=1)
    assert b == pytest.approx(math.degrees(math.atan2(200, 400)), abs=1)
    # The centre ray hits the pillar 512 units away, beyond depth saturation; the rays
    # are distances in map units, all positive.
    assert obs.rays.shape == (9,) and (obs.rays > 0).all()


def test_an_object_behind_a_wall_is_not_seen_but_one_in_view_is_in_the_right_bin(probe):
    obs = probe.new_episode(1)
    shooting, health, armor = build_modules(
        CFG.modules, ("shooting", "health", "armor"), CFG.game.fov, False
    )
    assert armor.features(obs).size == 0  # green armor hidden by the pillar
    grid = CFG.modules["health"].grid
    # Straight ahead = the middle angle bin; 160 units = distance bin floor(160 / bin width).
    cell = int(160 // (grid.max_r / grid.n_dist)) * grid.n_angle + grid.n_angle // 2
    assert health.features(obs).tolist() == [cell]
    assert shooting.features(obs).size == 0


def test_walking_into_a_medikit_rewards_the_health_module_exactly_once(probe):
    modules = build_modules(CFG.modules, MODULE_NAMES, CFG.game.fov, False)
    obs = probe.new_episode(1)
    for m in modules:
        m.reset(obs)
    got = {m.name: [] for m in modules}
    for _ in range(12):  # ~25 units a step: the medikit, 160 away, is reached
        obs2 = probe.step(FORWARD)
        ev = step_events(obs, obs2)
        for m in modules:
            got[m.name].append(m.reward(obs, obs2, ev))
        obs = obs2
    health = np.array(got["health"])
    assert (np.isclose(health, 10 - 0.001)).sum() == 1
    assert np.isclose(health[~np.isclose(health, 10 - 0.001)], -0.001).all()
    assert obs.health == 75
    for name in ("ammo", "armor", "shooting"):
        assert np.allclose(got[name], -0.001), name


def test_killing_an_imp_rewards_the_shooting_module_only(tmp_path):
    map_cfg = probe_map(
        tmp_path,
        IMP_ROOM,
        "imp",
        ends_on=("all_enemies", "timeout"),
        score=ScoreRule(kills=100.0, shots=-10.0),
    )
    modules = build_modules(
        CFG.modules, ("ammo", "health", "armor", "shooting"), CFG.game.fov, False
    )
    with GameSession(map_cfg, CFG.game) as s:
        obs = s.new_episode(3)
        for m in modules:
            m.reset(obs)
        kill_step = None
        shooting = []
        for t in range(60):
            obs2 = s.step(ATTACK)
            ev = step_events(obs, obs2)
            rewards = {m.name: m.reward(obs, obs2, ev) for m in modules}
            shooting.append(rewards["shooting"])
            if ev.kills:
                kill_step = t
                for name in ("ammo", "health", "armor"):
                    assert rewards[name] == pytest.approx(-0.001)
                break
            obs = obs2
    assert kill_step is not None, "the imp 160 units ahead never died"
    shots = 20 - obs2.shells
    assert sum(shooting) == pytest.approx(100 - 10 * shots - 0.001 * (kill_step + 1))


def test_end_reasons_follow_the_map_rules(tmp_path):
    cfg = CFG.maps["shooting_practice"]
    with GameSession(cfg, CFG.game, extra_args=("+sv_cheats 1",)) as s:
        s.new_episode(1)
        s.game.send_game_command("kill monsters")
        obs = s.step(FORWARD)
        for _ in range(10):
            if obs.done:
                break
            obs = s.step(FORWARD)
        assert obs.done and obs.end_reason == "all_enemies" and obs.kills == 8
    short = replace(CFG.maps["navigation_practice"], timeout=60)
    with GameSession(short, CFG.game) as s:
        obs = s.new_episode(1)
        n = 0
        while not obs.done:
            obs = s.step(TURN_LEFT)
            n += 1
        # The timeout counts tics after the skipped start: 60 tics = 20 steps of 3.
        assert obs.end_reason == "timeout" and n == 20
    with GameSession(CFG.maps["health_gathering"], CFG.game) as s:
        obs = s.new_episode(1)
        while not obs.done:
            obs = s.step(TURN_LEFT)
        assert obs.end_reason == "death" and obs.health <= 0


def test_episode_k_of_seed_s_is_the_same_episode_whatever_came_before():
    cfg = CFG.maps["navigation_practice"]
    seeds = [episode_seed(7, "train", k) for k in range(4)]
    assert len(set(seeds)) == 4 and episode_seed(7, "train", 2) == seeds[2]
    assert episode_seed(7, "eval", 2) != seeds[2]

    def trajectory(session, seed):
        obs = session.new_episode(seed)
        out = [(obs.x, obs.y)]
        for a in [FORWARD] * 20 + [TURN_LEFT] * 5 + [FORWARD] * 20:
            obs = session.step(a)
            out.append((obs.x, obs.y, obs.angle))
        return out

    with GameSession(cfg, CFG.game) as a, GameSession(cfg, CFG.game) as b:
        first = trajectory(a, seeds[3])
        trajectory(b, seeds[0])
        trajectory(b, seeds[1])
        assert trajectory(b, seeds[3]) == first


def test_every_shot_is_counted_once_and_a_drain_under_attack_is_no_shot():
    """On the ammo map (a shell drained every 8 tics) with 50 shells: lone ATTACKs
    (their shell is spent in the next step, under another action) and held ATTACK.
    The summed step shots equal the counter and the shells fired; steps where ATTACK
    was pressed and the drain took a shell without a shot occur and count nothing
    (reading shots from shell decreases took them for shots)."""
    with GameSession(CFG.maps["ammo_gathering"], CFG.game, extra_args=("+sv_cheats 1",)) as s:
        s.new_episode(1)
        s.game.send_game_command("give Shell 50")
        obs = s.step(TURN_LEFT)
        start_shells, start_tic = obs.shells, s.episode_tic()
        counted = drain_under_attack = lone = 0
        for t in range(100):  # ~37 shells drained + ~8 fired: never empty
            a = ATTACK if t % 15 == 0 or 60 <= t < 90 else TURN_LEFT
            obs2 = s.step(a)
            ev = step_events(obs, obs2)
            counted += ev.shots
            drain_under_attack += a == ATTACK and obs2.shells < obs.shells and not ev.shots
            lone += a == TURN_LEFT and ev.shots
            obs = obs2
        drained = (s.episode_tic() - start_tic) // 8  # the drain: one shell every 8 tics
    assert obs.shells > 0 and counted == obs.shots >= 6
    assert start_shells - obs.shells - counted in (drained, drained + 1)
    assert lone >= 4 and drain_under_attack >= 1
