"""The compiled step (agent/compiled_step.py) is the Python API's step, bit for bit:
step_events, every Module.reward, the episode tally, features_of and the agent's
step / end_episode, on random walks through the game variables (pickups, drains, shots,
kills, moves), random objects and rays, ties, and every way an episode ends."""

import numpy as np
import pytest
from test_encoder import random_rays
from thesis_names import MODULE_NAMES

from qdcli.agent.arbitrators import ARBITRATORS
from qdcli.agent.compiled_step import END, TALLY, learn_step, start_episode, step_fields
from qdcli.agent.modular_agent import ModularAgent
from qdcli.agent.modules import (
    FeatureEncoder,
    build_modules,
    explorer_module,
    features_of,
    step_events,
)
from qdcli.config import Priority, load_config
from qdcli.observation import Kind, Observation, VisibleObjects, variables_of
from qdcli.run.loop.compiled_steps import new_episode_arrays
from qdcli.run.loop.episode import EpisodeTally
from qdcli.world.session import DEPTH_LUT

THESIS = load_config("thesis")


def episode(rng, n_steps, ending):
    """n_steps + 1 consecutive observations; the last one ends the episode by `ending`."""
    health, armor, shells, kills, shots, x, y = 80.0, 0.0, 20, 0, 0, 0.0, 0.0
    rays_n = THESIS.modules["exploration"].grid.rays
    for step in range(n_steps + 1):
        if rng.random() < 0.05:
            health = min(100.0, health + 25.0)  # a medikit
        elif rng.random() < 0.1:
            health -= float(rng.integers(1, 10))
        if rng.random() < 0.03:
            armor = float(rng.choice([100.0, 200.0]))
        if rng.random() < 0.05:
            shells = min(50, shells + int(rng.choice([4, 20])))
        if rng.random() < 0.1 and shells > 0:
            shells, shots = shells - 1, shots + 1
        if rng.random() < 0.03:
            kills += 1
        x, y = x + rng.normal(0.0, 30.0), y + rng.normal(0.0, 30.0)
        last = step == n_steps
        n = 0 if last and ending != "no_ammo" else int(rng.integers(0, 5))
        objects = VisibleObjects(
            rng.integers(0, len(Kind), n).astype(np.int8),
            rng.uniform(0.0, 1200.0, n).astype(np.float32),
            rng.uniform(-50.0, 50.0, n).astype(np.float32),
        )
        rays = random_rays(rng, rays_n) if not last or ending == "no_ammo" else np.zeros(0, "f4")
        if last and ending == "death":
            health = 0.0
        yield Observation(
            step, health, armor, 0 if last and ending == "no_ammo" else shells, kills, x, y,
            float(rng.uniform(0.0, 360.0)), shots, objects, rays, done=last,
            end_reason=ending if last else None,
        )  # fmt: skip


# agent.priorities on the random walk's variables: health 80 -> up and down, shells 20 +-.
PRIORITIES = (
    Priority("health", "health", ((0.0, 3.0), (50.0, 1.0), (100.0, 1.0))),
    Priority("ammo", "shells", ((0.0, 2.0), (10.0, 0.5))),
)


PRIORITIZED = ("q_decomposition", "top_q", "monolithic", "w_learning", "arbi_q")


@pytest.mark.parametrize(
    ("arbitrator", "priorities"),
    [*((a, ()) for a in ARBITRATORS), *((a, PRIORITIES) for a in PRIORITIZED)],
)
def test_compiled_step_is_the_python_step(arbitrator, priorities):
    sides = []
    for _ in range(2):
        modules = build_modules(THESIS.modules, MODULE_NAMES, THESIS.game.fov, True)
        agent = ModularAgent(
            MODULE_NAMES, [m.n_features for m in modules], 6, gamma=0.9,
            bias_index=[m.layout.bias_index for m in modules], rng=np.random.default_rng(7),
            arbitrator=arbitrator, priorities=priorities,
        )  # fmt: skip
        sides.append((modules, agent))
    (py_modules, py_agent), (c_modules, c_agent) = sides
    encoder = FeatureEncoder(c_modules)
    rng = np.random.default_rng(3)
    for ending in ("death", "timeout", "no_ammo", "budget"):
        observations = list(episode(rng, 300, ending))
        first = observations[0]
        for m in (*py_modules, *c_modules):
            m.reset(first)
        v = variables_of(first)
        a = py_agent.begin_episode(features_of(py_modules, first), 0.2, variables=v)
        assert c_agent.begin_episode(features_of(c_modules, first), 0.2, variables=v) == a
        fields = step_fields(c_agent, c_modules, encoder, learn=True)
        fields.update(
            var_index=np.arange(8), ray_pixels=np.zeros(0, np.int64), depth_lut=DEPTH_LUT,
            ends_on_no_ammo=True, memory=np.zeros((0, 6)), memory_rule=np.zeros(2),
        )  # fmt: skip
        start_episode(fields, first, encoder.encode(first), a)
        arrays = new_episode_arrays(fields)
        tally, explorer = EpisodeTally(), explorer_module(py_modules)
        prev = first
        for i, obs in enumerate(observations[1:]):
            if ending == "budget" and obs.done:
                break
            alpha, eps = 0.1, 0.0 if i % 3 == 0 else 0.3  # greedy steps tie: weights start equal
            ev = step_events(prev, obs)
            rewards = [m.reward(prev, obs, ev) for m in py_modules]
            tally.add(ev, explorer)
            answer = learn_step(
                arrays, variables_of(obs), obs.objects.kind, obs.objects.distance,
                obs.objects.bearing, obs.objects.misses(), obs.objects.ages(), obs.rays, obs.done,
                obs.end_reason == "death", alpha, eps,
            )  # fmt: skip
            assert fields["rewards"].tolist() == rewards
            if obs.done:
                py_agent.end_episode(rewards, alpha=alpha)
                assert answer == END
            else:
                a = py_agent.step(rewards, features_of(py_modules, obs), alpha=alpha, epsilon=eps,
                                  variables=variables_of(obs))  # fmt: skip
                assert answer == a
            prev = obs
        assert dict(zip(TALLY, fields["tally"].tolist(), strict=True)) == {
            **tally.counts,
            "exploration": tally.exploration,
        }
        assert fields["circles"][:, :2].tolist()[-1] == list(py_modules[-1].circle_centre)
        assert c_agent.episode_returns() == py_agent.episode_returns()
        assert c_agent.episode_obey_counts() == py_agent.episode_obey_counts()
    for name in MODULE_NAMES:
        assert np.array_equal(c_agent.weights[name], py_agent.weights[name])
    assert c_agent._rng.bit_generator.state == py_agent._rng.bit_generator.state
    extra = c_agent.arbitration_weights
    assert extra.keys() == py_agent.arbitration_weights.keys()
    for name, x in extra.items():
        assert np.array_equal(x, py_agent.arbitration_weights[name])
    assert c_agent.state_dict().get("module") == py_agent.state_dict().get("module")
    if arbitrator in ("w_learning", "arbi_q"):  # the rule was at work, not just its init
        start = 0.0 if arbitrator == "w_learning" else 1.0
        assert all(np.any(x != start) for x in extra.values())
