"""Modules (thesis 5.2, 5.3, Table 1; the thesis's five and any a config defines): what
each sees and what rewards it.

`step_events` turns two consecutive observations into what happened in the step
(pickups, kills, shots), from game-variable deltas only; its result is shared by every
module. A `Module` maps an observation to its active feature indices (agent/features.py)
and a step to its reward; `FeatureEncoder` gives every module's features at once, packed
for the agent. The rules are compiled (encoder.py, step_rules.py), so that the compiled
training step computes them exactly as these do; everything that depends only on the
config is precomputed in `Module.__init__`.
"""

from __future__ import annotations

from dataclasses import make_dataclass

import numpy as np

from qdcli.agent.encoder import (
    MAX_RULES,
    RAY_MISMATCH,
    GridTables,
    _encode,
    module_row,
    observation_arrays,
)
from qdcli.agent.features import FeatureLayout, feature_layout
from qdcli.agent.step_rules import N_EVENTS, REWARD_COLUMNS, count_events, module_reward
from qdcli.config import DistanceGrid, ModuleConfig, ObjectGrid
from qdcli.errors import QdError
from qdcli.observation import (
    KIND_BY_CONFIG_NAME,
    VARIABLE_INDEX,
    Kind,
    Observation,
    variables_of,
)
from qdcli.step_events import EVENT_INDEX, EVENT_NAMES

_FLOAT32 = np.dtype(np.float32)
_RULE_OPS = (">=", "<=")

# What happened during one learning step: a count (>= 0) per step event, as attributes
# named by step_events.EVENTS.
StepEvents = make_dataclass(
    "StepEvents", [(name, float, 0) for name in EVENT_NAMES], frozen=True, slots=True
)
StepEvents.__doc__ = "What happened during one learning step (step_events.EVENTS, counts >= 0)."
_NO_EVENTS = StepEvents()


def step_events(prev: Observation, obs: Observation) -> StepEvents:
    """What happened between `prev` and `obs`, from game-variable deltas: every event of
    step_events.EVENTS by its rule (agent/step_rules.count_events, which the compiled
    step runs too).

    Assumptions (our maps; docs/engine.md): health, armor and shells only rise by pickups;
    a map may drain them slowly (at most a few units per step). A shell is spent 3 tics
    after ATTACK is pressed, so with frameskip 3 a shot lands in the step after its
    ATTACK. On the step the player dies only the events marked on_death count.
    """
    counts = np.zeros(N_EVENTS)
    count_events(variables_of(prev), variables_of(obs), obs.end_reason == "death", counts)
    if not counts.any():
        return _NO_EVENTS
    return StepEvents(*(int(c) if c.is_integer() else c for c in counts.tolist()))


def _kinds(names: tuple[str, ...], where: str) -> tuple[Kind, ...]:
    unknown = [n for n in names if n not in KIND_BY_CONFIG_NAME]
    if unknown:
        known = ", ".join(KIND_BY_CONFIG_NAME)
        raise QdError(f"{where}: unknown kind {unknown[0]!r} (known: {known})")
    return tuple(KIND_BY_CONFIG_NAME[n] for n in names)


class Module:
    """One module: its features (what it sees) and its reward (Table 1).

    Built from its config, the game's horizontal field of view (degrees) and whether
    the constant bias feature is on. Object modules (ObjectGrid) see the visible
    objects of their kinds, minus those their ignore rules hide given the player's
    health / armor / shells; the exploration module (DistanceGrid) sees the depth rays.

    State: the displacement-circle centre (set by `reset`, moved by `reward`) and
    `exploration_progress`: the circle and bump terms of the last `reward` call, i.e.
    the exploration reward without the living penalty (0.0 for object modules). The
    runner adds it up as the navigation map's score.
    """

    def __init__(self, cfg: ModuleConfig, fov: float, bias: bool) -> None:
        self.name = cfg.name
        self.config = cfg
        self.fov = float(fov)
        self.layout: FeatureLayout = feature_layout(cfg.grid, bias=bias)
        self.n_features = self.layout.size
        where = f"modules.{cfg.name}"

        grid = cfg.grid
        self._is_object = isinstance(grid, ObjectGrid)
        self.kinds: tuple[Kind, ...] = ()
        if self._is_object:
            self.kinds = _kinds(grid.kinds, f"{where}.grid.kinds")
        elif not isinstance(grid, DistanceGrid):
            raise QdError(f"{where}.grid: unknown grid type {type(grid).__name__}")
        elif cfg.ignore:
            raise QdError(f"{where}.ignore: a distance-grid module sees no objects")
        self._rules, self._seen_tables = self._ignore_tables(cfg, where)
        # This module's binning as encoder tables (FeatureEncoder stacks every module's).
        self.table_row = module_row(
            grid, self.fov, self.layout.bias_index, self._rules, self._seen_tables
        )
        self._tables = GridTables([self.table_row]).arrays
        self._out = np.zeros(1 + self.n_features, np.int64)

        reward = cfg.reward
        if reward.circle_radius > 0 and reward.circle_scale <= 0:
            raise QdError(f"{where}.reward.circle_scale must be > 0, got {reward.circle_scale}")
        # The reward rule as step_rules reads it (REWARD_COLUMNS): a weight per event,
        # then the shaping terms.
        self.reward_row = np.zeros(len(REWARD_COLUMNS))
        for event, weight in reward.events.items():
            self.reward_row[EVENT_INDEX[event]] = weight
        self.reward_row[N_EVENTS:] = (
            reward.living,
            reward.circle_radius,
            reward.circle_scale,
            reward.bump_penalty,
        )
        assert self.reward_row.shape == (len(REWARD_COLUMNS),)
        self.bump_threshold = float(reward.bump_threshold)
        # Rays are float32, and numpy compares a float32 with a Python float in float32:
        # the threshold as the float32 it becomes there (exact as a Python float).
        self.bump_threshold32 = float(np.float32(self.bump_threshold))
        self.circle = np.zeros(3)  # the displacement circle: centre x, y, set (step_rules)
        self.exploration_progress = 0.0

    def _ignore_tables(
        self, cfg: ModuleConfig, where: str
    ) -> tuple[tuple[tuple[str, bool, float], ...], tuple[tuple[bool, ...], ...]]:
        """Rules as (variable, is_ge, threshold), and per combination of active rules
        (bit i set = rule i holds) a seen flag per Kind code: the kinds the module sees
        minus those an active rule hides. A step then evaluates the rules on scalars and
        indexes once.
        """
        rules = []
        hidden_by_rule = []
        for i, rule in enumerate(cfg.ignore):
            at = f"{where}.ignore[{i}]"
            if rule.variable not in VARIABLE_INDEX:
                known = ", ".join(VARIABLE_INDEX)
                raise QdError(f"{at}.variable must be one of {known}, got {rule.variable!r}")
            if rule.op not in _RULE_OPS:
                raise QdError(f"{at}.op must be one of {_RULE_OPS}, got {rule.op!r}")
            kinds = _kinds(rule.kinds, f"{at}.kinds") or self.kinds
            stray = [k.name.lower() for k in kinds if k not in self.kinds]
            if stray:
                raise QdError(f"{at}.kinds: {stray[0]!r} is not seen by this module")
            rules.append((rule.variable, rule.op == ">=", float(rule.threshold)))
            hidden_by_rule.append(kinds)
        if len(rules) > MAX_RULES:  # 2**rules tables
            raise QdError(f"{where}.ignore: at most {MAX_RULES} rules, got {len(rules)}")
        if not self._is_object:
            return (), ()
        tables = []
        for active in range(1 << len(rules)):
            seen = np.zeros(len(Kind), np.bool_)
            seen[list(self.kinds)] = True
            for i, hidden in enumerate(hidden_by_rule):
                if active >> i & 1:
                    seen[list(hidden)] = False
            tables.append(tuple(seen.tolist()))
        return tuple(rules), tuple(tables)

    def _active_rules(self, obs: Observation) -> int:
        """The combination of ignore rules that hold now (bit i = rule i)."""
        active = 0
        for bit, (variable, is_ge, threshold) in enumerate(self._rules):
            value = getattr(obs, variable)
            if (value >= threshold) if is_ge else (value <= threshold):
                active |= 1 << bit
        return active

    def seen_kinds(self, obs: Observation) -> tuple[Kind, ...]:
        """The kinds this module would see given the player's health / armor / shells."""
        if not self._is_object:
            return ()
        seen = self._seen_tables[self._active_rules(obs)]
        return tuple(k for k in self.kinds if seen[k])

    def reset(self, obs: Observation) -> None:
        """Episode start: the displacement circle is centred on the player."""
        self.circle[:] = (obs.x, obs.y, 1.0)
        self.exploration_progress = 0.0

    def features(self, obs: Observation) -> np.ndarray:
        """Active feature indices (m,) int64, sorted, bias index last if on (a new array)."""
        n = _encode(*self._tables, *observation_arrays(obs), self._out)
        if n == RAY_MISMATCH:
            raise QdError(
                f"module {self.name}: observation has {obs.rays.shape[0]} rays, "
                f"config asks for {self.config.grid.rays}"
            )
        return self._out[1:n].copy()

    def reward(self, prev: Observation, obs: Observation, events: StepEvents) -> float:
        """This module's reward for the step prev -> obs (Table 1).

        Σ weight x count over the step events its config weighs - living, plus for a
        module with a displacement circle (circle_radius > 0) the change in distance to
        the centre / circle_scale, after which the centre moves to the player if the
        player is farther than circle_radius; minus bump_penalty if any ray of `obs` is
        closer than bump_threshold (never on a terminal observation). Also sets
        `exploration_progress` = the reward without the living penalty, and without the
        event terms (the navigation map's per-step score).
        """
        rays = obs.rays
        threshold = self.bump_threshold32 if rays.dtype == np.float32 else self.bump_threshold
        counts = np.array([getattr(events, name) for name in EVENT_NAMES], np.float64)
        reward, self.exploration_progress = module_reward(
            self.reward_row, self.circle, counts, variables_of(prev), variables_of(obs), rays,
            bool(obs.done), threshold,
        )  # fmt: skip
        return reward

    @property
    def circle_centre(self) -> tuple[float, float] | None:
        """The displacement-circle centre (map units), None before the first step."""
        x, y, is_set = self.circle.tolist()
        return (x, y) if is_set else None


def features_of(modules: list[Module], obs: Observation) -> list[np.ndarray]:
    """`[m.features(obs) for m in modules]`."""
    return [m.features(obs) for m in modules]


class FeatureEncoder:
    """The packed features of `modules` (in agent order) for an observation: the same as
    `kernels.pack(features_of(modules, obs))`, in one compiled call (encoder.py), whose
    tables (`tables`) the compiled training step reads too.

    `encode` writes into one of two buffers in turn, so its result stays valid until the
    call after next: long enough for the agent to keep s while it is given s'.
    """

    def __init__(self, modules: list[Module]) -> None:
        self._modules = modules
        self.tables = GridTables([m.table_row for m in modules]).arrays
        capacity = len(modules) + sum(m.n_features for m in modules)
        self._buffers = (np.zeros(capacity, np.int64), np.zeros(capacity, np.int64))
        self._turn = 0
        # Compile the kernel (or load it from the on-disk cache) now, not in the first
        # training step.
        empty = Observation(0, 0.0, 0.0, 0, 0, 0.0, 0.0, 0.0)
        _encode(*self.tables, *observation_arrays(empty), self._buffers[1])

    def encode(self, obs: Observation) -> np.ndarray:
        """Packed active indices of every module (kernels.pack's format)."""
        out = self._buffers[self._turn]
        self._turn ^= 1
        n = _encode(*self.tables, *observation_arrays(obs), out)
        if n == RAY_MISMATCH:
            features_of(self._modules, obs)  # raises the error naming the module
        return out[:n]


def explorer_module(modules: list[Module]) -> Module | None:
    """The module whose exploration progress is the navigation score, if any: the first
    with a displacement circle (the thesis's exploration module)."""
    return next((m for m in modules if m.config.reward.circle_radius > 0), None)


def build_modules(
    cfg_modules: dict[str, ModuleConfig], names: tuple[str, ...] | list[str], fov: float, bias: bool
) -> list[Module]:
    """The modules called `names`, in that order (the agent's module order)."""
    missing = [n for n in names if n not in cfg_modules]
    if missing:
        known = ", ".join(cfg_modules) or "none"
        raise QdError(f"unknown module {missing[0]!r} (configured: {known})")
    if len(set(names)) != len(names):
        raise QdError(f"module listed twice in {list(names)}")
    return [Module(cfg_modules[n], fov, bias) for n in names]
