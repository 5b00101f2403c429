"""How the modules make one agent: each arbitrator's acting rule and learning rule.

The config's `agent.arbitrator` picks one (thesis 3.3-3.4; `experiments/arbitrators.toml`
compares them). Modules j have linear Q_j(s, a) = w_j[a] · x_j(s) over their own binary
features, as in qdcli.agent.qdecomposition; every arbitrator is ε-greedy on the same ε.

    arbitrator        acts by (greedy part)              module j's TD target
    q_decomposition   argmax_a Σ_j Q_j(s, a)             r_j + γ Q_j(s', a')            (Sarsa)
    modular_q         argmax_a Σ_j Q_j(s, a)             r_j + γ max_b Q_j(s', b)       (Q-learning)
    top_q             the top module's greedy action     r_j + γ Q_j(s', a')            (Sarsa)
    monolithic        argmax_a Q(s, a), Q = Σ_j Q_j      one target Σ_j r_j + γ Q(s', a')

a' is the action the agent actually takes in s'. q_decomposition is thesis Algorithm 3.
modular_q (Humphrys' modular Q-learning) changes only the bootstrap: each module assumes
it picks every future action itself, the "illusion of control" the thesis argues
against. top_q changes only the acting rule ("winner takes all", Humphrys' Top-Q) and
keeps Sarsa, so each alternative differs from Q-decomposition in one thing.

top_q precisely: the modules that compete in s are those with at least one active
feature (a module that sees nothing has Q_j = 0 for every action: no estimate at all).
The winner's value is m = max over competing j and actions a of Q_j(s, a) (raw Q
values, not normalised). Every competing module whose greedy value equals m wins, and
the candidate actions are the greedy actions of all winners (exact float equality),
in ascending action order; a single candidate is taken, otherwise one is drawn
uniformly with the agent's generator (one draw, as the sum rule breaks its ties). If no
module competes, every action is a candidate.

monolithic is no decomposition at all, the control: one linear Sarsa(0) learner over
x(s) = the concatenation of every module's features (ignore rules applied as for the
modules) and the summed reward. Its weight vector is stored as the per-module blocks
w_j (so Q(s, a) = Σ_j w_j[a] · x_j(s) exactly), but there is one TD error
δ = Σ_j r_j + γ Q(s', a') − Q(s, a), and every active feature of every module moves by
step · δ, step = α (or α / total active features with normalize_alpha). Q(s, a) is
summed block by block in module order. With a single module it is Q-decomposition.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from qdcli.config import ARBITRATORS
from qdcli.errors import QdError


@dataclass(frozen=True)
class Rules:
    """An arbitrator as two small choices plus whether the TD error is shared."""

    name: str
    acts_by_top: bool  # the top module's greedy action, not the argmax of the sum
    bootstraps_on_own_greedy: bool  # max_b Q_j(s', b), not Q_j(s', a')
    joint_td: bool  # one TD error on the summed reward for all modules' features
    obey_rates: bool  # whether per-module obey statistics mean something


_RULES = {
    "q_decomposition": Rules("q_decomposition", False, False, False, True),
    "modular_q": Rules("modular_q", False, True, False, True),
    "top_q": Rules("top_q", True, False, False, True),
    # One learner: no module chooses, so there is nothing to obey (rates stay NaN).
    "monolithic": Rules("monolithic", False, False, True, False),
}
assert tuple(_RULES) == ARBITRATORS


def rules(name: str) -> Rules:
    """The rules of arbitrator `name` (one of config.ARBITRATORS)."""
    if name not in _RULES:
        raise QdError(f"unknown arbitrator {name!r} (known: {', '.join(ARBITRATORS)})")
    return _RULES[name]


def top_q_candidates(
    qs: Sequence[Sequence[float]], features: Sequence, n_actions: int
) -> list[int]:
    """The actions top_q may take in s (see the module docstring), ascending.

    qs: per module Q_j(s, ·) as lists; features: per module its active indices in s.
    """
    competing = [q for q, f in zip(qs, features, strict=True) if len(f)]
    if not competing:
        return list(range(n_actions))
    best = max(max(q) for q in competing)
    return sorted({a for q in competing for a, v in enumerate(q) if v == best})


def taken_action_values(next_q: Sequence[Sequence[float]], next_action: int) -> list[float]:
    """Sarsa's bootstrap per module: Q_j(s', a') at the action actually taken."""
    return [q[next_action] for q in next_q]


def own_greedy_values(next_q: Sequence[Sequence[float]], next_action: int) -> list[float]:
    """Modular Q-learning's bootstrap per module: max_b Q_j(s', b), whatever is taken."""
    return [max(q) for q in next_q]


def bootstrap_rule(r: Rules):
    """The per-module bootstrap function of an arbitrator: (Q_j(s', ·) lists, a') -> values."""
    return own_greedy_values if r.bootstraps_on_own_greedy else taken_action_values


def joint_sarsa_update(
    weights: Sequence[np.ndarray],
    features: Sequence,
    action: int,
    rewards: Sequence[float],
    boot: Sequence[float] | None,
    *,
    gamma: float,
    alpha: float,
    normalize: bool,
) -> None:
    """monolithic's TD update, in place: one linear Sarsa(0) step over all modules' blocks.

    weights: per module w_j (n_actions, n_features_j); features: per module the active
    indices of s; action: a; rewards: r_j; boot: per module Q_j(s', a'), or None at a
    terminal. Q(s, a) and the targets add modules in module order.
    """
    rows = [(w[action], f) for w, f in zip(weights, features, strict=True) if len(f)]
    if not rows:
        return  # no active feature anywhere: a zero gradient
    q = 0.0
    n = 0
    for row, f in rows:
        q += row[f].sum().item()
        n += len(f)
    target = 0.0
    for r in rewards:
        target += r
    if boot is not None:
        q_next = 0.0
        for v in boot:
            q_next += v
        target += gamma * q_next
    step = alpha / n if normalize and n > 1 else alpha
    d = step * (target - q)
    for row, f in rows:
        row[f] = row[f] + d
