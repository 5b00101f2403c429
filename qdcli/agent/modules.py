"""Modules (thesis 5.2, 5.3, Table 1; the thesis's five and any a config defines): what
each sees and what rewards it.

`step_events` turns two consecutive observations into what happened in the step
(pickups, kills, shots), from game-variable deltas only; its result is shared by every
module. A `Module` maps an observation to its active feature indices (agent/features.py)
and a step to its reward. Both rules are compiled (step_rules.py), so that the compiled
training step computes them exactly as these do; everything that depends only on the
config is precomputed in `Module.__init__`.
"""

from __future__ import annotations

from dataclasses import make_dataclass

import numpy as np

from qdcli.agent.features import (
    DistanceGridBinner,
    FeatureLayout,
    ObjectGridBinner,
    feature_layout,
)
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
            self._objects = ObjectGridBinner(
                max_r=grid.max_r,
                n_dist=grid.n_dist,
                n_angle=grid.n_angle,
                fov=fov,
                bias_index=self.layout.bias_index,
            )
        elif isinstance(grid, DistanceGrid):
            if cfg.ignore:
                raise QdError(f"{where}.ignore: a distance-grid module sees no objects")
            self._rays = DistanceGridBinner(
                rays=grid.rays,
                bins=grid.bins,
                max_dist=grid.max_dist,
                bias_index=self.layout.bias_index,
            )
        self._rules, self._offset_tables = self._ignore_tables(cfg, where)
        # The same tables as Python tuples of "seen" flags per Kind code (features()).
        self._seen_tables = tuple(
            tuple(v == 0 for v in table.tolist()) for table in self._offset_tables
        )
        # Bias-only / empty result shared by every step with nothing in view (read-only).
        self._nothing = np.array(
            [] if self.layout.bias_index is None else [self.layout.bias_index], np.int64
        )
        self._nothing.flags.writeable = False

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
    ) -> tuple[tuple[tuple[str, bool, float], ...], tuple[np.ndarray, ...]]:
        """Rules as (variable, is_ge, threshold), and per combination of active rules
        (bit i set = rule i holds) a Kind code -> binner offset table: 0 for a kind the
        module sees, the binner's drop offset for one it does not (never seen, or hidden
        by an active rule). A step then evaluates the rules on scalars and indexes once.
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
        if len(rules) > 8:  # 2**rules tables
            raise QdError(f"{where}.ignore: at most 8 rules, got {len(rules)}")
        if not self._is_object:
            return (), ()
        tables = []
        for active in range(1 << len(rules)):
            seen = np.zeros(len(Kind), np.bool_)
            seen[list(self.kinds)] = True
            for i, hidden in enumerate(hidden_by_rule):
                if active >> i & 1:
                    seen[list(hidden)] = False
            tables.append(np.where(seen, 0, self._objects.drop_offset).astype(np.int64))
        return tuple(rules), tuple(tables)

    def _active_rules(self, obs: Observation) -> int:
        """The combination of ignore rules that hold now (bit i = rule i)."""
        active = 0
        for bit, (variable, is_ge, threshold) in enumerate(self._rules):
            value = getattr(obs, variable)
            if (value >= threshold) if is_ge else (value <= threshold):
                active |= 1 << bit
        return active

    def _offset_table(self, obs: Observation) -> np.ndarray:
        """Kind code -> binner offset (see _ignore_tables) for the player's state now."""
        return self._offset_tables[self._active_rules(obs)]

    def seen_kinds(self, obs: Observation) -> tuple[Kind, ...]:
        """The kinds this module would see given the player's health / armor / shells."""
        if not self._is_object:
            return ()
        table = self._offset_table(obs)
        return tuple(k for k in self.kinds if table[k] == 0)

    def reset(self, obs: Observation) -> None:
        """Episode start: the displacement circle is centred on the player."""
        self.circle[:] = (obs.x, obs.y, 1.0)
        self.exploration_progress = 0.0

    def features(self, obs: Observation) -> np.ndarray:
        """Active feature indices (m,) int64, sorted, bias index last if on.

        The result may be a shared read-only array: do not write into it.
        """
        if not self._is_object:
            return self._ray_features(obs.rays)
        objects = obs.objects
        if objects.kind.shape[0] == 0:
            return self._nothing
        return self._object_features(
            objects.kind.tolist(), objects.distance.tolist(), objects.bearing.tolist(), obs
        )

    def _object_features(
        self, kinds: list[int], distance: list[float], bearing: list[float], obs: Observation
    ) -> np.ndarray:
        """features() of an object module, the visible objects given as Python lists."""
        # A few objects: plain Python beats numpy calls (see ObjectGridBinner).
        seen = self._seen_tables[self._active_rules(obs) if self._rules else 0]
        keep = [i for i, k in enumerate(kinds) if seen[k]]
        if not keep:
            return self._nothing
        if len(keep) < len(distance):
            distance = [distance[i] for i in keep]
            bearing = [bearing[i] for i in keep]
        return self._objects.active_lists(distance, bearing)

    def _ray_features(self, rays: np.ndarray) -> np.ndarray:
        if rays.shape[0] == 0:  # terminal observations may carry no rays
            return self._nothing
        if rays.shape[0] != self._rays.rays:
            raise QdError(
                f"module {self.name}: observation has {rays.shape[0]} rays, "
                f"config asks for {self._rays.rays}"
            )
        return self._rays.active(rays)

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
    """`[m.features(obs) for m in modules]`, the visible objects converted to Python
    lists once for all object modules (the training loop's per-step call)."""
    objects = obs.objects
    if objects.kind.shape[0] == 0:
        return [m._nothing if m._is_object else m._ray_features(obs.rays) for m in modules]
    lists = objects.kind.tolist(), objects.distance.tolist(), objects.bearing.tolist()
    return [
        m._object_features(*lists, obs) if m._is_object else m._ray_features(obs.rays)
        for m in modules
    ]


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
