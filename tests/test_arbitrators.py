"""The arbitrators (agent.arbitrator): action choice and TD update by hand on tiny feature
sets, each against a plain restatement, checkpoints, weights files and the config key."""

from __future__ import annotations

import tomllib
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
from qdcli.config import config_to_dict, load_config, override
from qdcli.errors import QdError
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
    assert ARBITRATORS == ("q_decomposition", "modular_q", "top_q", "monolithic")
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
    modules' blocks in module order, as documented (that order is part of the numerics)."""

    def __init__(self, sizes, n_actions, arbitrator, *, normalize, seed):
        self.kind = arbitrator
        self.sizes, self.n_actions, self.normalize, self.gamma = sizes, n_actions, normalize, 0.9
        self.offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        if arbitrator == "monolithic":
            self.W = np.full((n_actions, sum(sizes)), 1.0)
        else:
            self.w = [np.full((n_actions, n), 1.0) for n in sizes]
        self.rng = np.random.default_rng(seed)

    def module_q(self, feats):
        if self.kind == "monolithic":
            return [
                self.W.take(f + o, axis=1).sum(axis=1)
                for f, o in zip(feats, self.offsets, strict=True)
            ]
        return [w.take(f, axis=1).sum(axis=1) for w, f in zip(self.w, feats, strict=True)]

    def choose(self, feats, eps):
        qs = self.module_q(feats)
        if eps > 0.0 and self.rng.random() < eps:
            return int(self.rng.integers(self.n_actions)), qs
        if self.kind == "top_q":
            competing = [q for q, f in zip(qs, feats, strict=True) if len(f)]
            if competing:
                m = max(q.max() for q in competing)
                cands = sorted({int(a) for q in competing for a in np.flatnonzero(q == m)})
            else:
                cands = list(range(self.n_actions))
        else:
            total = reduce(add, qs)
            cands = [int(a) for a in np.flatnonzero(total == total.max())]
        a = cands[0] if len(cands) == 1 else cands[int(self.rng.integers(len(cands)))]
        return a, qs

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
        for j, (w, f) in enumerate(zip(self.w, s, strict=True)):
            if q_next is None:
                target = r[j]
            elif self.kind == "modular_q":
                target = r[j] + self.gamma * q_next[j].max()
            else:
                target = r[j] + self.gamma * q_next[j][a_next]
            step = self.alpha / len(f) if self.normalize and len(f) > 1 else self.alpha
            w[a, f] += step * (target - w[a, f].sum())

    def weights(self, j):
        if self.kind == "monolithic":
            o = self.offsets[j]
            return self.W[:, o : o + self.sizes[j]]
        return self.w[j]


@pytest.mark.parametrize("normalize", [False, True])
@pytest.mark.parametrize("arbitrator", ARBITRATORS)
def test_each_arbitrator_matches_its_plain_version_exactly(arbitrator, normalize):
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
    )
    ref = _Plain(sizes, n_actions, arbitrator, normalize=normalize, seed=3)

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
        actions.append(ag.begin_episode(s, eps))
        ra, _ = ref.choose(s, eps)
        ref_actions.append(ra)
        for _t in range(int(rng.integers(1, 40))):
            r, s2 = rewards(), features()
            ref.alpha = alpha = 0.5 / (1 + episode)
            actions.append(ag.step(r, s2, alpha=alpha, epsilon=eps))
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
def test_the_arbitrators_grid_runs_end_to_end_and_ranks_the_four(tmp_path):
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
    assert rows["rank"].between(1, 9).all() and len(pairs) == 9 * 8 // 2
    for run in runs:  # each run really used its arbitrator
        joint = load_weights(root / run / "seed=0" / "weights.npz").joint
        assert joint == run.endswith("monolithic"), run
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
