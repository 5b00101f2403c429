"""The Gymnasium / MO-Gymnasium environments (qdcli/envs) on the real maps: Gymnasium's own
checker, the maps' end rules under a random policy, seeding, rewards, and registration."""

from __future__ import annotations

import warnings
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from test_game import probe_map
from thesis_names import MAP_NAMES, MODULE_NAMES

import qdcli.envs
from qdcli.config import load_config
from qdcli.envs import ENV_IDS, MO_ENV_IDS, env_name
from qdcli.envs.doom_env import DoomEnv
from qdcli.envs.mo import MODoomEnv
from qdcli.errors import QdError

CFG = load_config("experiments/thesis.toml")
FORWARD = CFG.game.actions.index("MOVE_FORWARD")
# 72 per gathering module (8 x 9), shooting 4 x 15, exploration 9 rays x 6 bins.
N_FEATURES = 72 + 72 + 72 + 60 + 54


@pytest.fixture
def make_env():
    """make(map_name or "qd/..." id, cls=DoomEnv, **kwargs) -> an env (by id: through
    gymnasium.make, unwrapped) closed after the test."""
    envs = []

    def make(map_name: str, cls=DoomEnv, **kwargs):
        if map_name.startswith("qd/"):
            env = gym.make(map_name, disable_env_checker=True, **kwargs).unwrapped
        else:
            env = cls(map_name, **kwargs)
        envs.append(env)
        return env

    yield make
    for env in envs:
        env.close()


def play(env, actions, seed=None):
    """(observations, rewards, infos, terminated, truncated) of `actions` from a reset;
    stops early when the episode ends."""
    obs, info = env.reset(seed=seed)
    observations, rewards, infos = [obs], [], [info]
    terminated = truncated = False
    for a in actions:
        obs, r, terminated, truncated, info = env.step(a)
        observations.append(obs)
        rewards.append(r)
        infos.append(info)
        if terminated or truncated:
            break
    return observations, rewards, infos, terminated, truncated


# -- no engine --------------------------------------------------------------------------


def test_every_map_has_a_scalar_and_a_vector_id():
    assert env_name("health_gathering") == "HealthGathering"
    assert list(ENV_IDS.values()) == [
        "qd/HealthGathering-v0",
        "qd/AmmoGathering-v0",
        "qd/ArmorGathering-v0",
        "qd/ShootingPractice-v0",
        "qd/NavigationPractice-v0",
        "qd/DeathmatchPractice-v0",
        "qd/Validation-v0",
        "qd/DodgePractice-v0",
    ]
    assert list(MO_ENV_IDS.values()) == [i.replace("-v0", "-mo-v0") for i in ENV_IDS.values()]
    for m in MAP_NAMES:
        assert gym.spec(ENV_IDS[m]).kwargs == {"map_name": m}
        assert gym.spec(MO_ENV_IDS[m]).entry_point == "qdcli.envs.mo:MODoomEnv"
    # A map beyond the thesis plays the shipped config that declares it.
    assert gym.spec(ENV_IDS["dodge_practice"]).kwargs == {
        "map_name": "dodge_practice",
        "config": "projectile",
    }
    qdcli.envs.register_envs()  # again: no duplicate-registration warning, nothing changes
    assert sum(k.startswith("qd/") for k in gym.registry) == 16


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"map_name": "nowhere"}, "unknown map 'nowhere'"),
        ({"map_name": "validation", "obs_type": "pixels"}, "obs_type must be one of"),
        ({"map_name": "validation", "render_mode": "human"}, "render_mode must be None"),
        ({"map_name": "validation", "config": "no/such.toml"}, "no/such.toml"),
    ],
)
def test_bad_arguments_are_one_qd_error(kwargs, message):
    with pytest.raises(QdError, match=message):
        DoomEnv(**kwargs)


# -- the engine -------------------------------------------------------------------------


@pytest.mark.engine
@pytest.mark.parametrize("map_name", MAP_NAMES)
def test_gymnasium_check_env_passes_without_a_warning(make_env, map_name):
    env = make_env(ENV_IDS[map_name])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker reports problems as warnings
        check_env(env, skip_render_check=True)
    assert env.observation_space == gym.spaces.MultiBinary(N_FEATURES)
    assert env.action_space == gym.spaces.Discrete(6)


@pytest.mark.engine
def test_pixel_observations_pass_the_checker_and_show_the_screen(make_env):
    env = make_env(ENV_IDS["validation"], obs_type="rgb", render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)
    assert env.observation_space == gym.spaces.Box(0, 255, (120, 160, 3), np.uint8)
    obs, _ = env.reset(seed=3)
    assert obs.dtype == np.uint8 and obs.shape == (120, 160, 3)
    assert obs.std() > 10  # a rendered room, not a blank
    assert not np.array_equal(obs[..., 0], obs[..., 1])  # colour, not gray in three planes
    np.testing.assert_array_equal(env.render(), obs)
    # The features are still computed for the reward and the info.
    assert sum(len(f) for f in env.reset(seed=3)[1]["module_features"].values()) == N_FEATURES


# How the seed-0 random walk ends on each map (each an end the map's rules allow).
RANDOM_WALK_END = {
    "health_gathering": "death",  # health drains
    "ammo_gathering": "timeout",
    "armor_gathering": "timeout",
    "shooting_practice": "no_ammo",  # a random walk shoots its 20 shells
    "navigation_practice": "timeout",  # its only end
    "deathmatch_practice": "death",
    "validation": "death",
}


@pytest.mark.engine
@pytest.mark.parametrize("map_name", MAP_NAMES)
def test_a_random_episode_ends_by_the_maps_rules(make_env, map_name):
    env = make_env(map_name)
    rng = np.random.default_rng(0)
    _, rewards, infos, terminated, truncated = play(env, rng.integers(0, 6, 20_000), seed=0)
    reason = infos[-1]["end_reason"]
    map_cfg = CFG.maps[map_name]
    assert reason in map_cfg.ends_on
    assert reason == RANDOM_WALK_END[map_name]
    assert truncated == (reason == "timeout") and terminated == (reason != "timeout")
    if truncated:  # the timeout counts tics after the skipped start
        assert len(rewards) == -(-map_cfg.timeout // CFG.game.frameskip)
    assert all("end_reason" not in i for i in infos[:-1])
    with pytest.raises(QdError, match="after the episode ended"):
        env.step(0)


@pytest.mark.engine
def test_a_config_timeout_truncates(make_env):
    cfg = replace(
        CFG, maps={**CFG.maps, "ammo_gathering": replace(CFG.maps["ammo_gathering"], timeout=90)}
    )
    env = make_env("ammo_gathering", config=cfg)
    _, rewards, infos, terminated, truncated = play(env, [FORWARD] * 100, seed=1)
    assert (len(rewards), terminated, truncated, infos[-1]["end_reason"]) == (
        30,
        False,
        True,
        "timeout",
    )


ONE_MEDIKIT = """
purpose = "env probe: one medikit straight ahead, the map ends when it is taken"
ends = "all_items"

[player]
health = 50
shells = 20
starts = [[0, 0, 0]]

[[rooms]]
name = "room"
rect = [-256, -256, 512, 256]
wall = "STARTAN2"

[[items]]
kind = "medikit"
at = [[96, 0]]
"""


@pytest.mark.engine
def test_taking_the_last_item_terminates_with_the_pickup_reward(make_env, tmp_path):
    probe = probe_map(tmp_path, ONE_MEDIKIT, "probe", ends_on=("all_items", "timeout"))
    env = make_env("probe", config=replace(CFG, maps={**CFG.maps, "probe": probe}))
    _, rewards, infos, terminated, truncated = play(env, [FORWARD] * 50, seed=0)
    assert (terminated, truncated, infos[-1]["end_reason"]) == (True, False, "all_items")
    picked = [i for i in infos[1:] if i["events"]["pickups_health"]]
    assert len(picked) == 1
    vector = picked[0]["reward_vector"]
    assert vector[MODULE_NAMES.index("health")] == pytest.approx(10.0 - 0.001)
    assert vector[MODULE_NAMES.index("ammo")] == pytest.approx(-0.001)


@pytest.mark.engine
@pytest.mark.parametrize("obs_type", ["features", "rgb"])
def test_reset_with_a_seed_replays_the_same_episodes(make_env, obs_type):
    actions = np.random.default_rng(5).integers(0, 6, 150)
    a, b = make_env("validation", obs_type=obs_type), make_env("validation", obs_type=obs_type)
    first = [play(a, actions, seed=7)[0], play(a, actions)[0]]  # episode 0, then episode 1
    again = [play(b, actions, seed=7)[0], play(b, actions)[0]]
    for ep in range(2):
        assert len(first[ep]) == len(again[ep])
        for x, y in zip(first[ep], again[ep], strict=True):
            np.testing.assert_array_equal(x, y)
    # Episode 1 is another episode (another engine seed), and so is another seed's.
    assert any(not np.array_equal(x, y) for x, y in zip(*first, strict=False))
    other = play(b, actions, seed=8)[0]
    assert any(not np.array_equal(x, y) for x, y in zip(first[0], other, strict=False))


@pytest.mark.engine
def test_episodes_use_the_runners_engine_seeds(make_env):
    from qdcli.world.session import episode_seed

    env = make_env("validation")
    assert env.reset(seed=4)[1]["engine_seed"] == episode_seed(4, "train", 0)
    assert env.reset()[1]["engine_seed"] == episode_seed(4, "train", 1)
    eval_seed = env.reset(options={"stream": "eval", "episode": 3})[1]["engine_seed"]
    assert eval_seed == episode_seed(4, "eval", 3)
    assert env.reset()[1]["engine_seed"] == episode_seed(4, "train", 2)


@pytest.mark.engine
def test_the_reward_is_the_sum_of_the_module_rewards(make_env):
    env = make_env("deathmatch_practice")
    _, rewards, infos, _, _ = play(env, np.random.default_rng(1).integers(0, 6, 300), seed=2)
    vectors = np.array([i["reward_vector"] for i in infos[1:]])
    assert vectors.shape == (len(rewards), 5)
    np.testing.assert_allclose(rewards, vectors.sum(axis=1), rtol=0, atol=1e-12)
    # Every module pays its living penalty; the shooting module also its kills and shots.
    events = [i["events"] for i in infos[1:]]
    shots = sum(e["shots"] for e in events)
    kills = sum(e["kills"] for e in events)
    shooting = vectors[:, MODULE_NAMES.index("shooting")].sum()
    assert shots > 0
    assert shooting == pytest.approx(100 * kills - 10 * shots - 0.001 * len(rewards))
    # The split of the flat observation in the info is the modules' own.
    assert [len(f) for f in infos[0]["module_features"].values()] == [72, 72, 72, 60, 54]


@pytest.mark.engine
def test_the_mo_variant_returns_the_reward_vector(make_env):
    mo_gym = pytest.importorskip("mo_gymnasium")
    actions = np.random.default_rng(1).integers(0, 6, 300)
    scalar = make_env("deathmatch_practice")
    vector = make_env("deathmatch_practice", cls=MODoomEnv)
    assert vector.reward_space == gym.spaces.Box(-np.inf, np.inf, (5,), np.float32)
    _, rewards, _, _, _ = play(scalar, actions, seed=2)
    _, mo_rewards, infos, _, _ = play(vector, actions, seed=2)
    assert all(r.dtype == np.float32 and r.shape == (5,) for r in mo_rewards)
    np.testing.assert_array_equal(
        mo_rewards, [i["reward_vector"].astype(np.float32) for i in infos[1:]]
    )
    np.testing.assert_allclose(np.sum(mo_rewards, axis=1), rewards, atol=1e-4)
    # MO-Gymnasium's scalarising wrapper reads reward_space off the env.
    weights = np.array([1, 1, 1, 2, 0], np.float32)
    linear = mo_gym.wrappers.LinearReward(vector, weight=weights)
    _, weighted, _, _, _ = play(linear, actions, seed=2)
    np.testing.assert_allclose(weighted, np.array(mo_rewards) @ weights, rtol=1e-6)


def test_the_registered_ids_are_the_shipped_maps():
    from qdcli.data import map_source_names
    from qdcli.envs import MAP_NAMES as REGISTERED

    assert sorted(REGISTERED) == sorted(map_source_names())
