"""The arbitrators (agent.arbitrator): action choice and TD update by hand on tiny feature
sets, each against a plain restatement, checkpoints, weights files and the config key."""

from __future__ import annotations

import tomllib
import zipfile
from dataclasses import replace
from functools import reduce
from operator import add
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from same_run import assert_same_run
from thesis_names import MODULE_NAMES
from typer.testing import CliRunner

from qdcli.agent import arbitrators
from qdcli.agent.arbitrators import ARBITRATORS as REGISTRY
from qdcli.agent.build import build_agent, frozen_agent, weights_file_agent, write_final_weights
from qdcli.agent.modular_agent import ModularAgent
from qdcli.agent.modules import build_modules
from qdcli.agent.weights import (
    ModuleWeights,
    load_init_weights,
    load_weights,
    module_fingerprint,
    save_weights,
)
from qdcli.cli.app import app
from qdcli.config import Priority, config_to_dict, load_config, override
from qdcli.errors import QdError
from qdcli.observation import VARIABLES
from qdcli.run.folder.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from qdcli.run.folder.logs import read_run

QUICK = "experiments/quick.toml"


def idx(*i):
    return np.array(i, dtype=np.int64)


EMPTY = idx()


def agent(arbitrator, w_a, w_b, *, normalize=False, seed=0):
    """Module a: 3 features, module b: 2 features, 3 actions, gamma 0.9, given weights."""
    ag = ModularAgent(
        ["a", "b"],
        [3, 2],
        3,
        gamma=0.9,
        normalize_alpha=normalize,
        rng=np.random.default_rng(seed),
        arbitrator=arbitrator,
    )
    ag.set_weights("a", np.array(w_a, dtype=float))
    ag.set_weights("b", np.array(w_b, dtype=float))
    return ag


# The hand example of tests/test_agent.py: in s (a: {0, 2}, b: {1}) Q_a = [4, 0, 1],
# Q_b = [1, 0, 0], sum [5, 0, 1]; in s' (a: {1}, b: {0}) Q_a = [2, 0, 0.5],
# Q_b = [0, 4, 0], sum [2, 4, 0.5]. Rewards r = (1, -2).
W_A = [[1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [0.5, 0.5, 0.5]]
W_B = [[0.0, 1.0], [4.0, 0.0], [0.0, 0.0]]
S, S2, R = [idx(0, 2), idx(1)], [idx(1), idx(0)], np.array([1.0, -2.0])


ARBITRATORS = tuple(REGISTRY)


def test_the_registry_rows_name_themselves_and_their_source():
    assert ARBITRATORS == (
        "q_decomposition", "modular_q", "top_q", "monolithic", "w_learning", "arbi_q"
    )  # fmt: skip
    assert all(arbitrators.rules(n).name == n and arbitrators.rules(n).source for n in REGISTRY)
    with pytest.raises(QdError, match="unknown arbitrator 'greedy'"):
        arbitrators.rules("greedy")


def test_an_arbitrator_the_registry_lacks_is_refused_before_a_run_starts(tmp_path):
    result = CliRunner().invoke(
        app, ["train", "--steps", "10", "--dry-run", "--results", str(tmp_path),
              "--set", "agent.arbitrator=greedy"],
    )  # fmt: skip
    assert result.exit_code == 2
    assert "unknown arbitrator 'greedy'" in result.output


def top_q_candidates(qs, features, n_actions: int) -> list[int]:
    """The actions top_q may take in s (agent/arbitrators.py's definition), ascending: the
    reference the kernels' top_q is checked against. qs: per module Q_j(s, ·) as lists;
    features: per module its active indices in s."""
    competing = [q for q, f in zip(qs, features, strict=True) if len(f)]
    if not competing:
        return list(range(n_actions))
    best = max(max(q) for q in competing)
    return sorted({a for q in competing for a, v in enumerate(q) if v == best})


# --------------------------------------------------------------------- action choice


def test_top_q_candidates_by_hand():
    # Module b's Q_b(s, 1) = 5 is the highest value of any module: action 1, although
    # the sum [5, 5, 1] ties actions 0 and 1.
    assert top_q_candidates([[4, 0, 1], [1, 5, 0]], [idx(0), idx(1)], 3) == [1]
    # Two winners with the same value: the greedy actions of both, ascending.
    assert top_q_candidates([[3, 0, 0], [0, 0, 3]], [idx(0), idx(1)], 3) == [0, 2]
    # A winner's own ties all count.
    assert top_q_candidates([[2, 2, 0], [1, 0, 0]], [idx(0), idx(1)], 3) == [0, 1]
    # A module without active features does not compete (its zeros are no estimate)...
    assert top_q_candidates([[-1, -3, -2], [0, 0, 0]], [idx(0), EMPTY], 3) == [0]
    # ...and with none competing every action is a candidate.
    assert top_q_candidates([[0, 0, 0], [0, 0, 0]], [EMPTY, EMPTY], 3) == [0, 1, 2]


def test_top_q_acts_by_the_top_module_not_the_sum():
    # s': Q_a = [3, 0, 2.5], Q_b = [0, 2, 2]: sum [3, 2, 4.5] -> 2; top: Q_a(s', 0) = 3 -> 0.
    w_a, w_b = [[1, 3, 3], [0, 0, 0], [0.5, 2.5, 0.5]], [[0, 1], [2, 0], [2, 0]]
    assert agent("q_decomposition", w_a, w_b).act(S2, 0.0) == 2
    assert agent("top_q", w_a, w_b).act(S2, 0.0) == 0
    # Tied winners: both greedy actions, drawn uniformly.
    tied = agent("top_q", [[3, 0, 0], [0, 0, 0], [0, 0, 0]], [[0, 0], [0, 0], [3, 0]])
    picks = [tied.act([idx(0), idx(0)], 0.0) for _ in range(400)]
    assert set(picks) == {0, 2} and 150 < picks.count(0) < 250


@pytest.mark.parametrize("arbitrator", ["q_decomposition", "modular_q", "monolithic"])
def test_the_sum_arbitrators_act_alike(arbitrator):
    # Acting is the argmax of the sum for all three: s -> 0, s' -> 1.
    ag = agent(arbitrator, W_A, W_B)
    assert ag.act(S, 0.0) == 0 and ag.act(S2, 0.0) == 1


# ------------------------------------------------------------------------ TD updates


def test_modular_q_bootstraps_on_each_modules_own_greedy_action():
    ag = agent("modular_q", W_A, W_B)
    assert ag.begin_episode(S, 0.0) == 0
    assert ag.step(R, S2, alpha=0.5, epsilon=0.0) == 1  # the sum still picks a' = 1
    w = ag.weights
    # delta_a = 1 + 0.9 max(Q_a(s')) = 0.9 * 2 - Q_a(s, 0) = 4 = -1.2 (Sarsa: -3, on a' = 1)
    np.testing.assert_allclose(w["a"], [[0.4, 2.0, 2.4], [0, 0, 0], [0.5, 0.5, 0.5]])
    # delta_b = -2 + 0.9 * max(Q_b(s')) = 4 - 1 = 0.6 (b's greedy action is a' itself)
    np.testing.assert_allclose(w["b"], [[0.0, 1.3], [4.0, 0.0], [0.0, 0.0]])
    # Terminal: the target is r_j alone, as for Sarsa.
    ag.end_episode(np.array([0.0, 1.0]), alpha=0.5)  # s = s' (a: {1}, b: {0}), a = 1
    # Q_a(s, 1) = 0 -> += 0.5 * (0 - 0); Q_b(s, 1) = 4 -> += 0.5 * (1 - 4)
    np.testing.assert_allclose(ag.weights["b"], [[0.0, 1.3], [2.5, 0.0], [0.0, 0.0]])


def test_top_q_bootstraps_on_the_action_it_takes():
    w_a, w_b = [[1, 3, 3], [0, 0, 0], [0.5, 2.5, 0.5]], [[0, 1], [2, 0], [2, 0]]
    ag = agent("top_q", w_a, w_b)
    assert ag.begin_episode(S, 0.0) == 0  # Q_a(s, 0) = 4 is the top value
    assert ag.step(R, S2, alpha=0.5, epsilon=0.0) == 0  # Q_a(s', 0) = 3 tops Q_b's 2
    w = ag.weights
    # delta_a = 1 + 0.9 * Q_a(s', 0) = 3 - 4 = -0.3; w_a[0, {0, 2}] += 0.5 * -0.3
    np.testing.assert_allclose(w["a"], [[0.85, 3, 2.85], [0, 0, 0], [0.5, 2.5, 0.5]])
    # delta_b = -2 + 0.9 * Q_b(s', 0) = 0 - Q_b(s, 0) = 1 = -3; w_b[0, 1] += 0.5 * -3
    np.testing.assert_allclose(w["b"], [[0, -0.5], [2, 0], [2, 0]])


@pytest.mark.parametrize(("normalize", "step"), [(False, 0.5), (True, 0.5 / 3)])
def test_monolithic_is_one_td_error_on_the_summed_reward(normalize, step):
    ag = agent("monolithic", W_A, W_B, normalize=normalize)
    assert ag.begin_episode(S, 0.0) == 0
    assert ag.step(R, S2, alpha=0.5, epsilon=0.0) == 1
    # delta = (1 - 2) + 0.9 * Q(s', 1) = 0 + 4 - Q(s, 0) = 4 + 1 = -2.4, on all three
    # active features (normalized: alpha / 3 active features).
    d = step * -2.4
    w = ag.weights
    np.testing.assert_allclose(w["a"], [[1 + d, 2, 3 + d], [0, 0, 0], [0.5, 0.5, 0.5]])
    np.testing.assert_allclose(w["b"], [[0, 1 + d], [4, 0], [0, 0]])
    # Terminal: target = the summed reward; s = (a: {1}, b: {0}), a = 1, Q = 0 + 4.
    ag.end_episode(np.array([3.0, 1.0]), alpha=0.5)
    d2 = (0.5 / 2 if normalize else 0.5) * (4.0 - 4.0)
    np.testing.assert_allclose(ag.weights["b"][1], [4 + d2, 0])
    ag.begin_episode(S2, 0.0)
    ag.end_episode(np.array([1.0, 1.0]), alpha=0.5)  # target 2, Q(s', 1) = 4
    d3 = (0.5 / 2 if normalize else 0.5) * (2.0 - 4.0)
    np.testing.assert_allclose(ag.weights["a"][1], [0, d3, 0])
    np.testing.assert_allclose(ag.weights["b"][1], [4 + d3, 0])


def test_monolithic_has_no_obey_rates():
    ag = agent("monolithic", W_A, W_B)
    ag.begin_episode(S, 0.0)
    ag.step(R, S2, alpha=0.5, epsilon=0.0)
    assert all(np.isnan(v) for v in ag.episode_obey_rates().values())
    assert ag.episode_obey_counts() == {"a": (0, 0), "b": (0, 0)}
    top = agent("top_q", W_A, W_B)
    top.begin_episode(S, 0.0)
    assert top.episode_obey_counts() == {"a": (1, 1), "b": (1, 1)}  # both favour action 0


# ------------------------------------------- every arbitrator against a plain version


class _Plain:
    """Each arbitrator written out plainly from qdcli.agent.arbitrators' docstring.
    monolithic holds ONE weight matrix over the concatenated features; its Q adds the
    modules' blocks in module order, as documented (that order is part of the numerics).
    w_learning: a W row u_j per module; arbi_q: ONE arbiter matrix V (module to obey x
    the concatenated features) and the module obeyed in s. `p`: the priority factors of
    the state being chosen in (None: no priorities)."""

    def __init__(self, sizes, n_actions, arbitrator, *, normalize, seed):
        self.kind = arbitrator
        self.sizes, self.n_actions, self.normalize, self.gamma = sizes, n_actions, normalize, 0.9
        self.offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        if arbitrator == "monolithic":
            self.W = np.full((n_actions, sum(sizes)), 1.0)
        else:
            self.w = [np.full((n_actions, n), 1.0) for n in sizes]
        self.u = [np.zeros(n) for n in sizes]  # w_learning: W_j(s) = u_j . x_j(s), from 0
        self.V = np.full((len(sizes), sum(sizes)), 1.0)  # arbi_q: from init_weight
        self.j = self.j_next = None  # arbi_q: the module obeyed in s, in s'
        self.rng = np.random.default_rng(seed)
        self.p = None

    def q_arb(self, feats, j):
        """Q_arb(s, j), block by block in module order."""
        blocks = [self.V[j, f + o].sum() for f, o in zip(feats, self.offsets, strict=True)
                  if len(f)]  # fmt: skip
        return reduce(add, blocks, 0.0)

    def weigh(self, j, x):
        return x if self.p is None else self.p[j] * x

    def module_q(self, feats):
        if self.kind == "monolithic":
            return [
                self.W.take(f + o, axis=1).sum(axis=1)
                for f, o in zip(feats, self.offsets, strict=True)
            ]
        return [w.take(f, axis=1).sum(axis=1) for w, f in zip(self.w, feats, strict=True)]

    def draw(self, cands):
        return cands[0] if len(cands) == 1 else cands[int(self.rng.integers(len(cands)))]

    def choose(self, feats, eps):
        qs = self.module_q(feats)
        if self.kind == "arbi_q":
            self.arb_next = [self.q_arb(feats, j) for j in range(len(self.sizes))]
            if eps > 0.0 and self.rng.random() < eps:
                self.j_next = int(self.rng.integers(len(self.sizes)))
            else:
                values = [self.weigh(j, v) for j, v in enumerate(self.arb_next)]
                self.j_next = self.draw([j for j, v in enumerate(values) if v == max(values)])
            q = qs[self.j_next]
            return self.draw([int(a) for a in np.flatnonzero(q == q.max())]), qs
        if eps > 0.0 and self.rng.random() < eps:
            return int(self.rng.integers(self.n_actions)), qs
        competing = [j for j, f in enumerate(feats) if len(f)]
        if self.kind in ("top_q", "w_learning") and not competing:
            cands = list(range(self.n_actions))
        elif self.kind == "top_q":
            m = max(max(self.weigh(j, qs[j])) for j in competing)
            cands = sorted({int(a) for j in competing
                            for a in np.flatnonzero(self.weigh(j, qs[j]) == m)})  # fmt: skip
        elif self.kind == "w_learning":
            ws = {j: self.weigh(j, self.u[j][feats[j]].sum()) for j in competing}
            winners = [j for j in competing if ws[j] == max(ws.values())]
            cands = sorted({int(a) for j in winners for a in np.flatnonzero(qs[j] == qs[j].max())})
        else:
            total = reduce(add, [self.weigh(j, q) for j, q in enumerate(qs)])
            cands = [int(a) for a in np.flatnonzero(total == total.max())]
        return self.draw(cands), qs

    def update(self, s, a, r, q_next, a_next):
        """q_next: Q_j(s', ·) per module, None at a terminal."""
        if self.kind == "monolithic":
            cols = np.concatenate([f + o for f, o in zip(s, self.offsets, strict=True)]).astype(
                np.intp
            )
            if not len(cols):
                return
            q = reduce(
                add,
                [self.W[a, f + o].sum() for f, o in zip(s, self.offsets, strict=True) if len(f)],
            )
            target = reduce(add, [float(x) for x in r])
            if q_next is not None:
                target += self.gamma * reduce(add, [float(qn[a_next]) for qn in q_next])
            step = self.alpha / len(cols) if self.normalize and len(cols) > 1 else self.alpha
            self.W[a, cols] += step * (target - q)
            return
        if self.kind == "arbi_q":  # Sarsa(0) over the arbiter's own choices, summed reward
            cols = np.concatenate([f + o for f, o in zip(s, self.offsets, strict=True)]).astype(
                np.intp
            )
            if len(cols):
                target = reduce(add, [float(x) for x in r])
                if q_next is not None:
                    target += self.gamma * self.arb_next[self.j_next]
                step = self.alpha / len(cols) if self.normalize and len(cols) > 1 else self.alpha
                self.V[self.j, cols] += step * (target - self.q_arb(s, self.j))
            self.j = self.j_next
        for j, (w, f) in enumerate(zip(self.w, s, strict=True)):
            if not len(f):
                continue
            if q_next is None:
                target = r[j]
            elif self.kind in ("modular_q", "w_learning", "arbi_q"):
                target = r[j] + self.gamma * q_next[j].max()
            else:
                target = r[j] + self.gamma * q_next[j][a_next]
            step = self.alpha / len(f) if self.normalize and len(f) > 1 else self.alpha
            q_s = w.take(f, axis=1).sum(axis=1)
            if self.kind == "w_learning" and q_s[a] < q_s.max():  # j lost: its W moves
                self.u[j][f] += step * ((q_s.max() - target) - self.u[j][f].sum())
            w[a, f] += step * (target - w[a, f].sum())

    def weights(self, j):
        if self.kind == "monolithic":
            o = self.offsets[j]
            return self.W[:, o : o + self.sizes[j]]
        return self.w[j]


# Priorities of the plain test: m0 by health, m2 by shells (observation.VARIABLES order).
PRIORITIES = (
    Priority("m0", "health", ((0.0, 3.0), (40.0, 2.0), (60.0, 1.0))),
    Priority("m2", "shells", ((0.0, 0.0), (20.0, 1.5))),
)


@pytest.mark.parametrize("prioritized", [False, True])
@pytest.mark.parametrize("normalize", [False, True])
@pytest.mark.parametrize("arbitrator", ARBITRATORS)
def test_each_arbitrator_matches_its_plain_version_exactly(arbitrator, normalize, prioritized):
    sizes, n_actions = [12, 7, 20, 40], 6
    rng = np.random.default_rng(5)
    ag = ModularAgent(
        [f"m{j}" for j in range(4)],
        sizes,
        n_actions,
        gamma=0.9,
        normalize_alpha=normalize,
        rng=np.random.default_rng(3),
        arbitrator=arbitrator,
        priorities=PRIORITIES if prioritized else (),
    )
    ref = _Plain(sizes, n_actions, arbitrator, normalize=normalize, seed=3)

    def variables():
        """Game variables (health 0..100, shells 0..30); the plain factors from np.interp."""
        v = np.zeros(len(VARIABLES))
        v[0], v[2] = rng.choice([rng.uniform(0, 100), 40.0, 60.0]), rng.integers(0, 30)
        if prioritized:
            xs, fs = zip(*PRIORITIES[0].at, strict=True)
            xs2, fs2 = zip(*PRIORITIES[1].at, strict=True)
            ref.p = [np.interp(v[0], xs, fs), 1.0, np.interp(v[2], xs2, fs2), 1.0]
        return v

    def features():
        out = []
        for j, n in enumerate(sizes):
            k = int(rng.integers(0, 13 if j == 3 else 5))
            out.append(np.sort(rng.choice(n, min(k, n), replace=False)).astype(np.int64))
        return out

    def rewards():
        r = rng.choice([0.0, -0.01, 1.0, -0.5], size=4)
        return r + (rng.normal(size=4) if rng.random() < 0.2 else 0.0)

    actions, ref_actions = [], []
    for episode in range(30):
        s = features()
        eps = 0.3 if episode % 3 else 0.0
        actions.append(ag.begin_episode(s, eps, variables=variables()))
        ra, _ = ref.choose(s, eps)
        ref.j = ref.j_next
        ref_actions.append(ra)
        for _t in range(int(rng.integers(1, 40))):
            r, s2 = rewards(), features()
            ref.alpha = alpha = 0.5 / (1 + episode)
            actions.append(ag.step(r, s2, alpha=alpha, epsilon=eps, variables=variables()))
            ra2, q2 = ref.choose(s2, eps)
            ref.update(s, ra, r, q2, ra2)
            ref_actions.append(ra2)
            s, ra = s2, ra2
        r = rewards()
        ag.end_episode(r, alpha=0.1)
        ref.alpha = 0.1
        ref.update(s, ra, r, None, None)
        assert actions == ref_actions
    assert len(set(actions)) == n_actions
    for j in range(4):
        # Bit-identical: the same additions in the same order.
        np.testing.assert_array_equal(ag.weights[f"m{j}"], ref.weights(j))
        assert not np.all(ref.weights(j) == 1.0)
    extra = ag.arbitration_weights
    if arbitrator == "w_learning":
        for j in range(4):
            np.testing.assert_array_equal(extra[f"m{j}"], ref.u[j][None])
            assert np.any(ref.u[j] != 0.0)
    elif arbitrator == "arbi_q":
        for j in range(4):
            o = ref.offsets[j]
            np.testing.assert_array_equal(extra[f"m{j}"], ref.V[:, o : o + sizes[j]])
        assert np.all((ref.V != 1.0).any(axis=1))  # every "obey j" row has moved
    else:
        assert extra == {}


@pytest.mark.parametrize("arbitrator", ["top_q", "monolithic"])
def test_with_one_module_top_q_and_monolithic_are_q_decomposition(arbitrator):
    """Pretraining (one module per agent) is the same for every arbitrator but modular_q."""
    rng = np.random.default_rng(2)
    agents = [
        ModularAgent(
            ["m"],
            [9],
            4,
            gamma=0.9,
            normalize_alpha=True,
            bias_index=[8],
            rng=np.random.default_rng(1),
            arbitrator=name,
        )  # fmt: skip
        for name in ("q_decomposition", arbitrator)
    ]
    for _episode in range(20):
        s = [np.union1d(rng.choice(8, int(rng.integers(0, 6)), replace=False), [8])]
        assert len({ag.begin_episode(s, 0.2) for ag in agents}) == 1
        for _t in range(30):
            r, s = rng.choice([0.0, 1.0, -0.2], size=1), [np.sort(rng.choice(9, 3, False))]
            assert len({ag.step(r, s, alpha=0.3, epsilon=0.2) for ag in agents}) == 1
        for ag in agents:
            ag.end_episode(np.array([1.0]), alpha=0.3)
    np.testing.assert_array_equal(agents[0].weights["m"], agents[1].weights["m"])


# ------------------------------------------------------------------------ checkpoints


@pytest.mark.parametrize("arbitrator", ARBITRATORS)
def test_state_dict_round_trip_continues_identically(arbitrator):
    def play(ag, rng, steps):
        out = []
        for _ in range(steps):
            s = [np.sort(rng.choice(3, int(rng.integers(0, 3)), False)), rng.choice(2, 1)]
            out.append(ag.step(rng.normal(size=2), s, alpha=0.3, epsilon=0.3))
        return out

    a = agent(arbitrator, W_A, W_B, seed=4)
    a.begin_episode(S, 0.3)
    play(a, np.random.default_rng(0), 20)
    state = a.state_dict()
    b = agent(arbitrator, np.ones((3, 3)), np.ones((3, 2)), seed=99)
    b.load_state_dict(state)
    assert play(a, np.random.default_rng(1), 50) == play(b, np.random.default_rng(1), 50)
    np.testing.assert_array_equal(a.weights["a"], b.weights["a"])
    other = next(n for n in ARBITRATORS if n != arbitrator)
    with pytest.raises(QdError, match=f"made by arbitrator '{arbitrator}'"):
        agent(other, W_A, W_B).load_state_dict(state)


# --------------------------------------------------------------- config and weights


def test_the_config_key_is_validated_and_round_trips():
    cfg = load_config(QUICK)
    assert cfg.agent.arbitrator == "q_decomposition"
    assert override(cfg, {"agent.arbitrator": "top_q"}).agent.arbitrator == "top_q"
    # The config checks a name; the registry (agent/arbitrators.py) knows the names,
    # and the plan asks it before anything runs (test above).
    assert override(cfg, {"agent.arbitrator": "sum"}).agent.arbitrator == "sum"
    with pytest.raises(QdError, match="agent.arbitrator: 'Sum!' is not a name"):
        override(cfg, {"agent.arbitrator": "Sum!"})
    with pytest.raises(QdError, match="agent.arbitrator: must be a string"):
        override(cfg, {"agent.arbitrator": 1})


def test_joint_weights_load_only_into_a_monolithic_agent(tmp_path):
    cfg = load_config(QUICK)
    actions = cfg.game.actions
    modules = build_modules(cfg.modules, MODULE_NAMES, cfg.game.fov, bias=False)
    entries = [
        ModuleWeights(
            m.name,
            np.full((len(actions), m.n_features), float(j)),
            False,
            module_fingerprint(actions, cfg.modules[m.name]),
        )
        for j, m in enumerate(modules)
    ]
    per_module, joint = tmp_path / "per_module.npz", tmp_path / "joint.npz"
    save_weights(per_module, actions, entries)
    save_weights(joint, actions, entries, joint=True)
    assert not load_weights(per_module).joint and load_weights(joint).joint
    mono = override(cfg, {"agent.arbitrator": "monolithic"})
    # A monolithic agent starts from either: per-module values add up to one Q.
    for path in (per_module, joint):
        ws = load_init_weights(path, mono, modules)
        assert [float(w[0, 0]) for w in ws] == [0.0, 1.0, 2.0, 3.0, 4.0]
    for name in ("q_decomposition", "modular_q", "top_q"):
        other = override(cfg, {"agent.arbitrator": name})
        load_init_weights(per_module, other, modules)
        with pytest.raises(QdError, match=f"weights of a monolithic agent.*has '{name}'"):
            load_init_weights(joint, other, modules)


# ------------------------------------------------------- runs with the real engine


def _arbitrator_config(tmp_path, arbitrator):
    path = tmp_path / f"{arbitrator}.toml"
    quick = Path(QUICK).resolve()
    path.write_text(f'base = "{quick}"\n[agent]\narbitrator = "{arbitrator}"\n')
    return path


def _qd(*args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.output


TINY = ("--seeds", "1", "--steps", "300", "--eval-every", "0", "--eval-episodes", "1")


@pytest.mark.engine
@pytest.mark.parametrize("arbitrator", ARBITRATORS)
def test_a_train_run_of_each_arbitrator_is_deterministic(tmp_path, arbitrator):
    config = _arbitrator_config(tmp_path, arbitrator)
    for name in ("one", "two"):
        code, out = _qd("train", "--config", config, "--results", tmp_path, "--name", name, *TINY,
                        "--workers", "1")  # fmt: skip
        assert code == 0, out
    assert_same_run(tmp_path / "one", tmp_path / "two")
    assert f'arbitrator = "{arbitrator}"' in (tmp_path / "one" / "run.toml").read_text()
    eps = read_run(tmp_path / "one", "episodes")
    obey = eps[[f"obey_{m}" for m in MODULE_NAMES]].to_numpy()
    # Same schema for all; only the monolithic learner has nobody to obey.
    assert np.isnan(obey).all() == (arbitrator == "monolithic")
    weights = tmp_path / "one" / "seed=0" / "weights.npz"
    assert load_weights(weights).joint == (arbitrator == "monolithic")
    if arbitrator == "monolithic":
        # Its weights are one Q: a per-module agent may not play them...
        code, out = _qd("evaluate", "--weights", tmp_path / "one", "--config", QUICK,
                        "--episodes", "1", "--results", tmp_path, "--name", "ev")  # fmt: skip
        assert code == 2 and "weights of a monolithic agent" in out
        assert not (tmp_path / "ev").exists()
        # ...and the weights figure says what its panels are.
        code, out = _qd("plot", "--weights", weights, "--out", tmp_path / "fig")
        assert code == 0, out
        assert len(list((tmp_path / "fig").glob("weights-one-seed0-*.png"))) == 5


def test_summary_ranks_runs_by_mean_probability_of_improvement(tmp_path):
    from test_summary import make_run

    from qdcli.analysis import summary

    runs = [
        make_run(tmp_path, "a", "train", [100, 200, 300]),
        make_run(tmp_path, "b", "train", [10, 20, 30]),
        make_run(tmp_path, "c", "train", [150, 160, 170]),
    ]
    toml = runs[2] / "run.toml"
    top_q = config_to_dict(override(load_config(QUICK), {"agent.arbitrator": "top_q"}))
    toml.write_text(tomli_w.dumps({**tomllib.loads(toml.read_text()), "config": top_q}))
    rows, pairs = summary.summarize(runs, n_boot=50)
    # P(a > b) = 1, P(a > c) = 6/9 (100 loses to all three of c), P(b > c) = 0.
    assert rows["p_beats_others"].tolist() == pytest.approx([(1 + 6 / 9) / 2, 0.0, (3 / 9 + 1) / 2])
    assert rows["rank"].tolist() == [1, 3, 2]
    assert rows["agent"].tolist() == ["q_decomposition", "q_decomposition", "top_q"]
    md = summary.render_markdown(rows, pairs)
    assert "| top_q | 0.67 | 2 |" in md


@pytest.mark.engine
def test_the_arbitrators_grid_runs_end_to_end_and_ranks_them_all(tmp_path):
    """experiments/arbitrators.toml at a tiny scale: 1 seed, 200 steps, 100-step episodes."""
    from qdcli.analysis import summary

    grid = Path(__file__).resolve().parent.parent / "experiments" / "arbitrators.toml"
    timeouts = "".join(f"[maps.{m}]\ntimeout = 300\n" for m in load_config(QUICK).maps)
    path = tmp_path / "tiny.toml"
    path.write_text(f'base = "{grid}"\ncheckpoint_every = 100\n{timeouts}')
    code, out = _qd("experiment", "run", path, "--results", tmp_path, "--seeds", "1",
                    "--steps", "200", "--eval-every", "0", "--eval-episodes", "1",
                    "--episodes", "1", "--workers", "1")  # fmt: skip
    assert code == 0, out
    root = tmp_path / "arbitrators"
    runs = [f"{m}-{a}" for m in ("train", "finetune") for a in ARBITRATORS]
    rows, pairs = summary.summarize([root / r for r in [*runs, "pretrained_only"]], n_boot=50)
    assert rows["agent"].tolist() == [*ARBITRATORS, *ARBITRATORS, "q_decomposition"]
    n = len(runs) + 1
    assert rows["rank"].between(1, n).all() and len(pairs) == n * (n - 1) // 2
    for run in runs:  # each run really used its arbitrator
        file = load_weights(root / run / "seed=0" / "weights.npz")
        assert file.joint == run.endswith("monolithic"), run
        learned = run.split("-")[1] if run.endswith(LEARNED) else None
        assert file.arbitrator == learned, run
        obey = read_run(root / run, "episodes")[[f"obey_{m}" for m in MODULE_NAMES]]
        assert obey.isna().all().all() == run.endswith("monolithic"), run
    assert not load_weights(root / "pretrain" / "seed=0" / "weights.npz").joint
    text = (root / "summary.md").read_text()
    assert "| monolithic |" in text and "P(> others)" in text


def test_a_new_arbitrator_is_a_registry_row(monkeypatch):
    """docs/extending.md, recipe 2: a row combining existing rules needs no other edit.
    Top-Q acting with modular Q-learning's bootstrap: acts as top_q, learns as modular_q."""
    row = arbitrators.Arbitrator(
        "top_modular_q", acts_by_top=True, bootstraps_on_own_greedy=True, joint_td=False,
        obey_rates=True, weights="Q_j of module j's own greedy policy",
        source="Humphrys 1996 (Top-Q acting, Q-learning modules)",
    )  # fmt: skip
    monkeypatch.setitem(REGISTRY, row.name, row)
    new, top, modular = (agent(n, W_A, W_B) for n in (row.name, "top_q", "modular_q"))
    assert [a.begin_episode(S, 0.0) for a in (new, top)] == [0, 0]
    modular.begin_episode(S, 0.0)
    assert new.step(R, S2, alpha=0.5, epsilon=0.0) == top.step(R, S2, alpha=0.5, epsilon=0.0)
    modular.step(R, S2, alpha=0.5, epsilon=0.0)
    # In s' top_q and the sum pick different actions; both bootstrap on max_b Q_j(s', b).
    for name in ("a", "b"):
        np.testing.assert_allclose(new.weights[name], modular.weights[name])


# --------------------------------- the learned arbitrations' weights files, checkpoints

LEARNED = ("w_learning", "arbi_q")


def _random_state(rng, modules):
    return [np.sort(rng.choice(m.n_features, int(rng.integers(0, 5)), replace=False))
            for m in modules]  # fmt: skip


@pytest.mark.parametrize("arbitrator", LEARNED)
def test_a_weights_file_carries_the_arbitration_and_its_player_acts_by_it(tmp_path, arbitrator):
    cfg = override(load_config(QUICK), {"agent.arbitrator": arbitrator})
    modules = build_modules(cfg.modules, MODULE_NAMES, cfg.game.fov, bias=False)
    trained = build_agent(cfg, modules, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    for m in modules:  # what a run leaves: trained Q weights and arbitration weights
        trained.set_weights(m.name, rng.normal(size=(len(cfg.game.actions), m.n_features)))
        rows = 1 if arbitrator == "w_learning" else len(modules)
        trained.set_arbitration_weights(m.name, rng.normal(size=(rows, m.n_features)))
    path, bias = tmp_path / "weights.npz", dict.fromkeys(MODULE_NAMES, False)
    write_final_weights(path, cfg, trained.weights, bias, {}, joint_run=True,
                        arbitration=trained.arbitration_weights)  # fmt: skip
    file = load_weights(path)
    assert file.arbitrator == arbitrator and not file.joint
    for name, x in trained.arbitration_weights.items():
        np.testing.assert_array_equal(file.modules[name].arbitration, x)
    # The agent `qd evaluate` plays (agent/build.py) acts as the trained one did.
    player = frozen_agent(cfg, modules, path, seed=0)
    for name, x in trained.arbitration_weights.items():
        np.testing.assert_array_equal(player.arbitration_weights[name], x)
    states = [_random_state(rng, modules) for _ in range(300)]
    acts = [trained.act(s, 0.0, rng=np.random.default_rng(i)) for i, s in enumerate(states)]
    assert acts == [player.act(s, 0.0, rng=np.random.default_rng(i)) for i, s in enumerate(states)]
    # The arbitration starts afresh without it: the fresh agent acts otherwise.
    fresh = build_agent(cfg, modules, np.random.default_rng(0), init_weights=list(file_q(file)))
    assert acts != [fresh.act(s, 0.0, rng=np.random.default_rng(i)) for i, s in enumerate(states)]
    # Other arbitrators play the file's Q weights and ignore the arbitration; the other
    # learned arbitrator's is not this one's.
    for name in ("q_decomposition", next(a for a in LEARNED if a != arbitrator)):
        other = frozen_agent(override(cfg, {"agent.arbitrator": name}), modules, path, seed=0)
        np.testing.assert_array_equal(other.weights["health"], trained.weights["health"])
        assert all(np.all(x == (1.0 if name == "arbi_q" else 0.0))
                   for x in other.arbitration_weights.values())  # fmt: skip
    # `qd evaluate` of it with another arbitrator's config is one line, not another rule
    with pytest.raises(QdError, match=rf"weights of a {arbitrator} agent.*agent.arbitrator"):
        weights_file_agent(override(cfg, {"agent.arbitrator": "q_decomposition"}), path, 0)
    assert weights_file_agent(cfg, path, 0)[1].arbitration_weights.keys() == set(MODULE_NAMES)
    # A file of modules from different agents (one phase's arbitration did not hold them
    # all: pretraining) has none, so a finetune from it starts the arbitration afresh.
    part = tmp_path / "part.npz"
    write_final_weights(part, cfg, trained.weights, bias, {}, joint_run=False,
                        arbitration={"health": trained.arbitration_weights["health"]})  # fmt: skip
    assert load_weights(part).arbitrator is None
    assert all(m.arbitration is None for m in load_weights(part).modules.values())


def file_q(file):
    return (m.weights for m in file.modules.values())


def test_weights_files_without_arbitration_are_as_before_and_half_of_one_is_corrupt(tmp_path):
    cfg = load_config(QUICK)
    actions = cfg.game.actions
    entries = [ModuleWeights("ammo", np.ones((len(actions), 3)), False, "f")]
    plain, learned = tmp_path / "plain.npz", tmp_path / "learned.npz"
    save_weights(plain, actions, entries)
    header = zipfile.ZipFile(plain).read("header.npy")
    assert b"arbitrat" not in header  # the format's first form, key for key
    assert load_weights(plain).arbitrator is None
    extra = [replace(entries[0], arbitration=np.zeros((1, 3)))]
    with pytest.raises(ValueError, match="arbitration weights need"):
        save_weights(learned, actions, extra)  # no arbitrator named
    save_weights(learned, actions, extra, arbitrator="w_learning")
    assert load_weights(learned).arbitrator == "w_learning"
    # A header naming an arbitrator whose arrays are missing is refused with one line.
    with zipfile.ZipFile(learned) as zf:
        items = {n: zf.read(n) for n in zf.namelist() if n != "a_ammo.npy"}
    broken = tmp_path / "broken.npz"
    with zipfile.ZipFile(broken, "w") as zf:
        for n, data in items.items():
            zf.writestr(n, data)
    with pytest.raises(QdError, match="corrupt weights file"):
        load_weights(broken)


@pytest.mark.parametrize("arbitrator", LEARNED)
def test_a_checkpoint_holds_the_arbitration_and_resumes_it_bit_identically(tmp_path, arbitrator):
    a = agent(arbitrator, W_A, W_B, seed=4)
    rng = np.random.default_rng(0)

    def play(ag, rng, steps):
        return [ag.step(rng.normal(size=2), [np.sort(rng.choice(3, 2, False)), rng.choice(2, 1)],
                        alpha=0.3, epsilon=0.3) for _ in range(steps)]  # fmt: skip

    a.begin_episode(S, 0.3)
    play(a, rng, 30)
    extra = {"a": np.ones((1, 3)), "b": np.zeros((1, 2))}
    ckpt = Checkpoint(0, 30, 30, 0, 1, a.state_dict(), {}, False, 0, 1, arbitration=extra)
    path = tmp_path / "checkpoint.npz"
    save_checkpoint(path, ckpt)
    back = load_checkpoint(path)
    np.testing.assert_array_equal(back.arbitration["a"], extra["a"])
    b = agent(arbitrator, np.ones((3, 3)), np.ones((3, 2)), seed=99)
    b.load_state_dict(back.agent)
    assert play(a, np.random.default_rng(1), 60) == play(b, np.random.default_rng(1), 60)
    for name, x in a.arbitration_weights.items():
        np.testing.assert_array_equal(b.arbitration_weights[name], x)
    assert b.state_dict().get("module") == a.state_dict().get("module")  # arbi_q's, in s
    # An agent state without them is incomplete for these arbitrators.
    state = {k: v for k, v in a.state_dict().items() if k != "arbitration"}
    with pytest.raises(QdError, match="incomplete or corrupt"):
        agent(arbitrator, W_A, W_B).load_state_dict(state)
    # Every other checkpoint is as it was: no arbitration entry at all.
    save_checkpoint(path, replace(ckpt, agent=None, arbitration={}))
    assert b"arbitration" not in zipfile.ZipFile(path).read("header.npy")


# ------------------------------------ the learned arbitrations on the real engine

RUN = ("--seeds", "1", "--steps", "2000", "--eval-every", "0", "--eval-episodes", "0",
       "--workers", "1")  # fmt: skip


def _run(tmp_path, name, *settings):
    sets = [x for s in settings for x in ("--set", s)]
    code, out = _qd("train", "--config", QUICK, "--results", tmp_path, "--name", name, *RUN, *sets)
    assert code == 0, out
    return tmp_path / name


@pytest.mark.engine
def test_w_learning_on_the_engine_learns_what_each_module_loses(tmp_path):
    run = _run(tmp_path, "w", 'agent.arbitrator="w_learning"')
    file = load_weights(run / "seed=0" / "weights.npz")
    assert file.arbitrator == "w_learning"
    u = {name: m.arbitration[0] for name, m in file.modules.items()}
    # Every module lost somewhere (it was not obeyed) and its W values moved from 0 there.
    assert all(np.count_nonzero(x) > 0 for x in u.values()), u
    eps = read_run(run, "episodes")
    obey = eps[[f"obey_{m}" for m in MODULE_NAMES]].to_numpy()
    assert np.nanmin(obey) < 1.0  # modules were overruled
    # The agent `qd evaluate` builds from the run holds those W values.
    cfg = override(load_config(QUICK), {"agent.arbitrator": "w_learning"})
    _, player = weights_file_agent(cfg, run / "seed=0" / "weights.npz", 0)
    for name, x in player.arbitration_weights.items():
        np.testing.assert_array_equal(x[0], u[name])


@pytest.mark.engine
def test_arbi_q_on_the_engine_learns_its_arbiter(tmp_path):
    run = _run(tmp_path, "arb", 'agent.arbitrator="arbi_q"')
    file = load_weights(run / "seed=0" / "weights.npz")
    assert file.arbitrator == "arbi_q"
    blocks = [m.arbitration for m in file.modules.values()]
    assert all(b.shape[0] == len(MODULE_NAMES) for b in blocks)
    # Every "obey module j" row moved from init_weight (1.0) in some module's block: the
    # arbiter chose each module (ε over modules) and learned from the summed reward.
    moved = np.any([np.any(b != 1.0, axis=1) for b in blocks], axis=0)
    assert moved.all(), moved
    assert not np.allclose(file.modules["shooting"].weights, 1.0)  # the modules learned too


@pytest.mark.engine
@pytest.mark.parametrize("arbitrator", LEARNED)
def test_a_learned_arbitration_run_resumes_bit_identically(tmp_path, arbitrator):
    """Cut after a checkpoint mid-run (the run's progress callback raises), resumed."""
    from qdcli.run.loop.seed_loop import run_seed
    from qdcli.run.planning.plan import plan_training

    prio = {"health": {"variable": "health", "at": [[0, 3.0], [50, 1.0], [100, 1.0]]}}
    cfg = override(load_config(QUICK), {
        "agent.arbitrator": arbitrator, "agent.priorities": prio, "methods.train.steps": 2000,
        "checkpoint_every": 500, "evaluation.every": 0, "evaluation.episodes": 0,
    })  # fmt: skip

    class Cut(Exception):
        pass

    def cut(progress):
        if progress.step >= 1200:
            raise Cut

    whole, resumed = (plan_training(cfg, "train", tmp_path / n, (0,)).tasks[0] for n in "ab")
    run_seed(whole)
    with pytest.raises(Cut):
        run_seed(resumed, cut)
    assert load_checkpoint(tmp_path / "b" / "seed=0" / "checkpoint.npz").phase_step >= 500
    run_seed(resumed)
    assert_same_run(tmp_path / "a", tmp_path / "b")
    fa, fb = (load_weights(tmp_path / n / "seed=0" / "weights.npz") for n in "ab")
    assert fa.arbitrator == fb.arbitrator == arbitrator
    for name, m in fa.modules.items():
        np.testing.assert_array_equal(m.arbitration, fb.modules[name].arbitration)


# Priorities on the engine: health_gathering drains 1 health every 12 tics, and an agent
# that only attacks or turns never walks to a medikit, so health falls 100 -> 0.
HEALTH_PRIORITY = {"health": {"variable": "health", "at": [[0, 4.0], [40, 4.0], [61, 1.0]]}}


def _health_factor(h):
    return float(np.interp(h, [0, 40, 61], [4.0, 4.0, 1.0]))


@pytest.mark.engine
@pytest.mark.parametrize("arbitrator", ["q_decomposition", "top_q", "w_learning", "arbi_q"])
def test_a_health_priority_changes_the_action_at_low_health_on_the_engine(arbitrator):
    """Weights every rule reads alike: the health module wants action 0 (ATTACK) at 1,
    shooting action 1 (TURN_LEFT) at 2.5 (bias features: in every state; W values and
    the arbiter alike). Without priorities the agent always turns; with the health factor
    p(health) it attacks exactly while p(health) > 2.5, i.e. below 50.5 health."""
    from qdcli.agent.modules import FeatureEncoder
    from qdcli.observation import HEALTH, variables_of
    from qdcli.run.loop.compiled_steps import CompiledSteps, engine_step
    from qdcli.world.session import GameSession

    base = override(load_config(QUICK), {"agent.arbitrator": arbitrator})
    session = GameSession.from_config(base, base.maps["health_gathering"])
    try:
        seen = {}
        for prioritized in (False, True):
            cfg = override(base, {"agent.priorities": HEALTH_PRIORITY}) if prioritized else base
            modules = build_modules(cfg.modules, MODULE_NAMES, cfg.game.fov, bias=True)
            player = build_agent(cfg, modules, np.random.default_rng(0))
            n_actions = len(cfg.game.actions)
            rows = player.arbitration_rows
            for m in modules:
                w, x = np.zeros((n_actions, m.n_features)), np.zeros((rows, m.n_features))
                bias, value = m.layout.bias_index, {"health": 1.0, "shooting": 2.5}.get(m.name)
                if value is not None:
                    w[0 if m.name == "health" else 1, bias] = value  # Q: always this action
                if rows == 1 and value is not None:
                    x[0, bias] = value  # W values
                if rows > 1 and m.name == "health":  # the arbiter's values of obeying each
                    x[MODULE_NAMES.index("health"), bias] = 1.0
                    x[MODULE_NAMES.index("shooting"), bias] = 2.5
                player.set_weights(m.name, w)
                if rows:
                    player.set_arbitration_weights(m.name, x)
            steps = CompiledSteps(session, modules, player, FeatureEncoder(modules), learn=False,
                                  rng=np.random.default_rng(1))  # fmt: skip
            obs = session.new_episode(7)
            for m in modules:
                m.reset(obs)
            a = player.act_packed(steps.encoder.encode(obs), 0.0, variables=variables_of(obs))
            steps.start(obs, a)
            trace = [(obs.health, a)]
            while (state := session.step_state(a)) is not None:
                a = engine_step(steps.arrays, *state, 0.0, 0.0)
                if a < 0:
                    break
                trace.append((float(state[0][session.var_index[HEALTH]]), a))
            steps.close(ended=True)
            seen[prioritized] = trace
    finally:
        session.close()
    plain, weighted = seen[False], seen[True]
    assert {a for _, a in plain} == {1}  # never the health module's action
    assert min(h for h, _ in weighted) < 40 and max(h for h, _ in weighted) > 60
    assert all(a == (0 if _health_factor(h) > 2.5 else 1) for h, a in weighted), weighted
    assert {a for _, a in weighted} == {0, 1}
