"""Module features (ignore rules), step events and rewards, computed by hand.

Object grids here: max_r 1000 in 4 bins of 250, fov 90 in 3 bins of 30 degrees
(0 = left, 1 = centre, 2 = right); cell = dist_bin * 3 + angle_bin; bias index 12.
Rewards as in thesis Table 1: +10 pickup, +100 kill, -10 shot, -0.001 living;
displacement circle radius 210, scale 100.
"""

import numpy as np
import pytest

from qdcli.agent.modules import Module, StepEvents, build_modules, step_events
from qdcli.config import DistanceGrid, IgnoreRule, ModuleConfig, ObjectGrid, RewardConfig
from qdcli.errors import QdError
from qdcli.observation import Kind, Observation, VisibleObjects

FOV = 90.0
ATTACK = 0
TURN = 1
LIVING = 0.001


def grid(*kinds: str) -> ObjectGrid:
    return ObjectGrid(kinds=kinds, max_r=1000.0, n_dist=4, n_angle=3)


MODULES = {
    "ammo": ModuleConfig(
        "ammo",
        grid("shell", "shellbox"),
        (IgnoreRule("shells", ">=", 30, ("shellbox",)), IgnoreRule("shells", ">=", 47, ())),
        RewardConfig(events={"pickups_ammo": 10.0}, living=LIVING),
    ),
    "health": ModuleConfig(
        "health",
        grid("medikit"),
        (IgnoreRule("health", ">=", 100, ()),),
        RewardConfig(events={"pickups_health": 10.0}, living=LIVING),
    ),
    "armor": ModuleConfig(
        "armor",
        grid("green_armor", "blue_armor"),
        (IgnoreRule("armor", ">=", 100, ("green_armor",)), IgnoreRule("armor", ">=", 200, ())),
        RewardConfig(events={"pickups_armor": 10.0}, living=LIVING),
    ),
    "shooting": ModuleConfig(
        "shooting",
        grid("imp"),
        (IgnoreRule("shells", "<=", 0, ()),),
        RewardConfig(events={"kills": 100.0, "shots": -10.0}, living=LIVING),
    ),
    "exploration": ModuleConfig(
        "exploration",
        DistanceGrid(rays=4, row=0.5, bins=4, max_dist=400.0),
        (),
        RewardConfig(
            living=LIVING,
            circle_radius=210.0,
            circle_scale=100.0,
            bump_threshold=30.0,
            bump_penalty=0.1,
        ),
    ),
}


def module(name: str, bias: bool = False) -> Module:
    return Module(MODULES[name], FOV, bias)


def obs(
    objects=(),
    *,
    health=100.0,
    armor=0.0,
    shells=20,
    kills=0,
    shots=0,
    x=0.0,
    y=0.0,
    rays=(),
    done=False,
    end_reason=None,
) -> Observation:
    """objects: (Kind, distance, bearing) triples."""
    seen = VisibleObjects(
        kind=np.array([k for k, _, _ in objects], np.int8),
        distance=np.array([d for _, d, _ in objects], np.float32),
        bearing=np.array([b for _, _, b in objects], np.float32),
    )
    return Observation(
        step=0,
        health=health,
        armor=armor,
        shells=shells,
        kills=kills,
        x=x,
        y=y,
        angle=0.0,
        shots=shots,
        objects=seen,
        rays=np.array(rays, np.float32),
        done=done,
        end_reason=end_reason,
    )


# --- features and ignore rules ---------------------------------------------------------

# A Shell at (100, 20) is cell 0; a ShellBox at (600, -20) is cell 2 * 3 + 2 = 8;
# an imp (not the ammo module's kind) at (100, 0) would be cell 1.
AMMO_VIEW = [(Kind.SHELL, 100.0, 20.0), (Kind.SHELLBOX, 600.0, -20.0), (Kind.IMP, 100.0, 0.0)]


@pytest.mark.parametrize(
    ("shells", "expected"), [(0, [0, 8]), (29, [0, 8]), (30, [0]), (46, [0]), (47, []), (50, [])]
)
def test_ammo_ignores_shellbox_from_30_and_everything_from_47(shells, expected):
    assert module("ammo").features(obs(AMMO_VIEW, shells=shells)).tolist() == expected


@pytest.mark.parametrize(("health", "expected"), [(10.0, [4]), (99.0, [4]), (100.0, [])])
def test_health_ignores_medikits_at_full_health(health, expected):
    # A medikit at (300, 0): distance bin 1, angle bin 1 -> cell 4.
    view = obs([(Kind.MEDIKIT, 300.0, 0.0)], health=health)
    assert module("health").features(view).tolist() == expected


@pytest.mark.parametrize(
    ("armor", "expected"), [(0.0, [1, 9]), (99.0, [1, 9]), (100.0, [9]), (199.0, [9]), (200.0, [])]
)
def test_armor_ignores_green_from_100_and_everything_from_200(armor, expected):
    # Green at (100, 0) -> cell 1; Blue at (900, 40) -> distance bin 3, left -> cell 9.
    view = obs([(Kind.GREEN_ARMOR, 100.0, 0.0), (Kind.BLUE_ARMOR, 900.0, 40.0)], armor=armor)
    assert module("armor").features(view).tolist() == expected


@pytest.mark.parametrize(("shells", "expected"), [(0, []), (1, [1, 11])])
def test_shooting_sees_no_imps_without_shells(shells, expected):
    # Imps at (100, 0) -> cell 1 and (800, -44) -> cell 11; the medikit is not an imp.
    view = obs(
        [(Kind.IMP, 100.0, 0.0), (Kind.MEDIKIT, 100.0, 30.0), (Kind.IMP, 800.0, -44.0)],
        shells=shells,
    )
    assert module("shooting").features(view).tolist() == expected


def test_bias_is_last_and_alone_in_an_empty_view():
    ammo = module("ammo", bias=True)
    assert ammo.n_features == 13 and ammo.layout.bias_index == 12
    assert ammo.features(obs(AMMO_VIEW, shells=20)).tolist() == [0, 8, 12]
    assert ammo.features(obs([], shells=20)).tolist() == [12]
    assert ammo.features(obs(AMMO_VIEW, shells=47)).tolist() == [12]
    assert module("ammo").features(obs([])).tolist() == []


def test_seen_kinds_follow_the_rules():
    ammo = module("ammo")
    assert ammo.seen_kinds(obs(shells=29)) == (Kind.SHELL, Kind.SHELLBOX)
    assert ammo.seen_kinds(obs(shells=30)) == (Kind.SHELL,)
    assert ammo.seen_kinds(obs(shells=47)) == ()


def test_exploration_features_are_the_distance_grid():
    # 4 bins of 100: rays 20, 150, 250, 900 -> bins 0, 1, 2, 3 -> 0, 5, 10, 15; bias 16.
    explore = module("exploration", bias=True)
    assert explore.n_features == 17
    assert explore.features(obs(rays=[20.0, 150.0, 250.0, 900.0])).tolist() == [0, 5, 10, 15, 16]
    assert explore.features(obs(rays=[], done=True)).tolist() == [16]
    with pytest.raises(QdError, match="3 rays"):
        explore.features(obs(rays=[1.0, 2.0, 3.0]))


# --- step events -----------------------------------------------------------------------


def events(prev: Observation, now: Observation, action: int = TURN) -> StepEvents:
    """What happened (the action taken does not matter: events come from the variables)."""
    return step_events(prev, now)


def test_shell_and_shellbox_pickups():
    assert events(obs(shells=20), obs(shells=24)) == StepEvents(pickups_ammo=1)
    assert events(obs(shells=20), obs(shells=40)) == StepEvents(pickups_ammo=1)
    assert events(obs(shells=20), obs(shells=28)) == StepEvents(pickups_ammo=2)
    assert events(obs(shells=20), obs(shells=44)) == StepEvents(pickups_ammo=2)  # box + shell
    assert events(obs(shells=48), obs(shells=50)) == StepEvents(pickups_ammo=1)  # capped


def test_shots_come_from_the_shot_counter_whatever_the_shells_do():
    # The shell fired by an ATTACK is spent in the next step, whatever is pressed then.
    assert events(obs(shells=20, shots=3), obs(shells=19, shots=4)) == StepEvents(shots=1)
    assert events(obs(shells=20), obs(shells=19), ATTACK) == StepEvents()  # a drain, no shot
    assert events(obs(shells=20), obs(shells=18, shots=1)) == StepEvents(shots=1)  # + drain
    assert events(obs(shells=20), obs(shells=24), ATTACK) == StepEvents(pickups_ammo=1)
    # A counter that went back (a terminal observation's reset variables) is no shot.
    assert events(obs(shots=5), obs(shots=0)) == StepEvents()


def test_pickup_and_shot_in_the_same_step():
    assert events(obs(shells=20), obs(shells=23, shots=1)) == StepEvents(pickups_ammo=1, shots=1)
    assert events(obs(shells=20), obs(shells=39, shots=1)) == StepEvents(pickups_ammo=1, shots=1)
    # Pickup to the cap, then the shot: 46 -> 50 -> 49.
    assert events(obs(shells=46), obs(shells=49, shots=1)) == StepEvents(pickups_ammo=1, shots=1)
    # Once ambiguous with shots read from shells: a shot, then a pickup capped at 50.
    assert events(obs(shells=47), obs(shells=50, shots=1)) == StepEvents(pickups_ammo=1, shots=1)
    # ... and a ShellBox to the cap, then a shot (33 -> 50 -> 49): one pickup, not four.
    assert events(obs(shells=33), obs(shells=49, shots=1)) == StepEvents(pickups_ammo=1, shots=1)


def test_shell_pickup_while_shells_drain():
    assert events(obs(shells=20), obs(shells=23)) == StepEvents(pickups_ammo=1)
    assert events(obs(shells=20), obs(shells=39)) == StepEvents(pickups_ammo=1)


def test_health_pickups_and_drain():
    assert events(obs(health=50.0), obs(health=75.0)) == StepEvents(pickups_health=1)
    assert events(obs(health=50.0), obs(health=74.0)) == StepEvents(pickups_health=1)  # drains
    assert events(obs(health=90.0), obs(health=100.0)) == StepEvents(pickups_health=1)  # capped
    assert events(obs(health=40.0), obs(health=90.0)) == StepEvents(pickups_health=2)
    assert events(obs(health=50.0), obs(health=49.0)) == StepEvents(health_lost=1)  # a drain


def test_health_lost_counts_points_down_to_zero_even_on_the_death_step():
    assert events(obs(health=80.0), obs(health=62.5)) == StepEvents(health_lost=17.5)
    prev = obs(health=10.0)
    dead = obs(health=-20.0, done=True, end_reason="death")
    assert events(prev, dead) == StepEvents(health_lost=10)
    assert events(obs(health=50.0), obs(health=75.0)).health_lost == 0


def test_armor_pickups_and_drain():
    assert events(obs(armor=50.0), obs(armor=100.0)) == StepEvents(pickups_armor=1)
    assert events(obs(armor=0.0), obs(armor=200.0)) == StepEvents(pickups_armor=1)
    assert events(obs(armor=100.0), obs(armor=99.0)) == StepEvents()


def test_kills():
    assert events(obs(kills=2), obs(kills=3), ATTACK) == StepEvents(kills=1)
    assert events(obs(kills=2, shells=5), obs(kills=4, shells=4, shots=1)) == StepEvents(
        kills=2, shots=1
    )


def test_the_death_step_counts_only_kills_and_health_lost():
    prev = obs(health=10.0, armor=5.0, shells=7, kills=1)
    dead = obs(health=-20.0, armor=0.0, shells=6, kills=2, done=True, end_reason="death")
    assert events(prev, dead, ATTACK) == StepEvents(kills=1, health_lost=10)
    # A terminal observation carrying reset variables counts nothing either.
    reset = obs(health=100.0, armor=0.0, shells=0, kills=0, done=True, end_reason="death")
    assert events(prev, reset, ATTACK) == StepEvents()


def test_last_pickup_on_a_terminal_step_still_counts():
    done = obs(health=75.0, done=True, end_reason="all_items")
    assert events(obs(health=50.0), done) == StepEvents(pickups_health=1)


# --- rewards ---------------------------------------------------------------------------


def test_object_module_rewards_table_1():
    before, after = obs(), obs()
    ammo, health, armor, shooting = (module(n) for n in ("ammo", "health", "armor", "shooting"))
    both = StepEvents(pickups_ammo=2, pickups_health=1, kills=1, shots=1)
    assert ammo.reward(before, after, both) == pytest.approx(20.0 - 0.001)
    assert health.reward(before, after, both) == pytest.approx(10.0 - 0.001)
    assert armor.reward(before, after, both) == pytest.approx(-0.001)
    assert shooting.reward(before, after, both) == pytest.approx(100.0 - 10.0 - 0.001)
    assert shooting.reward(before, after, StepEvents(shots=1)) == pytest.approx(-10.001)
    assert armor.reward(before, after, StepEvents(pickups_armor=1)) == pytest.approx(9.999)
    assert ammo.exploration_progress == 0.0


def test_exploration_circle_moves_when_the_player_leaves_radius_210():
    explore = module("exploration")
    far = [300.0] * 4  # no bump
    path = [(0.0, 0.0), (100.0, 0.0), (200.0, 0.0), (300.0, 0.0), (250.0, 0.0), (300.0, 0.0)]
    steps = [obs(x=x, y=y, rays=far) for x, y in path]
    explore.reset(steps[0])
    assert explore.circle_centre == (0.0, 0.0)
    got = []
    centres = []
    for prev, now in zip(steps, steps[1:], strict=False):
        got.append(explore.reward(prev, now, StepEvents()))
        centres.append(explore.circle_centre)
    # Distances to the centre: 0 -> 100 -> 200 -> 300 (> 210: centre moves to x=300),
    # then 0 -> 50 (moving back towards the old area still pays), then 50 -> 0.
    assert got == pytest.approx(
        [1.0 - LIVING, 1.0 - LIVING, 1.0 - LIVING, 0.5 - LIVING, -0.5 - LIVING]
    )
    assert centres == [(0.0, 0.0), (0.0, 0.0), (300.0, 0.0), (300.0, 0.0), (300.0, 0.0)]
    assert explore.exploration_progress == pytest.approx(-0.5)


def test_exploration_uses_euclidean_distance_and_stays_inside_the_radius():
    explore = module("exploration")
    start = obs(x=10.0, y=10.0, rays=[300.0] * 4)
    explore.reset(start)
    # (10, 10) -> (130, 170): 200 from the centre, still inside r = 210.
    reward = explore.reward(start, obs(x=130.0, y=170.0, rays=[300.0] * 4), StepEvents())
    assert reward == pytest.approx(2.0 - LIVING)
    assert explore.circle_centre == (10.0, 10.0)


def test_bump_penalty_when_any_ray_is_closer_than_the_threshold():
    explore = module("exploration")
    start = obs(rays=[300.0] * 4)
    explore.reset(start)
    bumped = obs(rays=[300.0, 29.0, 300.0, 300.0])
    assert explore.reward(start, bumped, StepEvents()) == pytest.approx(-0.1 - LIVING)
    assert explore.exploration_progress == pytest.approx(-0.1)
    at_threshold = obs(rays=[30.0] * 4)
    assert explore.reward(start, at_threshold, StepEvents()) == pytest.approx(-LIVING)
    # Terminal observations get no bump penalty, with or without rays.
    for end in (obs(done=True, end_reason="timeout"), obs(rays=[1.0] * 4, done=True)):
        assert explore.reward(start, end, StepEvents()) == pytest.approx(-LIVING)


def test_reset_restarts_the_circle():
    explore = module("exploration")
    explore.reset(obs(x=0.0))
    explore.reward(obs(x=0.0), obs(x=300.0), StepEvents())
    assert explore.circle_centre == (300.0, 0.0)
    explore.reset(obs(x=-50.0, y=5.0))
    assert explore.circle_centre == (-50.0, 5.0) and explore.exploration_progress == 0.0


# --- building --------------------------------------------------------------------------


def test_build_modules_in_the_order_asked():
    mods = build_modules(MODULES, ["shooting", "exploration", "ammo"], FOV, bias=True)
    assert [m.name for m in mods] == ["shooting", "exploration", "ammo"]
    assert [m.n_features for m in mods] == [13, 17, 13]


def test_build_modules_rejects_unknown_or_repeated_names():
    with pytest.raises(QdError, match="unknown module 'stealth'"):
        build_modules(MODULES, ["ammo", "stealth"], FOV, bias=False)
    with pytest.raises(QdError, match="twice"):
        build_modules(MODULES, ["ammo", "ammo"], FOV, bias=False)


@pytest.mark.parametrize(
    ("rule", "message"),
    [
        (IgnoreRule("ammo", ">=", 1, ()), "variable"),
        (IgnoreRule("shells", ">", 1, ()), "op"),
        (IgnoreRule("shells", ">=", 1, ("medikit",)), "not seen"),
        (IgnoreRule("shells", ">=", 1, ("rocket",)), "unknown kind"),
    ],
)
def test_bad_ignore_rules_raise_qderror(rule, message):
    cfg = ModuleConfig("ammo", grid("shell"), (rule,), RewardConfig())
    with pytest.raises(QdError, match=message):
        Module(cfg, FOV, bias=False)


def test_bump_check_matches_numpy_on_float32_edges_and_nan():
    """The bump test compares like numpy does (float32 rays against the threshold as a
    float32, NaN anywhere means no bump), whatever the fast path."""
    from dataclasses import replace

    cfg = MODULES["exploration"]
    explore = Module(replace(cfg, reward=replace(cfg.reward, bump_threshold=30.1)), FOV, False)
    t32 = np.float32(30.1)  # 30.1f < 30.1 as doubles, but numpy compares in float32
    below = np.nextafter(t32, np.float32(0))
    for rays in ([t32] * 4, [below, 300, 300, 300], [np.nan, 1, 300, 300], [1, np.nan, 300, 300]):
        for dtype in (np.float32, np.float64):
            r = np.array(rays, dtype)
            expected = bool(r.min() < 30.1)  # the rule as numpy evaluates it
            start = obs(rays=[300.0] * 4)
            explore.reset(start)
            got = explore.reward(start, replace(start, rays=r), StepEvents())
            assert (got == pytest.approx(-0.1 - LIVING)) == expected, (rays, dtype)
            assert (got == pytest.approx(-LIVING)) != expected
