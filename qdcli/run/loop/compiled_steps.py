"""The learning loop's step as one compiled call: the engine state's arrays (the world's
part: game variables, label geometry, depth rays) into compiled_step.learn_step (the
agent's part: events, rewards, tally, features, choice, update).

Why: right after the engine's step every Python call is a cold one (docs/engine.md,
Speed), so a step's cost is mostly how many calls it makes. Here a step is the engine
call, reading the labels into rows (the engine's objects are Python objects), and this
one call. `CompiledSteps` holds the arrays of an agent's episodes on one session (a numba
structref: one argument, not thirty); the training loop (seed_loop.py) and frozen evaluation
(episode.py) both step through it.
"""

from __future__ import annotations

import numpy as np
from numba.core import types
from numba.experimental import structref

from qdcli.agent.compiled_step import (
    END,
    STEP_FIELDS,
    TALLY,
    learn_step,
    start_episode,
    step_fields,
)
from qdcli.agent.modular_agent import ModularAgent
from qdcli.agent.modules import FeatureEncoder, Module, features_of
from qdcli.compiled import jit
from qdcli.errors import QdError
from qdcli.observation import ANGLE, SHELLS, Observation, X, Y, variables_of
from qdcli.world.engine_state import NO_DEPTH, NO_ROWS, depth_rays, object_geometry, remember
from qdcli.world.session import DEPTH_LUT, GameSession

# The world's fields: where our game variables sit in the engine's, the depth pixels of
# the rays, the uint8 depth -> map units table, whether running out of shells ends it,
# the session's object memory and its rule (GameSession.memory, .memory_rule).
WORLD_FIELDS = ("var_index", "ray_pixels", "depth_lut", "ends_on_no_ammo", "memory", "memory_rule")
_FIELDS = (*WORLD_FIELDS, *STEP_FIELDS)

_NO_KINDS = np.zeros(0, np.int8)
_NO_FLOATS = np.zeros(0, np.float32)
_NO_AGES = np.zeros(0, np.int32)


@structref.register
class _EpisodeArraysType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(t)) for name, t in fields)


class EpisodeArrays(structref.StructRefProxy):
    """The arrays one episode's compiled steps read and write (_FIELDS)."""


structref.define_proxy(EpisodeArrays, _EpisodeArraysType, list(_FIELDS))


def new_episode_arrays(fields: dict) -> EpisodeArrays:
    """EpisodeArrays of `fields` (a dict of _FIELDS: WORLD_FIELDS and STEP_FIELDS)."""
    return _new_arrays(*(fields[name] for name in _FIELDS))


@jit
def _new_arrays(var_index, ray_pixels, depth_lut, ends_on_no_ammo, memory, memory_rule, spec,
                edges, grid_floats, rules, seen, reward_rows, circles, bump_thresholds, explorer,
                rng, w, layout, q, ties, returns, counters, lr, step_flags, end_flags,
                choose_flags, n_actions, feats, cursor, prev, events, rewards, tally,
                arb, picks, prio_index, prio_at):  # fmt: skip
    """EpisodeArrays(...), compiled once and cached on disk (the proxy's own constructor
    is compiled anew in every process: ~0.5 s)."""
    return EpisodeArrays(
        var_index, ray_pixels, depth_lut, ends_on_no_ammo, memory, memory_rule, spec, edges,
        grid_floats, rules, seen, reward_rows, circles, bump_thresholds, explorer, rng, w,
        layout, q, ties, returns, counters, lr, step_flags, end_flags, choose_flags, n_actions,
        feats, cursor, prev, events, rewards, tally,
        arb, picks, prio_index, prio_at,
    )  # fmt: skip


@jit
def engine_step(c, variables, rows, depth, alpha, epsilon):
    """learn_step on GameSession.step_state's arrays."""
    v = variables[c.var_index]
    if c.memory.shape[0]:
        rule = c.memory_rule
        rows = remember(c.memory, rows, v[X], v[Y], v[ANGLE], rule[1], rule[0])
    kind, distance, bearing, miss, age = object_geometry(rows, v[X], v[Y], v[ANGLE])
    rays = depth_rays(depth, c.ray_pixels, c.depth_lut)
    done = c.ends_on_no_ammo and int(v[SHELLS]) <= 0
    return learn_step(c, v, kind, distance, bearing, miss, age, rays, done, False, alpha, epsilon)


class CompiledSteps:
    """The compiled steps of `agent` and its `modules` on `session`, episode after
    episode: `start` after an episode's first action, then `engine_step(arrays, ...)`
    per step, `end` on the terminal observation, `close` when the episode stops.

    learn: training (obey statistics, TD updates, the agent's returns and generator);
    else frozen, drawing from `rng`, with scratch returns of its own.
    """

    def __init__(
        self,
        session: GameSession,
        modules: list[Module],
        agent: ModularAgent,
        encoder: FeatureEncoder,
        *,
        learn: bool = True,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.session, self.encoder = session, encoder
        self._modules, self._agent, self._learn = modules, agent, learn
        fields = step_fields(agent, modules, encoder, learn=learn, rng=rng)
        fields.update(
            var_index=session.var_index,
            ray_pixels=session.ray_pixels,
            depth_lut=DEPTH_LUT,
            ends_on_no_ammo=session.ends_on_no_ammo,
            memory=session.memory,
            memory_rule=session.memory_rule,
        )
        self._fields = fields  # the structref's own buffers, readable from Python
        self.arrays = new_episode_arrays(fields)
        _warm_up(fields, session)

    def start(self, obs: Observation, action: int) -> None:
        """A new episode, standing at obs with its first action (chosen by the agent)."""
        for circle, m in zip(self._fields["circles"], self._modules, strict=True):
            circle[:] = m.circle  # as the modules' reset(obs) set it
        start_episode(self._fields, obs, self.encoder.encode(obs), action)

    def end(self, obs: Observation, alpha: float) -> None:
        """The terminal observation (the engine's episode is over): its rewards, and
        with learning the terminal update."""
        learn_step(
            self.arrays, variables_of(obs), _NO_KINDS, _NO_FLOATS, _NO_FLOATS, _NO_FLOATS,
            _NO_AGES, obs.rays, True, obs.end_reason == "death", alpha, 0.0,
        )  # fmt: skip

    def check(self, answer: int) -> None:
        """Raise the error a negative answer of engine_step names, unless it is END."""
        if answer >= 0 or answer == END:
            return
        features_of(self._modules, self.session.observe())  # raises, naming the module
        raise QdError(f"compiled step failed (answer {answer})")

    def tally(self) -> dict[str, float]:
        """The episode's tally so far (compiled_step.TALLY)."""
        return dict(zip(TALLY, self._fields["tally"].tolist(), strict=True))

    def close(self, *, ended: bool) -> None:
        """Hand the episode back: the modules' circles, and a learning agent's position
        (s and its action, or none once the episode has ended)."""
        f = self._fields
        for m, circle in zip(self._modules, f["circles"], strict=True):
            m.circle[:] = circle
        if not self._learn:
            return
        if ended:
            self._agent.continue_from(None, None)
        else:
            turn, action = f["cursor"].tolist()
            self._agent.continue_from(f["feats"][turn], action)


_warm = False


def _warm_up(fields: dict, session: GameSession) -> None:
    """Load (or compile) engine_step before the first step is timed, once per process
    (every EpisodeArrays has the same numba type): on copies of the arrays, frozen, with
    an empty state of the session's shapes."""
    global _warm
    if _warm:
        return
    scratch = {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in fields.items()}
    scratch.update(step_flags=0, end_flags=0, rng=np.random.default_rng(0))
    arrays = new_episode_arrays(scratch)
    variables = np.zeros(int(session.var_index.max()) + 1)
    depth = NO_DEPTH if session.ray_pixels.shape[0] == 0 else session.depth_like()
    engine_step(arrays, variables, NO_ROWS, depth, 0.0, 0.0)
    _warm = True
