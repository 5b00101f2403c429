"""How the modules make one agent: each arbitrator's acting rule and learning rule.

The config's `agent.arbitrator` picks one (thesis 3.3-3.4; `experiments/arbitrators.toml`
compares them). Modules j have linear Q_j(s, a) = w_j[a] · x_j(s) over their own binary
features, as in qdcli.agent.modular_agent; every arbitrator is ε-greedy on the same ε.

    arbitrator        acts by (greedy part)              module j's TD target
    q_decomposition   argmax_a Σ_j Q_j(s, a)             r_j + γ Q_j(s', a')            (Sarsa)
    modular_q         argmax_a Σ_j Q_j(s, a)             r_j + γ max_b Q_j(s', b)       (Q-learning)
    top_q             the top module's greedy action     r_j + γ Q_j(s', a')            (Sarsa)
    monolithic        argmax_a Q(s, a), Q = Σ_j Q_j      one target Σ_j r_j + γ Q(s', a')
    w_learning        the greedy action of the module    r_j + γ max_b Q_j(s', b)       (Q-learning)
                      with the highest W_j(s)            plus W_j, learned (below)
    arbi_q            the greedy action of the module    r_j + γ max_b Q_j(s', b)       (Q-learning)
                      an arbiter's Q_arb(s, ·) picks     plus Q_arb, Sarsa(0) (below)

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

w_learning is Humphrys' W-learning (Humphrys 1996, "Action selection methods using
reinforcement learning", SAB 4, pp. 135-144; his thesis of the same title, Cambridge
1997, tech. report UCAM-CL-TR-426): besides Q_j, each module learns W_j(s) = u_j · x_j(s)
(one weight row u_j over its own features, starting at 0), what module j loses in s when
it is not obeyed. Acting: the modules with features compete; the winners are those
whose W_j(s) equals the highest one, and the candidate actions are the greedy actions of
all winners (exact float equality, ascending, one uniform draw as top_q; every action if
no module competes); ε-greedy over actions as usual. Learning, per transition
(s, a, r, s'): every module learns Q_j by Q-learning (modular_q's update), and every
module j with features in s that was not obeyed there, i.e. Q_j(s, a) < max_b Q_j(s, b),
also moves its W value towards the loss of not being obeyed,
    d_j = max_b Q_j(s, b) − (r_j + γ max_b Q_j(s', b))   (the target is r_j at a terminal)
    u_j[x_j(s)] += step · (d_j − W_j(s)),   step = α (α / active features of j with
normalize_alpha), as its Q update. Q_j(s, ·) and W_j(s) are read before this transition's
updates (weights of one module's Q and W never overlap).

arbi_q is a learned arbiter over the modules ("Arbi-Q": a top-level learner whose
actions are "obey module j", Lin's 1993 Hierarchical Q-learning as Humphrys' thesis,
1997, ch. 3, describes and tests it: a switch learning Q(x, i) over which module i to
obey; Whitehead, Karlsson & Tenenberg 1993 style hierarchical selection): a linear
Q_arb(s, j) = Σ_i v_i[j] · x_i(s) over x(s) = every module's features concatenated (as
monolithic's, stored as per-module blocks v_i of shape (n_modules, n_features_i),
starting at init_weight as the monolithic learner's Q does; summed block by block in
module order). Acting: with probability ε a module drawn uniformly from all of them,
else a module j with the highest Q_arb(s, j) (exact ties: one uniform draw); then module
j's greedy action (its exact ties: one more uniform draw; a module without features
has Q_j = 0 everywhere, so every action). The arbiter learns Sarsa(0) over its own
choices on the summed reward: δ = Σ_j r_j + γ Q_arb(s', j') − Q_arb(s, j) (Σ_j r_j at a
terminal), every active feature of s moves v_i[j] by step · δ, step = α (α / total
active features with normalize_alpha), as monolithic's update. The modules learn by
Q-learning (modular_q): obeying j means taking j's greedy action, so the arbiter needs
Q_j of j's own greedy policy; Sarsa on the arbiter's mixed choices would make Q_j the
value of a policy that obeying j never follows.

Priorities (`agent.priorities`, acting only; learning and the obey statistics as
above): module j's priority factor p_j ≥ 0, a piecewise-linear function of one game
variable, weighs what module j brings to the comparison in s: the sums take
Σ_j p_j Q_j(s, a) (q_decomposition, modular_q, monolithic's blocks), top_q compares
p_j Q_j(s, a), w_learning p_j W_j(s), arbi_q p_j Q_arb(s, j). A module without a
priority has p_j = 1; without any priority nothing is multiplied.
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
    # The two learned arbitrations (each adds arbitration weights, `arbitration_rows`):
    w_values: bool = False  # learn W_j(s) per module, act by the highest (w_learning)
    arbiter: bool = False  # learn Q_arb(s, j) over modules, act by it (arbi_q)

    def arbitration_rows(self, n_modules: int) -> int:
        """Rows of each module's arbitration weights (over its own features): 1 (its W
        row), n_modules (the arbiter's block: a row per module to obey), or 0 (none)."""
        return n_modules if self.arbiter else int(self.w_values)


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
    Arbitrator(
        "w_learning", False, True, False, True, w_values=True,
        weights="Q_j of module j's own greedy policy, as modular_q; plus W_j(s), what "
                "module j loses when it is not obeyed (arbitration weights)",
        source="Humphrys 1996, W-learning (SAB 4: 'Action selection methods using "
               "reinforcement learning', 135-144); Humphrys' thesis 1997 (UCAM-CL-TR-426)",
    ),
    Arbitrator(
        "arbi_q", False, True, False, True, arbiter=True,
        weights="Q_j of module j's own greedy policy, as modular_q; plus the arbiter's "
                "Q_arb(s, j) of obeying module j on the summed reward (arbitration weights)",
        source="Arbi-Q: a top-level learner over modules, Lin 1993 (Hierarchical "
               "Q-learning) as Humphrys' thesis 1997 (ch. 3) tests it / Whitehead, Karlsson "
               "& Tenenberg 1993 style hierarchical selection; Sarsa(0) over its choices here",
    ),
)  # fmt: skip
ARBITRATORS = {a.name: a for a in ARBITRATOR_ROWS}


def rules(name: str) -> Arbitrator:
    """The registry row of arbitrator `name`."""
    if name not in ARBITRATORS:
        raise QdError(f"unknown arbitrator {name!r} (known: {', '.join(ARBITRATORS)})")
    return ARBITRATORS[name]
