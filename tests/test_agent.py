"""The Q-decomposition agent on tiny hand-made worlds; every expected number by hand."""

import pickle

import numpy as np
import pytest
from scipy import stats

from qdcli.agent.modular_agent import ModularAgent
from qdcli.agent.weights import transfer_weights
from qdcli.config import AgentConfig
from qdcli.errors import QdError


def idx(*i):
    return np.array(i, dtype=np.int64)


EMPTY = idx()


def two_module_agent(gamma=0.9, seed=0, bias_index=None):
    """Module A: 3 features, module B: 2 features, 3 actions."""
    return ModularAgent(
        ["a", "b"],
        [3, 2],
        3,
        gamma=gamma,
        bias_index=bias_index,
        rng=np.random.default_rng(seed),
    )


def test_initial_weights_and_shapes():
    agent = ModularAgent(
        ["x", "y"], [4, 2], 6, gamma=0.9, init_weight=1.0, rng=np.random.default_rng(0)
    )
    w = agent.weights
    assert w["x"].shape == (6, 4) and w["y"].shape == (6, 2)
    assert w["x"].dtype == np.float64
    assert np.all(w["x"] == 1.0) and np.all(w["y"] == 1.0)
    # Q_x(s, a) = number of active features (weights all 1); Q_y = 0 with no features.
    np.testing.assert_array_equal(agent.module_q([idx(0, 3), EMPTY]), [[2.0] * 6, [0.0] * 6])


def test_one_td_update_and_terminal_by_hand():
    agent = two_module_agent(gamma=0.9)
    agent.set_weights("a", np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [0.5, 0.5, 0.5]]))
    agent.set_weights("b", np.array([[0.0, 1.0], [4.0, 0.0], [0.0, 0.0]]))

    # s: Q_a = [1+3, 0, 0.5+0.5] = [4, 0, 1], Q_b = [1, 0, 0]; sum [5, 0, 1] -> a = 0.
    assert agent.begin_episode([idx(0, 2), idx(1)], epsilon=0.0) == 0
    # s': Q_a = [2, 0, 0.5], Q_b = [0, 4, 0]; sum [2, 4, 0.5] -> a' = 1.
    a_next = agent.step(np.array([1.0, -2.0]), [idx(1), idx(0)], alpha=0.5, epsilon=0.0)
    assert a_next == 1
    w = agent.weights
    # delta_a = 1 + 0.9 * Q_a(s', 1)=0 - Q_a(s, 0)=4 = -3; w_a[0, {0, 2}] += 0.5 * -3
    np.testing.assert_allclose(w["a"], [[-0.5, 2.0, 1.5], [0.0, 0.0, 0.0], [0.5, 0.5, 0.5]])
    # delta_b = -2 + 0.9 * Q_b(s', 1)=4 - Q_b(s, 0)=1 = 0.6; w_b[0, 1] += 0.5 * 0.6
    np.testing.assert_allclose(w["b"], [[0.0, 1.3], [4.0, 0.0], [0.0, 0.0]])

    # Terminal from (s', a'=1): target = r alone, no bootstrap.
    agent.end_episode(np.array([0.5, 1.0]), alpha=0.5)
    w = agent.weights
    # delta_a = 0.5 - w_a[1, 1]=0 -> w_a[1, 1] = 0.25
    np.testing.assert_allclose(w["a"], [[-0.5, 2.0, 1.5], [0.0, 0.25, 0.0], [0.5, 0.5, 0.5]])
    # delta_b = 1 - w_b[1, 0]=4 = -3 -> w_b[1, 0] = 4 - 1.5 = 2.5
    np.testing.assert_allclose(w["b"], [[0.0, 1.3], [2.5, 0.0], [0.0, 0.0]])


def test_gamma_scales_the_bootstrap():
    # One module, one always-on feature, 2 actions; w = [[1], [0]] -> always action 0.
    for gamma, expected in [(0.0, 1.0 + 0.5 * (0.0 - 1.0)), (0.5, 1.0 + 0.5 * (0.5 - 1.0))]:
        agent = ModularAgent(["m"], [1], 2, gamma=gamma, rng=np.random.default_rng(0))
        agent.set_weights("m", np.array([[1.0], [0.0]]))
        agent.begin_episode([idx(0)], 0.0)
        agent.step(np.array([0.0]), [idx(0)], alpha=0.5, epsilon=0.0)
        assert agent.weights["m"][0, 0] == pytest.approx(expected)


def test_next_action_is_chosen_before_the_update():
    # w = [[1.0], [0.9]]: a = 0. A big penalty would flip the greedy action to 1 if a'
    # were chosen after the update; Sarsa chooses a' first -> 0, and bootstraps on it.
    agent = ModularAgent(["m"], [1], 2, gamma=0.9, rng=np.random.default_rng(0))
    agent.set_weights("m", np.array([[1.0], [0.9]]))
    assert agent.begin_episode([idx(0)], 0.0) == 0
    assert agent.step(np.array([-10.0]), [idx(0)], alpha=0.5, epsilon=0.0) == 0
    # delta = -10 + 0.9 * 1.0 - 1.0 = -10.1 -> w[0, 0] = 1 - 5.05
    assert agent.weights["m"][0, 0] == pytest.approx(-4.05)
    assert agent.weights["m"][1, 0] == 0.9


def test_only_active_indices_of_the_taken_action_change():
    agent = two_module_agent()
    before = agent.weights
    a = agent.begin_episode([idx(1), EMPTY], 0.0)
    agent.end_episode(np.array([3.0, 7.0]), alpha=0.1)
    after = agent.weights
    changed = np.argwhere(after["a"] != before["a"])
    assert changed.tolist() == [[a, 1]]
    assert after["a"][a, 1] == pytest.approx(1.0 + 0.1 * (3.0 - 1.0))
    # Module b had no active features: its gradient is zero, nothing moves.
    np.testing.assert_array_equal(after["b"], before["b"])


def test_ties_are_broken_uniformly():
    # Weights all 1 and the same active features: all 3 actions tie.
    agent = two_module_agent(seed=1)
    n = 6000
    counts = np.bincount([agent.act([idx(0), idx(1)], 0.0) for _ in range(n)], minlength=3)
    assert stats.chisquare(counts).pvalue > 1e-3
    assert np.all(np.abs(counts / n - 1 / 3) < 0.03)

    # Two of three tie at the top: action 1 is never chosen, 0 and 2 about half each.
    agent.set_weights("a", np.array([[2.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]))
    counts = np.bincount([agent.act([idx(0), EMPTY], 0.0) for _ in range(n)], minlength=3)
    assert counts[1] == 0
    assert stats.chisquare(counts[[0, 2]]).pvalue > 1e-3


def test_epsilon_one_is_uniform_and_epsilon_zero_is_greedy():
    agent = two_module_agent(seed=2)
    agent.set_weights("a", np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [5.0, 5.0, 5.0]]))
    s = [idx(0, 1), idx(0)]  # Q = [1, 1, 11]: action 2 is the unique greedy action
    n = 6000
    counts = np.bincount([agent.act(s, 1.0) for _ in range(n)], minlength=3)
    assert stats.chisquare(counts).pvalue > 1e-3
    assert {agent.act(s, 0.0) for _ in range(200)} == {2}
    # epsilon 0.3: greedy with prob. 0.7 + 0.3/3 = 0.8
    frac = np.mean([agent.act(s, 0.3) == 2 for _ in range(n)])
    assert frac == pytest.approx(0.8, abs=0.02)


def test_module_without_features_does_not_pull():
    agent = two_module_agent()
    # b would strongly prefer action 2, a prefers action 0.
    agent.set_weights("a", np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    agent.set_weights("b", np.array([[0.0, 0.0], [0.0, 0.0], [100.0, 100.0]]))
    s = [idx(2), EMPTY]
    np.testing.assert_array_equal(agent.module_q(s)[1], [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(agent.q(s), [1.0, 0.0, 0.0])
    assert agent.act(s, 0.0) == 0
    assert agent.act([idx(2), idx(0)], 0.0) == 2  # with a feature, b wins


def test_learn_false_leaves_weights_untouched():
    agent = two_module_agent(seed=3)
    before = agent.weights
    rng = np.random.default_rng(0)
    agent.begin_episode([idx(0), idx(1)], 0.5)
    for _ in range(20):
        feats = [rng.choice(3, 2, replace=False), rng.choice(2, 1)]
        agent.step(rng.normal(size=2), feats, alpha=0.5, epsilon=0.5, learn=False)
    agent.end_episode(np.array([10.0, -10.0]), alpha=0.5, learn=False)
    for name in before:
        np.testing.assert_array_equal(agent.weights[name], before[name])


def test_act_does_not_touch_episode_state():
    agent = two_module_agent()
    agent.begin_episode([idx(0), idx(0)], 0.0)
    agent.act([idx(1), idx(1)], 0.0, rng=np.random.default_rng(5))
    counts_before = agent.episode_obey_counts()
    agent.act([idx(1), idx(1)], 0.0)
    assert agent.episode_obey_counts() == counts_before
    agent.end_episode(np.array([3.0, 3.0]), alpha=1.0)
    # The terminal update used s = begin_episode's features, not act()'s: index 0 moved
    # (w[a, 0] = 1 + 1.0 * (3 - 1) = 3).
    w = agent.weights
    assert np.sum(w["a"] != 1.0) == 1 and np.sum(w["a"][:, 0] == 3.0) == 1


def test_caller_may_reuse_feature_buffers():
    agent = ModularAgent(["m"], [3], 2, gamma=0.0, rng=np.random.default_rng(0))
    agent.set_weights("m", np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]))
    buf = idx(0)
    agent.begin_episode([buf], 0.0)  # a = 0 at s = {0}
    buf[0] = 2  # the runner overwrites its buffer with s'
    agent.step(np.array([0.0]), [buf], alpha=1.0, epsilon=0.0)
    # Update hit w[0, 0] (s), not w[0, 2] (s'): target 0 with gamma 0.
    np.testing.assert_array_equal(agent.weights["m"][0], [0.0, 1.0, 1.0])


def _drive(agent, rng, steps, episode_len=7):
    """Feed the agent a random two-module stream; return its actions."""
    actions = []
    t = 0
    while t < steps:
        if agent._features is None:
            actions.append(agent.begin_episode([rng.choice(3, 2, replace=False), idx()], 0.3))
        elif t % episode_len == 0:
            agent.end_episode(rng.normal(size=2), alpha=0.2)
        else:
            feats = [rng.choice(3, rng.integers(0, 3), replace=False), rng.choice(2, 1)]
            actions.append(agent.step(rng.normal(size=2), feats, alpha=0.2, epsilon=0.3))
        t += 1
    return actions


def test_state_dict_round_trip_continues_identically():
    agent = two_module_agent(seed=7)
    _drive(agent, np.random.default_rng(1), 40)  # stop mid-episode
    assert agent._features is not None
    state = pickle.loads(pickle.dumps(agent.state_dict()))
    # The snapshot is a copy: the original continuing must not change it.
    expected = _drive(agent, np.random.default_rng(2), 60)
    expected_w = agent.weights

    clone = two_module_agent(seed=999)  # different rng: load must restore it
    clone.load_state_dict(state)
    assert _drive(clone, np.random.default_rng(2), 60) == expected
    for name in expected_w:
        np.testing.assert_array_equal(clone.weights[name], expected_w[name])
    assert clone.episode_obey_counts() == agent.episode_obey_counts()


def test_load_state_dict_rejects_other_layouts():
    state = two_module_agent().state_dict()
    other = ModularAgent(["a", "b"], [3, 4], 3, gamma=0.9, rng=np.random.default_rng(0))
    with pytest.raises(QdError, match="checkpoint has modules"):
        other.load_state_dict(state)
    with pytest.raises(QdError, match="incomplete or corrupt"):
        two_module_agent().load_state_dict({"weights": {}})


def test_obey_rates_on_a_scripted_episode():
    # a: 3 features, bias at column 2, prefers action 0. b: no bias, prefers action 1.
    agent = two_module_agent(bias_index=[2, None])
    agent.set_weights("a", np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    agent.set_weights("b", np.array([[0.0, 0.0], [5.0, 5.0], [0.0, 0.0]]))
    # t0: a has signal (index 0), b has signal; sum [2, 5, 0] -> 1: a disobeyed, b obeyed
    assert agent.begin_episode([idx(0, 2), idx(0)], 0.0) == 1
    # t1: a sees only its bias -> no signal; b obeyed again
    assert agent.step(np.zeros(2), [idx(2), idx(1)], alpha=0.0, epsilon=0.0, learn=False) == 1
    # t2: b sees nothing -> no signal; a alone -> action 0: a obeyed
    assert agent.step(np.zeros(2), [idx(1), EMPTY], alpha=0.0, epsilon=0.0, learn=False) == 0
    agent.end_episode(np.zeros(2), alpha=0.0, learn=False)
    assert agent.episode_obey_rates() == {"a": 0.5, "b": 1.0}
    assert agent.episode_obey_counts() == {"a": (2, 1), "b": (2, 2)}

    # Reset at begin_episode; a module that never has signal gives NaN.
    agent.begin_episode([idx(2), idx(0)], 0.0)
    rates = agent.episode_obey_rates()
    assert np.isnan(rates["a"]) and rates["b"] == 1.0


def test_obey_counts_exploratory_choices():
    # With epsilon 1 the chosen action is random: a module with a unique greedy action
    # (of 3) is obeyed about 1/3 of the time.
    agent = two_module_agent(seed=4)
    agent.set_weights("a", np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    agent.begin_episode([idx(0), EMPTY], 1.0)
    for _ in range(2999):
        agent.step(np.zeros(2), [idx(0), EMPTY], alpha=0.0, epsilon=1.0, learn=False)
    rates = agent.episode_obey_rates()
    assert rates["a"] == pytest.approx(1 / 3, abs=0.03)
    assert np.isnan(rates["b"])


def test_single_module_agent_is_the_same_code():
    agent = ModularAgent.from_config(
        AgentConfig(gamma=0.5, init_weight=1.0), ["health"], [2], 2, rng=np.random.default_rng(0)
    )
    agent.set_weights("health", np.array([[2.0, 0.0], [1.0, 1.0]]))
    assert agent.begin_episode([idx(0)], 0.0) == 0  # Q = [2, 1]
    assert agent.step(np.array([1.0]), [idx(1)], alpha=0.5, epsilon=0.0) == 1  # Q = [0, 1]
    # delta = 1 + 0.5 * 1 - 2 = -0.5 -> w[0, 0] = 1.75
    np.testing.assert_allclose(agent.weights["health"], [[1.75, 0.0], [1.0, 1.0]])
    agent.end_episode(np.array([3.0]), alpha=0.5)  # w[1, 1] += 0.5 * (3 - 1)
    np.testing.assert_allclose(agent.weights["health"], [[1.75, 0.0], [1.0, 2.0]])
    assert set(agent.episode_obey_rates()) == {"health"}


def test_learns_a_chain_world():
    """5 states in a row, start at 0, actions 0 = left / 1 = right; reaching state 4
    ends the episode. Module 'goal' (one-hot state) gets +1 at the goal; module 'time'
    (a bias feature only) pays 0.01 per step. The greedy policy must go right."""
    n_states, goal = 5, 4
    agent = ModularAgent(
        ["goal", "time"],
        [n_states, 1],
        2,
        gamma=0.9,
        bias_index=[None, 0],
        rng=np.random.default_rng(0),
    )
    bias = idx(0)
    for _ in range(300):
        s = 0
        a = agent.begin_episode([idx(s), bias], 0.2)
        for _t in range(100):
            s = max(0, s - 1) if a == 0 else s + 1
            if s == goal:
                agent.end_episode(np.array([1.0, -0.01]), alpha=0.1)
                break
            a = agent.step(np.array([0.0, -0.01]), [idx(s), bias], alpha=0.1, epsilon=0.2)
        else:
            agent.end_episode(np.array([0.0, -0.01]), alpha=0.1)
    assert [agent.act([idx(s), bias], 0.0) for s in range(goal)] == [1, 1, 1, 1]


def test_set_weights_checks_shape_and_name():
    agent = two_module_agent()
    with pytest.raises(QdError, match=r"module 'a' have shape \(3, 4\), expected \(3, 3\)"):
        agent.set_weights("a", np.zeros((3, 4)))
    with pytest.raises(QdError, match="unknown module 'ammo'"):
        agent.set_weights("ammo", np.zeros((3, 3)))
    with pytest.raises(QdError, match="NaN"):
        agent.set_weights("a", np.full((3, 3), np.nan))
    w = np.zeros((3, 3))
    agent.set_weights("a", w)
    w[0, 0] = 5.0  # the agent keeps its own copy
    assert agent.weights["a"][0, 0] == 0.0


def test_constructor_and_features_errors():
    with pytest.raises(QdError, match="2 module names but 1 feature counts"):
        ModularAgent(["a", "b"], [3], 2, gamma=0.9, rng=np.random.default_rng(0))
    with pytest.raises(QdError, match="gamma"):
        ModularAgent(["a"], [3], 2, gamma=1.5, rng=np.random.default_rng(0))
    with pytest.raises(QdError, match="bias index 3"):
        ModularAgent(["a"], [3], 2, gamma=0.9, bias_index=[3], rng=np.random.default_rng(0))
    agent = two_module_agent()
    with pytest.raises(QdError, match="out of 0..2"):
        agent.begin_episode([idx(3), EMPTY], 0.0)
    with pytest.raises(QdError, match="repeated active index"):
        agent.begin_episode([idx(1, 1), EMPTY], 0.0)
    with pytest.raises(RuntimeError, match="before begin_episode"):
        agent.step(np.zeros(2), [idx(0), EMPTY], alpha=0.1, epsilon=0.0)
    with pytest.raises(QdError, match="features for 1 modules"):
        agent.begin_episode([idx(0)], 0.0)
    with pytest.raises(QdError, match="expected 2 module rewards"):
        agent.begin_episode([idx(0), EMPTY], 0.0)
        agent.step(np.zeros(3), [idx(0), EMPTY], alpha=0.1, epsilon=0.0)


def test_negative_bias_index_means_from_the_end():
    agent = ModularAgent(["a"], [3], 2, gamma=0.9, bias_index=[-1], rng=np.random.default_rng(0))
    assert agent.bias_index == (2,)


# ------------------------------------------------------------------ transfer_weights

SRC = np.array([[1.0, 2.0, 3.0, 9.0], [4.0, 5.0, 6.0, 8.0]])  # bias in the last column


def test_transfer_drops_the_bias_column():
    np.testing.assert_array_equal(transfer_weights(SRC, 3, 3, None), [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(transfer_weights(SRC, -1, 3, None), [[1, 2, 3], [4, 5, 6]])


def test_transfer_keeps_or_moves_the_bias_column():
    np.testing.assert_array_equal(transfer_weights(SRC, 3, 4, 3), SRC)
    np.testing.assert_array_equal(transfer_weights(SRC, 3, 4, 0), [[9, 1, 2, 3], [8, 4, 5, 6]])
    out = transfer_weights(SRC, 3, 4, 3)
    out[0, 0] = -1.0  # a new array, never a view of the source
    assert SRC[0, 0] == 1.0


def test_transfer_adds_a_bias_column_with_fill():
    grid = SRC[:, :3]
    np.testing.assert_array_equal(transfer_weights(grid, None, 4, 3), [[1, 2, 3, 0], [4, 5, 6, 0]])
    np.testing.assert_array_equal(
        transfer_weights(grid, None, 4, 1, fill=1.0), [[1, 1, 2, 3], [4, 1, 5, 6]]
    )
    np.testing.assert_array_equal(transfer_weights(grid, None, 3, None), grid)


def test_transfer_rejects_mismatched_grids():
    with pytest.raises(QdError, match="3 grid features .* expects 4"):
        transfer_weights(SRC, 3, 4, None)
    with pytest.raises(QdError, match="2-D"):
        transfer_weights(np.zeros(4), None, 4, None)


def test_transfer_then_set_weights_into_a_combined_agent():
    agent = ModularAgent(["ammo", "health"], [3, 2], 2, gamma=0.9, rng=np.random.default_rng(0))
    agent.set_weights("ammo", transfer_weights(SRC, 3, 3, None))
    np.testing.assert_array_equal(agent.weights["ammo"], [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(agent.weights["health"], np.ones((2, 2)))


# ------------------------------------------------- equivalence with a plain Algorithm 3


class _PlainAlgorithm3:
    """Thesis Algorithm 3 written as plainly as possible, as the reference for the
    optimised agent: Q_j(s, ·) = w_j[:, idx].sum(1); a = ε-greedy argmax of Σ_j Q_j
    with uniform tie breaks; every module learns with Sarsa on its own reward.

    Numerics follow the agent's: the gather is `take` (w[:, idx] is Fortran-ordered and
    sums in another order, a last-bit difference), modules are added in module order.
    """

    def __init__(self, sizes, n_actions, *, gamma, bias, normalize, seed):
        self.w = [np.full((n_actions, n), 1.0) for n in sizes]
        self.n_actions, self.gamma, self.bias, self.normalize = n_actions, gamma, bias, normalize
        self.rng = np.random.default_rng(seed)
        self.signal = [0] * len(sizes)
        self.obeyed = [0] * len(sizes)

    def choose(self, feats, eps):
        qs = [w.take(f, axis=1).sum(axis=1) for w, f in zip(self.w, feats, strict=True)]
        if eps > 0.0 and self.rng.random() < eps:
            a = int(self.rng.integers(self.n_actions))
        else:
            total = qs[0]
            for q in qs[1:]:
                total = total + q
            ties = np.flatnonzero(total == total.max())
            a = int(ties[0]) if len(ties) == 1 else int(ties[self.rng.integers(len(ties))])
        for j, (f, b, q) in enumerate(zip(feats, self.bias, qs, strict=True)):
            if len(f) > 1 or (len(f) == 1 and f[0] != b):
                self.signal[j] += 1
                self.obeyed[j] += bool(q[a] == q.max())
        return a, qs

    def update(self, s, a, r, target_q):
        for j, (w, f) in enumerate(zip(self.w, s, strict=True)):
            step = self.alpha / len(f) if self.normalize and len(f) > 1 else self.alpha
            target = r[j] if target_q is None else r[j] + self.gamma * target_q[j]
            w[a, f] += step * (target - w[a, f].sum())


@pytest.mark.parametrize("normalize", [False, True])
@pytest.mark.parametrize("bias", [None, [11, None, 0, None]])
def test_agent_matches_a_plain_algorithm_3_exactly(normalize, bias):
    sizes, n_actions = [12, 7, 20, 40], 6
    rng = np.random.default_rng(11)
    agent = ModularAgent(
        [f"m{j}" for j in range(4)],
        sizes,
        n_actions,
        gamma=0.9,
        bias_index=bias,
        normalize_alpha=normalize,
        rng=np.random.default_rng(3),
    )
    ref = _PlainAlgorithm3(
        sizes, n_actions, gamma=0.9, bias=bias or [None] * 4, normalize=normalize, seed=3
    )

    def features():
        # 0..4 active features for the small modules (most steps see little), 0..12
        # for the big one (the exploration module has 9-10): every code path runs.
        out = []
        for j, n in enumerate(sizes):
            k = int(rng.integers(0, 13 if j == 3 else 5))
            f = np.sort(rng.choice(n, min(k, n), replace=False)).astype(np.int64)
            if bias and bias[j] is not None and rng.random() < 0.7:
                f = np.union1d(f, [bias[j]]).astype(np.int64)
            out.append(f)
        return out

    def rewards():
        # Discrete rewards (living penalty, pickups) keep exact Q ties around; a few
        # continuous ones make every summation-order slip visible.
        r = rng.choice([0.0, -0.01, 1.0, -0.5], size=4)
        return r + (rng.normal(size=4) if rng.random() < 0.2 else 0.0)

    actions, ref_actions = [], []
    for episode in range(30):
        s = features()
        eps = 0.3 if episode % 3 else 0.0
        a = agent.begin_episode(s, eps)
        ref.signal, ref.obeyed = [0] * 4, [0] * 4
        ra, _ = ref.choose(s, eps)
        actions.append(a)
        ref_actions.append(ra)
        for _t in range(int(rng.integers(1, 40))):
            r, s2 = rewards(), features()
            ref.alpha = agent_alpha = 0.5 / (1 + episode)
            a = agent.step(r, s2, alpha=agent_alpha, epsilon=eps)
            ra2, q2 = ref.choose(s2, eps)
            ref.update(s, ra, r, [q[ra2] for q in q2])
            actions.append(a)
            ref_actions.append(ra2)
            s, ra = s2, ra2
        r = rewards()
        agent.end_episode(r, alpha=0.1)
        ref.alpha = 0.1
        ref.update(s, ra, r, None)
        assert agent.episode_obey_counts() == {
            f"m{j}": (ref.signal[j], ref.obeyed[j]) for j in range(4)
        }
        assert actions == ref_actions
    assert len(set(actions)) == n_actions
    for j, w in enumerate(ref.w):
        # Bit-identical, not just close: same additions in the same order.
        np.testing.assert_array_equal(agent.weights[f"m{j}"], w)
        assert not np.all(w == 1.0)


def test_episode_returns_sum_every_step_and_the_ending_in_step_order():
    agent = ModularAgent(["a", "b"], [3, 2], 2, gamma=0.9, rng=np.random.default_rng(0))
    x = [np.array([0, 2]), np.array([1])]
    agent.begin_episode(x, 0.5)
    steps = [[0.1, -0.001], [0.2, 1e-17], [1e17, 3.0]]
    for r in steps[:-1]:
        agent.step(r, x, alpha=0.1, epsilon=0.5)
    agent.end_episode(steps[-1], alpha=0.1, learn=False)
    expected = [0.0, 0.0]
    for r in steps:
        expected = [t + v for t, v in zip(expected, r, strict=True)]
    assert agent.episode_returns() == expected  # exactly: the same additions, same order
    agent.begin_episode(x, 0.5)
    assert agent.episode_returns() == [0.0, 0.0]
