"""A learning (or frozen) step in one compiled call, from an observation's arrays to the
next action: step events, every module's reward, the episode tally, the features of s',
the ε-greedy choice with its tie break, and the Sarsa update.

`learn_step(c, ...)` reads and updates the fields of `c` named in STEP_FIELDS (a numba
structref: run/loop/compiled_steps.py adds the world's fields and makes the one call per step).
Each part is the compiled function the Python API uses too (step_rules for
`step_events` and `Module.reward`, encoder._encode for `FeatureEncoder.encode`,
kernels for the agent's verbs), called in the order the Python training loop called
them, and the generator is drawn in the same order: the same seed gives the same
Parquet rows and weights, bit for bit.
"""

from __future__ import annotations

import numpy as np

from qdcli.agent.encoder import RAY_MISMATCH, _encode
from qdcli.agent.kernels import (
    ARBITER,
    BAD_INDEX,
    PRIORITY,
    choose_and_learn,
    priority_factors,
    record_and_learn,
    settle,
)
from qdcli.agent.modular_agent import ModularAgent
from qdcli.agent.modules import FeatureEncoder, Module, explorer_module
from qdcli.agent.step_rules import N_EVENTS, count_events, module_reward
from qdcli.compiled import jit
from qdcli.observation import VARIABLES, Observation, variables_of
from qdcli.step_events import EVENT_NAMES

# learn_step's answer once the episode has ended (below every other answer).
END = -(1 << 41)

# The episode tally (what every map's score rule counts), as the run's EpisodeTally:
# every step event's count, then the exploration reward.
TALLY = (*EVENT_NAMES, "exploration")
_EXPLORATION = len(EVENT_NAMES)

STEP_FIELDS = (
    # the encoder's tables (FeatureEncoder.tables)
    "spec", "edges", "grid_floats", "rules", "seen",
    # the modules: reward rows, displacement circles, bump thresholds (float32 rays),
    # and which module's progress is the exploration score (-1: none)
    "reward_rows", "circles", "bump_thresholds", "explorer",
    # the agent (ModularAgent.kernel_arrays)
    "rng", "w", "layout", "q", "ties", "returns", "counters", "lr",
    "step_flags", "end_flags", "choose_flags", "n_actions",
    # the episode: two feature buffers (s and s'), (which holds s, the action in s),
    # the last game variables, this step's events and rewards, the tally
    "feats", "cursor", "prev", "events", "rewards", "tally",
    # the arbitration (ModularAgent.kernel_arrays): priority factors and the acting rule's
    # values, arbi_q's module in s and s', the priority tables
    "arb", "picks", "prio_index", "prio_at",
)  # fmt: skip


def step_fields(
    agent: ModularAgent,
    modules: list[Module],
    encoder: FeatureEncoder,
    *,
    learn: bool,
    rng: np.random.Generator | None = None,
) -> dict:
    """STEP_FIELDS for `agent` and its `modules`, before an episode's first step.
    learn: train (obey statistics and TD updates); else a frozen agent drawing from
    `rng` (default its own)."""
    k = agent.kernel_arrays()
    m = len(modules)
    explorer = explorer_module(modules)
    capacity = m + sum(mod.n_features for mod in modules)
    return dict(
        zip(("spec", "edges", "grid_floats", "rules", "seen"), encoder.tables, strict=True),
        reward_rows=np.array([mod.reward_row for mod in modules]).reshape(m, -1),
        circles=np.array([mod.circle for mod in modules]).reshape(m, 3),
        bump_thresholds=np.array([mod.bump_threshold32 for mod in modules], np.float64),
        explorer=-1 if explorer is None else modules.index(explorer),
        rng=k.rng if rng is None else rng,
        w=k.w,
        layout=k.layout,
        # Frozen: scratch of its own, so that an evaluation amid a training episode
        # leaves that episode's returns and statistics alone.
        q=k.q if learn else k.q.copy(),
        ties=k.ties if learn else k.ties.copy(),
        returns=k.returns if learn else k.returns.copy(),
        counters=k.counters if learn else k.counters.copy(),
        lr=k.lr if learn else k.lr.copy(),
        step_flags=k.step_flags if learn else 0,
        end_flags=k.end_flags if learn else 0,
        choose_flags=k.choose_flags,
        n_actions=k.n_actions,
        feats=np.zeros((2, capacity), np.int64),
        cursor=np.zeros(2, np.int64),
        prev=np.zeros(len(VARIABLES)),
        events=np.zeros(N_EVENTS),
        rewards=np.zeros(m),
        tally=np.zeros(len(TALLY)),
        arb=k.arb if learn else k.arb.copy(),
        picks=k.picks if learn else k.picks.copy(),
        prio_index=k.prio_index,
        prio_at=k.prio_at,
    )


def start_episode(fields: dict, obs: Observation, features: np.ndarray, action: int) -> None:
    """Before the first step (on step_fields' arrays, which the structref shares): s =
    `features` (packed) and its `action` in obs."""
    fields["feats"][0, : features.shape[0]] = features
    fields["cursor"][:] = (0, action)
    fields["prev"][:] = variables_of(obs)
    fields["tally"][:] = 0.0


@jit
def learn_step(c, v, kind, distance, bearing, miss, age, rays, done, died, alpha, epsilon):
    """One transition to the observation (v: game variables in VARIABLES order, the
    objects (observation.VisibleObjects' arrays), rays, done, died): returns the next
    action, END after a terminal observation, or RAY_MISMATCH / BAD_INDEX (the caller
    names the error)."""
    prev, t, events = c.prev, c.tally, c.events
    count_events(prev, v, died, events)
    for e in range(events.shape[0]):
        t[e] += events[e]
    rewards = c.rewards
    for j in range(rewards.shape[0]):
        r, progress = module_reward(
            c.reward_rows[j], c.circles[j], events, prev, v, rays, done, c.bump_thresholds[j]
        )
        rewards[j] = r
        if j == c.explorer:
            t[_EXPLORATION] += progress
    prev[:] = v
    lr = c.lr
    lr[1] = alpha
    turn, action = c.cursor[0], c.cursor[1]
    s = c.feats[turn]
    if done:
        for j in range(rewards.shape[0]):
            c.returns[j] += rewards[j]
        if c.end_flags:
            record_and_learn(c.w, c.layout, s, action, s, 0, c.q, c.arb, c.picks, rewards,
                             c.counters, lr, c.end_flags)  # fmt: skip
        return END
    s2 = c.feats[1 - turn]
    n = _encode(c.spec, c.edges, c.grid_floats, c.rules, c.seen, kind, distance, bearing, miss,
                age, rays, v, s2)  # fmt: skip
    if n == RAY_MISMATCH:
        return RAY_MISMATCH
    if c.choose_flags & PRIORITY:  # the factors of the choice in s', from its variables
        priority_factors(c.prio_index, c.prio_at, v, c.arb)
    explore = -1  # the ε draw before the Q values, as the Python agent draws it
    if epsilon > 0.0 and c.rng.random() < epsilon:  # arbi_q explores over modules
        explore = c.rng.integers(0, c.layout.shape[1] if c.choose_flags & ARBITER else c.n_actions)
    answer = choose_and_learn(c.w, c.layout, s, action, s2, c.q, c.ties, c.arb, c.picks, rewards,
                              c.returns, c.counters, lr, c.step_flags, c.choose_flags,
                              explore)  # fmt: skip
    if answer == BAD_INDEX:
        return BAD_INDEX
    if answer < 0:  # -k: k greedy candidates tie
        answer = settle(c.rng, -answer, c.q, c.ties, c.picks, c.choose_flags)
        record_and_learn(c.w, c.layout, s, action, s2, answer, c.q, c.arb, c.picks, rewards,
                         c.counters, lr, c.step_flags)  # fmt: skip
    c.cursor[0] = 1 - turn
    c.cursor[1] = answer
    return answer
