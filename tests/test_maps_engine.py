"""The built maps in the real engine: contents, player, drains, spawners, map ends.

Kept small (a few hundred tics per test): pickups are driven with the `warp` cheat
(warp next to an item, then walk onto it: a warp alone does not touch items).
"""

from __future__ import annotations

import subprocess
import sys
from collections import Counter

import numpy as np
import pytest
import vizdoom
from thesis_names import MAP_NAMES

from qdcli.config import BUTTONS, load_config
from qdcli.observation import Kind
from qdcli.world.engine import GAME_VARIABLES, SHOTS_VARIABLE
from qdcli.world.map_build import MAP_SOURCES_DIR, load
from qdcli.world.mapsource import ITEM_ACTORS, MONSTER_ACTORS
from qdcli.world.session import GameSession

pytestmark = pytest.mark.engine

V = {name: i for i, name in enumerate(GAME_VARIABLES)}
NOOP = [0] * len(BUTTONS)
FORWARD = [int(b == "MOVE_FORWARD") for b in BUTTONS]
ITEMS = set(ITEM_ACTORS.values())


def names(state) -> Counter:
    return Counter(o.name for o in state.objects)


@pytest.mark.parametrize("name", MAP_NAMES)
def test_map_loads_with_shotgun_only_and_its_contents(map_game, name):
    src = load(name)
    game = map_game(name, episode_start_time=1)  # tic 1: before any drain acts
    game.new_episode()
    state = game.get_state()
    v = state.game_variables
    assert v[V["SELECTED_WEAPON"]] == 3
    weapons = [
        game.get_game_variable(getattr(vizdoom.GameVariable, f"WEAPON{i}")) for i in range(10)
    ]
    assert weapons == [0, 0, 0, 1, 0, 0, 0, 0, 0, 0]  # no fist, no pistol
    assert (v[V["HEALTH"]], v[V["AMMO3"]], v[V["ARMOR"]]) == (src.health, src.shells, 0)
    expected = Counter(ITEM_ACTORS.get(t.kind) or MONSTER_ACTORS[t.kind] for t in src.things)
    seen = Counter({k: n for k, n in names(state).items() if k in ITEMS | {"PassiveImp"}})
    assert seen == expected
    if src.spawner:
        game.advance_action(2)
        assert names(game.get_state())["DoomImp"] == 6


def _collectable(actor: str, v) -> bool:
    """Would the player pick `actor` up now (stock pickup rules)?"""
    health, armor, shells = v[V["HEALTH"]], v[V["ARMOR"]], v[V["AMMO3"]]
    return {
        "Medikit": health < 100,
        "QdShell": shells < 50,
        "QdShellBox": shells < 50,
        "GreenArmor": armor < 100,
        "BlueArmor": armor < 200,
    }[actor]


@pytest.mark.parametrize(
    "name, kinds",
    [
        ("health_gathering", {"Medikit"}),
        ("ammo_gathering", {"QdShell", "QdShellBox"}),
        ("armor_gathering", {"GreenArmor", "BlueArmor"}),
    ],
)
def test_drain_lets_all_20_items_be_taken_and_the_map_ends_itself(map_game, name, kinds):
    game = map_game(name)
    game.new_episode()
    start = game.get_state()
    assert set(names(start)) & ITEMS == kinds and sum(names(start)[k] for k in kinds) == 20
    target, taken, prev = None, 0, None
    for _ in range(1500):  # blue armors first, so the greens need one wait below 100
        if game.is_episode_finished():
            break
        state = game.get_state()
        v = state.game_variables
        left = sorted(
            (o for o in state.objects if o.name in ITEMS),
            key=lambda o: (o.name != "BlueArmor", o.id),
        )
        if target is not None and target[0] not in {o.id for o in left}:
            # The pickup really added what the stock item gives (1 off for a drain tick).
            assert v[V[target[1]]] >= _after_pickup(target[2], prev) - 1, target
            target, taken = None, taken + 1
        if target is None:
            item = next((o for o in left if _collectable(o.name, v)), None)
            if item is not None:
                target = (item.id, GAIN[item.name][0], item.name)
                game.send_game_command(f"warp {item.position_x} {item.position_y - 40}")
        prev = v
        game.make_action(FORWARD if target is not None else NOOP, 1)
    assert game.is_episode_finished(), f"map did not end by itself ({taken} taken)"
    assert taken == 20
    assert game.get_game_variable(vizdoom.GameVariable.DEAD) == 0


# Stock pickups: (variable, amount, cap); armor pickups set the value, others add.
GAIN = {
    "Medikit": ("HEALTH", 25, 100),
    "QdShell": ("AMMO3", 4, 50),
    "QdShellBox": ("AMMO3", 20, 50),
    "GreenArmor": ("ARMOR", None, 100),
    "BlueArmor": ("ARMOR", None, 200),
}


def _after_pickup(actor: str, before) -> float:
    var, amount, cap = GAIN[actor]
    return cap if amount is None else min(cap, before[V[var]] + amount)


def test_the_shot_counter_counts_each_shell_fired_and_not_the_drain(map_game):
    """Tic by tic on the ammo map (1 shell drained every 8 tics): the shells lost are
    exactly the counter's rise plus the drain's one shell."""
    game = map_game("ammo_gathering", episode_start_time=1)
    shots_var = getattr(vizdoom.GameVariable, SHOTS_VARIABLE)
    fired = 0
    for seed in range(3):
        game.set_seed(seed)
        game.new_episode()
        game.send_game_command("give Shell 50")
        game.advance_action(1)
        shells, shots = game.get_state().game_variables[[V["AMMO3"], V[SHOTS_VARIABLE]]]
        for t in range(400):  # ATTACK held in bursts of 5 + seed tics, released as long
            attack = (t // (5 + seed)) % 2 == 0
            game.make_action([int(b == "ATTACK" and attack) for b in BUTTONS], 1)
            v = game.get_state().game_variables
            drained = int(game.get_episode_time() % 8 == 1 and shells > 0)
            rise = v[V[SHOTS_VARIABLE]] - shots
            assert shells - v[V["AMMO3"]] == rise + drained, (seed, t)
            assert rise in (0, 1), (seed, t)
            fired += rise
            shells, shots = v[V["AMMO3"]], v[V[SHOTS_VARIABLE]]
        assert game.get_game_variable(shots_var) == shots
        assert v[V["SELECTED_WEAPON"]] == 3  # the never-owned counter weapon is never picked
    assert fired >= 20  # about 8 shots an episode: the check above saw real shots


def test_health_drain_kills_an_idle_player(map_game):
    game = map_game("health_gathering")
    game.new_episode()
    h0 = game.get_state().game_variables[V["HEALTH"]]
    game.make_action(NOOP, 60)
    assert h0 - game.get_state().game_variables[V["HEALTH"]] == 5  # 1 per 12 tics
    for _ in range(130):
        if game.is_episode_finished():
            break
        game.make_action(NOOP, 10)
    assert game.is_episode_finished() and game.get_game_variable(vizdoom.GameVariable.DEAD) == 1


def test_shooting_imps_roam_never_hurt_and_the_map_ends_when_all_die(map_game):
    game = map_game("shooting_practice")
    game.new_episode()

    def imps():
        return {
            o.id: (o.position_x, o.position_y)
            for o in game.get_state().objects
            if o.name == "PassiveImp"
        }

    first = imps()
    assert len(first) == 8
    for _ in range(105):  # 1050 tics
        game.make_action(NOOP, 10)
    later = imps()
    assert len(later) == 8
    assert sum(first[i] != later[i] for i in first) >= 7
    v = game.get_state().game_variables
    assert (v[V["HEALTH"]], game.get_game_variable(vizdoom.GameVariable.DAMAGE_TAKEN)) == (100, 0)
    game.send_game_command("kill monsters")
    for _ in range(10):
        if game.is_episode_finished():
            break
        game.advance_action(1)
    assert game.is_episode_finished()


def test_navigation_start_is_random_per_seed_and_uses_both_rooms(map_game):
    src = load("navigation_practice")
    game = map_game("navigation_practice")
    spots, rooms = set(), set()
    for seed in range(6):
        game.set_seed(seed)
        game.new_episode()
        v = game.get_state().game_variables
        x, y = v[V["POSITION_X"]], v[V["POSITION_Y"]]
        assert (round(x), round(y)) in {(sx, sy) for sx, sy, _ in src.starts}
        spots.add((round(x), round(y)))
        rooms.add(src.room_of(x, y))
    assert len(spots) >= 3 and rooms == {0, 1}
    # The random-start teleport does not freeze the player: it walks at once.
    game.make_action(FORWARD, 12)  # inputs count from tic 9 on
    v2 = game.get_state().game_variables
    assert (v2[V["POSITION_X"]], v2[V["POSITION_Y"]]) != (x, y)


def test_deathmatch_spawns_six_then_six_more_once_all_are_dead(map_game):
    game = map_game("deathmatch_practice")
    game.new_episode()
    game.send_game_command("god")
    assert names(game.get_state())["DoomImp"] == 6
    game.send_game_command("kill monsters")
    game.advance_action(1)
    assert names(game.get_state())["DoomImp"] == 0
    for _ in range(20):  # the spawner checks every 35 tics
        game.make_action(NOOP, 5)
        if names(game.get_state())["DoomImp"]:
            break
    state = game.get_state()
    assert names(state)["DoomImp"] == 6 and names(state)["DeadDoomImp"] == 6
    assert game.get_episode_time() < 10 + 60


def test_validation_spawns_six_then_one_every_150_tics(map_game):
    game = map_game("validation", episode_start_time=1)
    game.new_episode()
    game.send_game_command("god")

    def imps_at(tic):
        game.advance_action(tic - game.get_episode_time())
        c = names(game.get_state())
        return c["DoomImp"] + c["DeadDoomImp"]

    assert [imps_at(t) for t in (5, 148, 156, 298, 306)] == [6, 6, 7, 7, 8]


def _live_imps(game) -> int:
    return names(game.get_state())["DoomImp"]


def test_every_batch_arrives_whole_even_onto_corpses_and_the_player(map_game):
    """30 episode seeds x 3 batches: the player stands on spot 0 and the batch is
    killed where it stands after a varying delay, so its corpses (solid while dying)
    block the spots the next batch wants. Exactly 6 come back every time."""
    spots = load("deathmatch_practice").spawner.spots
    game = map_game("deathmatch_practice", episode_start_time=1)
    got = Counter()
    for seed in range(30):
        game.set_seed(seed)
        game.new_episode()
        game.send_game_command("god")
        game.send_game_command(f"warp {spots[0][0]} {spots[0][1]}")
        for batch in range(3):
            game.advance_action(1)
            assert _live_imps(game) == 6, (seed, batch)
            game.advance_action(5 + (seed * 7 + batch * 13) % 60)  # let them move a bit
            game.send_game_command("kill monsters")
            game.advance_action(1)
            for _ in range(80):  # next check within 35 tics, then retries while blocked
                game.advance_action(1)
                if _live_imps(game):
                    break
            game.advance_action(40)
            got[_live_imps(game)] += 1
    assert got == Counter({6: 90})


def test_every_timed_spawn_arrives_with_the_player_on_its_spot(map_game):
    """The player warps onto the spot each timed spawn is due at: it moves to the next
    free spot instead of being lost (before the fix every one of these was lost)."""
    spots = load("validation").spawner.spots
    game = map_game("validation", episode_start_time=1)
    for seed in range(5):
        game.set_seed(seed)
        game.new_episode()
        game.send_game_command("god")
        for k in range(8):
            due = 1 + 150 * (k + 1)  # the tic of the k-th timed spawn
            x, y, _ = spots[(6 + k) % len(spots)]
            game.advance_action(due - 3 - game.get_episode_time())
            game.send_game_command(f"warp {x} {y}")
            game.advance_action(due + 4 - game.get_episode_time())
            c = names(game.get_state())
            assert c["DoomImp"] + c["DeadDoomImp"] == 6 + k + 1, (seed, k)
            if k == 3:
                game.send_game_command("kill monsters")


def _dodge_session(**kwargs) -> tuple[GameSession, int]:
    """A session on dodge_practice as experiments/projectile.toml plays it, and the episode
    tic its timeout falls on (the timeout counts from episode_start_time)."""
    cfg = load_config("projectile")
    m = cfg.maps["dodge_practice"]
    return GameSession(m, cfg.game, **kwargs), cfg.game.episode_start_time + m.timeout


def test_dodge_practice_imps_shoot_an_idle_player_dead_and_cannot_be_shot():
    """The imps' fireballs reach the player, qd labels them imp_fireball, and the player,
    pressing ATTACK all the time, fires nothing and kills nothing: it dies before the timeout."""
    session, last_tic = _dodge_session()
    attack = BUTTONS.index("ATTACK")
    with session:
        obs = session.new_episode(seed=0)
        assert (obs.health, obs.shells, obs.shots) == (100, 0, 0)
        kinds, hits, health = set(), 0, obs.health
        while not obs.done:
            obs = session.step(attack)  # no shells: the shotgun fires nothing
            kinds.update(obs.objects.kind.tolist())
            hits += obs.health < health
            health = obs.health
        assert obs.end_reason == "death" and session.episode_tic() < last_tic
        assert Kind.IMP_FIREBALL in kinds and hits >= 4  # a fireball takes 3-24 health
        assert (obs.kills, obs.shots, obs.shells) == (0, 0, 0)


def test_dodge_practice_a_surviving_player_times_out_and_never_climbs_the_ledge():
    """In god mode, walking into the kerb and strafing along it for the whole episode: the
    player stays in the hall (the kerb starts at y = 192, radius 16) and the episode ends
    at the timeout, reported as such."""
    session, last_tic = _dodge_session(extra_args=("+sv_cheats 1",))
    walk = [BUTTONS.index(b) for b in ("MOVE_FORWARD", "MOVE_RIGHT", "MOVE_FORWARD", "MOVE_LEFT")]
    with session:
        obs = session.new_episode(seed=1)
        session.game.send_game_command("god")
        top = obs.y
        while not obs.done:
            obs = session.step(walk[(obs.step // 50) % len(walk)])
            top = max(top, obs.y)
        assert obs.end_reason == "timeout" and session.episode_tic() == last_tic
        assert 150 < top <= 192 - 16 + 0.5  # it got to the kerb and no farther


def test_dodge_practice_imps_stay_up_and_fireball_labels_carry_their_velocity(map_game):
    """Random play in god mode: the imps never leave the ledge (floor 96, from y = 384).
    Each fireball label's object_velocity is its motion per tic: in flight, its position
    moves by exactly 3 x velocity in a 3-tic step; once it hits, the label stays
    (exploding, harmless) with velocity 0 (docs/engine.md)."""
    game = map_game("dodge_practice", labels=True)
    game.set_seed(2)
    game.new_episode()
    game.send_game_command("god")
    rng = np.random.default_rng(0)
    prev, flying, exploding = {}, 0, 0
    for _ in range(300):
        state = game.get_state()
        imps = [o for o in state.objects if o.name == "DoomImp"]
        assert len(imps) == 4 and all(o.position_z == 96 and o.position_y >= 384 for o in imps)
        balls = {lb.object_id: lb for lb in state.labels if lb.object_name == "DoomImpBall"}
        for i, lb in balls.items():
            v = (lb.object_velocity_x, lb.object_velocity_y)
            p = prev.get(i)
            pv = None if p is None else (p.object_velocity_x, p.object_velocity_y)
            if v != (0, 0) and pv not in (None, (0, 0)):  # in flight on both steps
                assert lb.object_position_x - p.object_position_x == pytest.approx(3 * v[0])
                assert lb.object_position_y - p.object_position_y == pytest.approx(3 * v[1])
                assert 9 < np.hypot(*v) < 10  # 10 units a tic, a little of it vertical
                flying += 1
            exploding += v == (0, 0)
        prev = balls
        game.make_action(np.eye(len(BUTTONS), dtype=int)[rng.integers(len(BUTTONS))].tolist(), 3)
    assert flying >= 50 and exploding >= 5
    assert game.get_game_variable(vizdoom.GameVariable.KILLCOUNT) == 0


_RUN = """
import hashlib, sys
import numpy as np
from qdcli.world.engine import create_game
game = create_game(sys.argv[1], objects=True, seed=int(sys.argv[2]))
game.new_episode()
rng = np.random.default_rng(0)
h = hashlib.sha256()
for _ in range(300):
    if game.is_episode_finished():
        break
    s = game.get_state()
    h.update(s.game_variables.tobytes())
    for o in sorted(s.objects, key=lambda o: o.id):
        h.update(f"{o.name}{o.position_x:.3f}{o.position_y:.3f}".encode())
    action = [0] * 6
    action[rng.integers(6)] = 1
    game.make_action(action, 3)
print(h.hexdigest(), game.get_episode_time())
"""


def _run(seed: int) -> str:
    wad = str(MAP_SOURCES_DIR / "deathmatch_practice.wad")
    out = subprocess.run(
        [sys.executable, "-c", _RUN, wad, str(seed)], capture_output=True, text=True, check=True
    )
    return out.stdout.strip()


def test_same_seed_same_behaviour_across_processes():
    a, b, c = _run(7), _run(7), _run(8)
    assert a == b
    assert a != c  # the hash does see the seed
    digest, tics = a.split()
    assert len(digest) == 64 and int(tics) > 300  # ran the 300 steps (or to a death)
