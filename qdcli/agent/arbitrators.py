"""How the modules make one agent: each arbitrator's acting rule and learning rule.

The config's `agent.arbitrator` picks one (thesis 3.3-3.4; `experiments/arbitrators.toml`
compares them). Modules j have linear Q_j(s, a) = w_j[a] · x_j(s) over their own binary
features, as in qdcli.agent.modular_agent; every arbitrator is ε-greedy on the same ε.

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

from dataclasses import dataclass

from qdcli.errors import QdError


@dataclass(frozen=True)
class Arbitrator:
    """An arbitrator as a row: two small choices plus whether the TD error is shared (the
    agent kernels read these flags; agent/kernels.py), what the weights mean, and where
    the rule comes from."""

    name: str  # agent.arbitrator in a config
    acts_by_top: bool  # the top module's greedy action, not the argmax of the sum
    bootstraps_on_own_greedy: bool  # max_b Q_j(s', b), not Q_j(s', a')
    joint_td: bool  # one TD error on the summed reward for all modules' features
    obey_rates: bool  # whether per-module obey statistics mean something
    weights: str  # what a module's weights estimate
    source: str  # the thesis's and the literature's definition


# The registry: a new arbitrator is a row here (and, for a new acting or learning rule,
# its flag in agent/kernels.py; docs/extending.md).
ARBITRATOR_ROWS = (
    Arbitrator(
        "q_decomposition", False, False, False, True,
        weights="Q_j of the joint policy: module j's return under the actions the agent takes",
        source="thesis 3.4, Algorithm 3; Russell & Zimdars 2003 (Q-decomposition)",
    ),
    Arbitrator(
        "modular_q", False, True, False, True,
        weights="Q_j of module j's own greedy policy (the 'illusion of control')",
        source="thesis 3.3 (GM-Q); Humphrys 1996, modular Q-learning; Sprague & Ballard 2003",
    ),
    Arbitrator(
        "top_q", True, False, False, True,
        weights="Q_j of the joint policy, as q_decomposition; only the acting rule differs",
        source="thesis 3.3; Humphrys 1996, Top-Q ('winner takes all')",
    ),
    # One learner: no module chooses, so there is nothing to obey (rates stay NaN).
    Arbitrator(
        "monolithic", False, False, True, False,
        weights="blocks of one joint Q(s, a) = Σ_j w_j[a] · x_j(s) on the summed reward",
        source="the control: one linear Sarsa(0) learner (Sutton & Barto 2018, 10.2)",
    ),
)  # fmt: skip
ARBITRATORS = {a.name: a for a in ARBITRATOR_ROWS}


def rules(name: str) -> Arbitrator:
    """The registry row of arbitrator `name`."""
    if name not in ARBITRATORS:
        raise QdError(f"unknown arbitrator {name!r} (known: {', '.join(ARBITRATORS)})")
    return ARBITRATORS[name]
