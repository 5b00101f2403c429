"""One episode: what it adds up to (the map's score rule) and a frozen-weights episode.

`EpisodeTally` counts the inputs of every map's score rule; `play_episode` plays one
episode with frozen weights (evaluation), optionally recording a demo and a step trace.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from qdcli.agent.modular_agent import ModularAgent
from qdcli.agent.modules import (
    FeatureEncoder,
    Module,
    StepEvents,
    explorer_module,
    features_of,
    step_events,
)
from qdcli.config import MapConfig
from qdcli.observation import variables_of
from qdcli.run.loop.compiled_steps import CompiledSteps, engine_step
from qdcli.run.loop.trace import TraceRow, default_trace_path, write_trace
from qdcli.step_events import EVENT_NAMES, ITEM_EVENTS
from qdcli.world.session import GameSession, resolve_wad

TICRATE = 35  # engine tics per second


class EpisodeTally:
    """What an episode has added up so far: the inputs of every map's score rule.

    counts: every step event's total (step_events.EVENTS); exploration: the exploration
    reward without the living penalty."""

    def __init__(self, counts: dict[str, float] | None = None, exploration: float = 0.0):
        self.counts = dict.fromkeys(EVENT_NAMES, 0) if counts is None else counts
        self.exploration = exploration

    @classmethod
    def of(cls, totals: dict[str, float]) -> EpisodeTally:
        """From CompiledSteps.tally(): whole counts as ints, as `add` keeps them."""
        counts = {e: _number(totals[e]) for e in EVENT_NAMES}
        return cls(counts, totals["exploration"])

    def add(self, ev: StepEvents, explorer: Module | None) -> None:
        for e in EVENT_NAMES:
            self.counts[e] += getattr(ev, e)
        if explorer is not None:
            self.exploration += explorer.exploration_progress

    @property
    def kills(self) -> int:
        return self.counts["kills"]

    def log_columns(self) -> dict[str, float]:
        """The episode log's event columns (one per step event)."""
        return dict(self.counts)

    def score(self, map_cfg: MapConfig, tics: int) -> float:
        """The map's score rule applied to the tally, `tics` engine tics into the episode."""
        rule = map_cfg.score
        c = self.counts
        return (
            rule.items * sum(c[e] for e in ITEM_EVENTS)
            + rule.kills * c["kills"]
            + rule.shots * c["shots"]
            + rule.exploration * self.exploration
            + rule.survival * (tics / TICRATE)  # 0 unless asked: adds exactly 0.0
        )


def _number(v: float) -> float:
    return int(v) if float(v).is_integer() else v


def play_episode(
    session: GameSession,
    modules: list[Module],
    agent: ModularAgent,
    *,
    seed: int,
    epsilon: float,
    rng: np.random.Generator,
    record: Path | None = None,
    steps: CompiledSteps | None = None,
) -> dict:
    """One frozen-weights episode; returns the evaluation columns of its log row.

    record: a `.lmp` path: the engine records a demo there and a step trace is written
    beside it (`<stem>.trace.csv`, see `write_trace`) for `qd replay`'s overlay.
    steps: this session's frozen CompiledSteps of agent drawing from rng, to reuse one
    across episodes.
    """
    t0 = time.perf_counter()
    obs = session.new_episode(seed, record=record)
    for m in modules:
        m.reset(obs)
    if record is None:
        if steps is None:
            steps = CompiledSteps(session, modules, agent, FeatureEncoder(modules), learn=False,
                                  rng=rng)  # fmt: skip
        n, tally, end_reason = _play_compiled(session, agent, steps, obs, epsilon, rng)
    else:  # a traced episode steps in Python: it needs no compiled steps
        encoder = steps.encoder if steps is not None else FeatureEncoder(modules)
        n, tally, end_reason = _play_traced(session, modules, agent, encoder, obs, seed,
                                            epsilon, rng, record)  # fmt: skip
    return {
        "map": session.map.name,
        "score": tally.score(session.map, n * session.frameskip),
        "kills": tally.kills,
        "steps": n,
        "end_reason": end_reason,
        "wall_s": time.perf_counter() - t0,
    }


def _play_compiled(session, agent, compiled, obs, epsilon, rng):
    """(steps, tally, end reason) of a frozen episode in compiled steps (train_step.py)."""
    if obs.done:
        return 0, EpisodeTally(), obs.end_reason
    a = agent.act_packed(
        compiled.encoder.encode(obs), epsilon, rng=rng, variables=variables_of(obs)
    )
    compiled.start(obs, a)
    step_state, arrays, steps = session.step_state, compiled.arrays, 0
    while True:
        state = step_state(a)
        steps += 1
        if state is None:
            obs = session.observe()
            compiled.end(obs, 0.0)
            end_reason = obs.end_reason
            break
        a = engine_step(arrays, *state, 0.0, epsilon)
        if a < 0:
            compiled.check(a)
            end_reason = "no_ammo"  # END: the only answer check lets through
            break
    compiled.close(ended=True)
    return steps, EpisodeTally.of(compiled.tally()), end_reason


def _play_traced(session, modules, agent, encoder, obs, seed, epsilon, rng, record):
    """`_play_compiled` in Python steps, writing a step trace beside the demo."""
    tally = EpisodeTally()
    explorer = explorer_module(modules)
    trace: list[TraceRow] = []
    actions = session.game_cfg.actions
    steps = 0
    while not obs.done:
        a = agent.act_packed(encoder.encode(obs), epsilon, rng=rng, variables=variables_of(obs))
        obs2 = session.step(a)
        ev = step_events(obs, obs2)
        for m in modules:
            m.reward(obs, obs2, ev)  # keeps module state (the exploration circle) current
        tally.add(ev, explorer)
        top = _top_module(agent, features_of(modules, obs), a)
        score = tally.score(session.map, (steps + 1) * session.frameskip)
        trace.append(TraceRow(steps, session.episode_tic(), a, actions[a], top, score))
        obs = obs2
        steps += 1
    meta = {
        "map": session.map.name,
        "wad": resolve_wad(session.map),
        "lump": session.map.lump,
        "frameskip": session.frameskip,
        "seed": seed,
    }
    write_trace(default_trace_path(record), meta, trace)
    return steps, tally, obs.end_reason


def _top_module(agent: ModularAgent, features, action: int) -> str:
    """The module that wanted `action` most: the largest advantage Q_j(s,a) - mean_a' Q_j
    among modules that see something (have an active feature)."""
    q = agent.module_q(features)
    advantage = q[:, action] - q.mean(axis=1)
    best, name = -np.inf, ""
    for j, f in enumerate(features):
        if len(f) and advantage[j] > best:
            best, name = advantage[j], agent.module_names[j]
    return name
