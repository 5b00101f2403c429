"""Experiment configuration: frozen dataclasses loaded from experiments/*.toml.

A config is named by a path or by the name of a shipped config (`thesis`, `quick`: the
package's `experiments/` folder, qdcli.data). A map's `wad` is a path relative to the
config file that names it, like `base`: the shipped configs say `../maps/<name>.wad`, so
they find the shipped maps, and the copies `qd init DIR` writes find DIR/maps/.

INTERFACE (shared by features, modules, agent, schedules, runner): the class and field
names below are fixed. Below them: `load_config` (TOML -> validated `Config`),
`override` (dotted-key changes, re-validated), `config_to_dict`/`dump_config` (the
resolved config as TOML, for run.toml).

Units: steps are learning steps (one step = `game.frameskip` tics), timeouts are tics
(35 tics = 1 s), distances are map units, angles degrees.
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NoReturn

import tomli_w

from qdcli.data import config_names, shipped_config
from qdcli.errors import QdError
from qdcli.observation import END_REASONS, KIND_BY_CONFIG_NAME

BUTTONS = ("ATTACK", "TURN_LEFT", "TURN_RIGHT", "MOVE_RIGHT", "MOVE_LEFT", "MOVE_FORWARD")
MODULE_NAMES = ("ammo", "health", "armor", "shooting", "exploration")
MAP_NAMES = (
    "health_gathering",
    "ammo_gathering",
    "armor_gathering",
    "shooting_practice",
    "navigation_practice",
    "deathmatch_practice",
    "validation",
)
METHOD_NAMES = ("pretrain", "train", "rotate", "finetune", "finetune_rotate", "finetune_modules")
# How modules combine into one agent (qdcli.agent.arbitrators); the first is the thesis's.
ARBITRATORS = ("q_decomposition", "modular_q", "top_q", "monolithic")
# ViZDoom's binary buttons (vizdoom.Button without the *_DELTA ones): the agent's
# actions are one-hot button presses, so only these make sense as actions.
BINARY_BUTTONS = (
    "ATTACK", "USE", "JUMP", "CROUCH", "TURN180", "ALTATTACK", "RELOAD", "ZOOM", "SPEED",
    "STRAFE", "MOVE_RIGHT", "MOVE_LEFT", "MOVE_BACKWARD", "MOVE_FORWARD", "TURN_RIGHT",
    "TURN_LEFT", "LOOK_UP", "LOOK_DOWN", "MOVE_UP", "MOVE_DOWN", "LAND",
    "SELECT_WEAPON1", "SELECT_WEAPON2", "SELECT_WEAPON3", "SELECT_WEAPON4",
    "SELECT_WEAPON5", "SELECT_WEAPON6", "SELECT_WEAPON7", "SELECT_WEAPON8",
    "SELECT_WEAPON9", "SELECT_WEAPON0", "SELECT_NEXT_WEAPON", "SELECT_PREV_WEAPON",
    "DROP_SELECTED_WEAPON", "ACTIVATE_SELECTED_ITEM", "SELECT_NEXT_ITEM",
    "SELECT_PREV_ITEM", "DROP_SELECTED_ITEM",
)  # fmt: skip
IGNORE_VARIABLES = ("health", "armor", "shells")
IGNORE_OPS = (">=", "<=")
GRID_TYPES = ("object", "distance")
DEFAULT_CONFIG = "thesis"  # a shipped config name


@dataclass(frozen=True)
class GameConfig:
    actions: tuple[str, ...]  # button names, one-hot, one per step; order = action index
    frameskip: int  # tics per learning step
    resolution: str  # vizdoom ScreenResolution name, e.g. "RES_160X120"
    episode_start_time: int  # tics skipped at episode start (inputs are frozen before)
    fov: float  # horizontal field of view, degrees


@dataclass(frozen=True)
class ObjectGrid:
    kinds: tuple[str, ...]  # observation.Kind config names this module sees
    max_r: float  # map units; objects farther away are dropped
    n_dist: int  # equal distance bins over [0, max_r]
    n_angle: int  # equal angle bins over the field of view [-fov/2, fov/2]


@dataclass(frozen=True)
class DistanceGrid:
    rays: int  # depth samples along one screen row, evenly spaced across the width
    row: float  # the row, as a fraction of screen height from the top (0.5 = centre)
    bins: int  # equal distance bins over [0, max_dist]; farther counts as the last bin
    max_dist: float  # map units


@dataclass(frozen=True)
class IgnoreRule:
    """While `variable` (health|armor|shells) `op` (">=" | "<=") `threshold`, the
    module does not see objects of `kinds` (empty tuple = all its kinds)."""

    variable: str
    op: str
    threshold: float
    kinds: tuple[str, ...]


@dataclass(frozen=True)
class RewardConfig:
    pickup: float = 0.0  # per pickup of one of the module's kinds
    kill: float = 0.0  # per monster killed
    shot: float = 0.0  # per shell spent (a penalty: positive number, subtracted)
    living: float = 0.0  # per step (a penalty: positive number, subtracted)
    circle_radius: float = 0.0  # exploration displacement circle; 0 = no circle reward
    circle_scale: float = 100.0  # reward = change in distance to the centre / scale
    bump_threshold: float = 0.0  # map units; a ray closer than this is a bump
    bump_penalty: float = 0.0  # per step with a bump (positive number, subtracted)


@dataclass(frozen=True)
class ModuleConfig:
    name: str  # one of MODULE_NAMES
    grid: ObjectGrid | DistanceGrid
    ignore: tuple[IgnoreRule, ...]
    reward: RewardConfig


@dataclass(frozen=True)
class ScoreRule:
    """Episode score = items*picked + kills*killed + shots*shells_spent + exploration*R
    + survival*seconds, where R is the exploration module's reward without the living
    penalty and seconds the episode's game time (35 tics a second)."""

    items: float = 0.0
    kills: float = 0.0
    shots: float = 0.0
    exploration: float = 0.0
    survival: float = 0.0  # points per second alive: a stock scenario's "stay alive" goal


@dataclass(frozen=True)
class MapConfig:
    name: str
    # Loaded from a file: absolute (a relative path is relative to the config file that
    # names it). Built from a dict: a relative path is relative to qdcli.data.data_root().
    wad: str
    lump: str  # map lump inside the wad, e.g. "MAP01"
    timeout: int  # tics; the engine ends the episode after this many
    ends_on: tuple[str, ...]  # subset of observation.END_REASONS
    score: ScoreRule
    purpose: str


@dataclass(frozen=True)
class Schedule:
    """Linear from `start` to `end` over the first `steps` learning steps, then `end`."""

    start: float
    end: float
    steps: int


@dataclass(frozen=True)
class MethodConfig:
    name: str  # pretrain | train | rotate | finetune | finetune_rotate | finetune_modules
    maps: tuple[str, ...]  # one map, or the rotation sequence
    episodes_per_map: int  # rotation: episodes on a map before switching (0 = one map)
    steps: int
    alpha: Schedule
    epsilon: Schedule
    bias: bool  # add the constant feature to every module


@dataclass(frozen=True)
class EvalConfig:
    map: str  # always "validation" in the thesis
    every: int  # learning steps between evaluations (and one before training)
    episodes: int
    epsilon: float
    pretrained_only_episodes: int


@dataclass(frozen=True)
class AgentConfig:
    gamma: float
    init_weight: float  # every weight starts here (thesis: 1.0)
    # Divide α by the number of active features of the module in s (α/‖x‖²). With raw
    # α=0.5 and several active binary features one update overshoots its target and
    # the weights diverge (measured: |w| ~ 1e110 after 30k health steps).
    normalize_alpha: bool = True
    arbitrator: str = "q_decomposition"  # one of ARBITRATORS (qdcli.agent.arbitrators)


@dataclass(frozen=True)
class ExperimentRun:
    """One run of an experiment grid: results/<experiment>/<name>/."""

    name: str  # the run's folder name
    method: str  # one of EXPERIMENT_METHODS
    seeds: int  # seeds 0..seeds-1
    steps: int | None  # learning steps (per module for pretrain); None: the method's
    modules: tuple[str, ...]  # pretrain: the modules to pretrain (default all five);
    # finetune_modules: the modules finetuned alone (the others play frozen in evaluation)
    from_run: str | None  # finetune*: the grid's pretrain run (TOML `from`)
    weights: str | None  # evaluate: the grid's training run whose weights are evaluated
    map: str | None  # evaluate: default evaluation.map; finetune_modules: its training map
    episodes: int | None  # evaluate: per seed; default evaluation.pretrained_only_episodes
    # split over the seeds
    # TOML `set`: config changes of this run alone, dotted key -> value (a nested table is
    # read as its dotted keys, merged like a `base` file); validated like the file.
    settings: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ExperimentConfig:
    """The `[experiment]` grid run by `qd experiment run`. Not a hyperparameter of any
    run: it is not part of Config equality nor of a run's run.toml."""

    name: str  # results/<name>/ holds the grid's runs
    runs: tuple[ExperimentRun, ...]  # in file order; run in dependency order
    steps_per_s: float  # training steps/s of one pinned worker (qd bench), for estimates
    eval_episode_steps: int  # assumed length of an evaluation episode, for estimates


@dataclass(frozen=True)
class Config:
    source: str = field(compare=False)  # the file it came from; not part of equality
    seeds: int
    checkpoint_every: int  # learning steps between checkpoints
    game: GameConfig
    agent: AgentConfig
    modules: dict[str, ModuleConfig]  # keyed by name, in MODULE_NAMES order
    maps: dict[str, MapConfig]
    pretrain_maps: dict[str, str]  # module name -> its single-task map
    methods: dict[str, MethodConfig]
    evaluation: EvalConfig
    experiment: ExperimentConfig | None = field(default=None, compare=False)


# --------------------------------------------------------------------------- reading

# ViZDoom's ScreenResolution names (checked against the installed vizdoom by a test), so
# that a typo fails on load instead of when the first seed starts the engine.
RESOLUTIONS = (
    "RES_160X120", "RES_200X125", "RES_200X150", "RES_256X144", "RES_256X160",
    "RES_256X192", "RES_320X180", "RES_320X200", "RES_320X240", "RES_320X256",
    "RES_400X225", "RES_400X250", "RES_400X300", "RES_512X288", "RES_512X320",
    "RES_512X384", "RES_640X360", "RES_640X400", "RES_640X480", "RES_800X450",
    "RES_800X500", "RES_800X600", "RES_1024X576", "RES_1024X640", "RES_1024X768",
    "RES_1280X720", "RES_1280X800", "RES_1280X960", "RES_1280X1024", "RES_1400X787",
    "RES_1400X875", "RES_1400X1050", "RES_1600X900", "RES_1600X1000", "RES_1600X1200",
    "RES_1920X1080",
)  # fmt: skip
_LUMP_NAME = re.compile(r"[A-Za-z0-9_]{1,8}")  # WAD directory entries hold 8 bytes
_MISSING: Any = object()


def _show(value: object) -> str:
    """A value as an error message quotes it: numbers plainly, anything else by repr."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list | tuple):
        return "an array"
    return repr(value)


class _Table:
    """One TOML table being read, with its file and dotted key for one-line errors."""

    def __init__(self, origin: str, path: str, data: object):
        self.origin = origin  # the file name (or "overrides") every error starts with
        self.path = path  # dotted key of this table; "" at the top
        if not isinstance(data, dict):
            self.fail(None, f"must be a table, got {_show(data)}")
        self.data: dict[str, Any] = data

    def key(self, name: str | None) -> str:
        if name is None:
            return self.path
        return f"{self.path}.{name}" if self.path else name

    def fail(self, name: str | None, problem: str) -> NoReturn:
        where = self.key(name)
        raise QdError(
            f"{self.origin}: {where}: {problem}" if where else f"{self.origin}: {problem}"
        )

    def only(self, *allowed: str) -> None:
        """Reject keys other than `allowed` (checked first: a typo explains a 'missing')."""
        for name in self.data:
            if name not in allowed:
                hint = difflib.get_close_matches(name, allowed, n=1)
                self.fail(name, "unknown key" + (f" (did you mean {hint[0]!r}?)" if hint else ""))

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        if name in self.data:
            return self.data[name]
        if default is _MISSING:
            self.fail(name, "missing")
        return default

    def _bounds(self, name: str, value: float, lo, hi, above, below) -> None:
        if lo is not None and value < lo:
            self.fail(name, f"must be >= {_show(lo)}, got {_show(value)}")
        if above is not None and value <= above:
            self.fail(name, f"must be > {_show(above)}, got {_show(value)}")
        if hi is not None and value > hi:
            self.fail(name, f"must be <= {_show(hi)}, got {_show(value)}")
        if below is not None and value >= below:
            self.fail(name, f"must be < {_show(below)}, got {_show(value)}")

    def number(self, name, *, lo=None, hi=None, above=None, below=None, default=_MISSING) -> float:
        value = self.raw(name, default)
        # bool is an int in Python, but `true` for a number is a mistake in a config.
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(name, f"must be a number, got {_show(value)}")
        if not math.isfinite(value):
            self.fail(name, f"must be a finite number, got {value}")
        self._bounds(name, value, lo, hi, above, below)
        return float(value)

    def integer(self, name, *, lo=None, hi=None, default=_MISSING) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(name, f"must be an integer, got {_show(value)}")
        if isinstance(value, float):
            # TOML reads 3e6 as a float; a whole number is what the user meant.
            if not (math.isfinite(value) and value.is_integer()):
                self.fail(name, f"must be an integer, got {_show(value)}")
            value = int(value)
        self._bounds(name, value, lo, hi, None, None)
        return value

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            self.fail(name, f"must be true or false, got {_show(value)}")
        return value

    def string(self, name: str, *, choices=None, what="value", default=_MISSING) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str):
            self.fail(name, f"must be a string, got {_show(value)}")
        if choices is not None and value not in choices:
            self.fail(name, f"unknown {what} {value!r} (known: {', '.join(choices)})")
        return value

    def strings(self, name: str, *, choices=None, what="value", nonempty=False) -> tuple[str, ...]:
        value = self.raw(name)
        if not isinstance(value, list | tuple):
            self.fail(name, f"must be an array of strings, got {_show(value)}")
        for i, item in enumerate(value):
            if not isinstance(item, str):
                self.fail(f"{name}[{i}]", f"must be a string, got {_show(item)}")
            if choices is not None and item not in choices:
                self.fail(f"{name}[{i}]", f"unknown {what} {item!r} (known: {', '.join(choices)})")
            if item in value[:i]:
                self.fail(f"{name}[{i}]", f"{item!r} is listed twice")
        if nonempty and not value:
            self.fail(name, "must not be empty")
        return tuple(value)

    def table(self, name: str, default: Any = _MISSING) -> _Table:
        return _Table(self.origin, self.key(name), self.raw(name, default))

    def tables(self, name: str) -> list[_Table]:
        """An array of tables (`[[name]]`); absent = empty."""
        value = self.raw(name, [])
        if not isinstance(value, list | tuple):
            self.fail(name, f"must be an array of tables, got {_show(value)}")
        return [_Table(self.origin, f"{self.key(name)}[{i}]", v) for i, v in enumerate(value)]


# --------------------------------------------------------------------------- building


def _game(t: _Table) -> GameConfig:
    t.only("actions", "frameskip", "resolution", "episode_start_time", "fov")
    return GameConfig(
        actions=t.strings("actions", choices=BINARY_BUTTONS, what="action", nonempty=True),
        frameskip=t.integer("frameskip", lo=1),
        resolution=t.string("resolution", choices=RESOLUTIONS, what="resolution"),
        episode_start_time=t.integer("episode_start_time", lo=0),
        fov=t.number("fov", above=0, below=180),
    )


def _agent(t: _Table) -> AgentConfig:
    t.only("gamma", "init_weight", "normalize_alpha", "arbitrator")
    return AgentConfig(
        gamma=t.number("gamma", lo=0, hi=1),
        init_weight=t.number("init_weight"),
        normalize_alpha=t.boolean("normalize_alpha"),
        arbitrator=t.string("arbitrator", choices=ARBITRATORS, what="arbitrator"),
    )


def _grid(t: _Table) -> ObjectGrid | DistanceGrid:
    grid_type = t.string("type", choices=GRID_TYPES, what="grid type")
    if grid_type == "object":
        t.only("type", "kinds", "max_r", "n_dist", "n_angle")
        return ObjectGrid(
            kinds=t.strings(
                "kinds", choices=tuple(KIND_BY_CONFIG_NAME), what="kind", nonempty=True
            ),
            max_r=t.number("max_r", above=0),
            n_dist=t.integer("n_dist", lo=1),
            n_angle=t.integer("n_angle", lo=1),
        )
    t.only("type", "rays", "row", "bins", "max_dist")
    return DistanceGrid(
        rays=t.integer("rays", lo=1),
        row=t.number("row", lo=0, hi=1),
        bins=t.integer("bins", lo=1),
        max_dist=t.number("max_dist", above=0),
    )


def _ignore_rule(t: _Table, module_kinds: tuple[str, ...]) -> IgnoreRule:
    t.only("variable", "op", "threshold", "kinds")
    return IgnoreRule(
        variable=t.string("variable", choices=IGNORE_VARIABLES, what="variable"),
        op=t.string("op", choices=IGNORE_OPS, what="op"),
        threshold=t.number("threshold"),
        # Only kinds the module sees can be hidden from it; [] = all of them.
        kinds=t.strings("kinds", choices=module_kinds, what="kind for this module"),
    )


def _reward(t: _Table) -> RewardConfig:
    t.only(*RewardConfig.__dataclass_fields__)
    d = RewardConfig()
    # Penalties are positive numbers that get subtracted: a negative one is a sign slip.
    return RewardConfig(
        pickup=t.number("pickup", default=d.pickup),
        kill=t.number("kill", default=d.kill),
        shot=t.number("shot", lo=0, default=d.shot),
        living=t.number("living", lo=0, default=d.living),
        circle_radius=t.number("circle_radius", lo=0, default=d.circle_radius),
        circle_scale=t.number("circle_scale", above=0, default=d.circle_scale),
        bump_threshold=t.number("bump_threshold", lo=0, default=d.bump_threshold),
        bump_penalty=t.number("bump_penalty", lo=0, default=d.bump_penalty),
    )


def _module(t: _Table, name: str) -> ModuleConfig:
    t.only("grid", "ignore", "reward")
    grid = _grid(t.table("grid"))
    kinds = grid.kinds if isinstance(grid, ObjectGrid) else ()
    ignore = tuple(_ignore_rule(rule, kinds) for rule in t.tables("ignore"))
    if ignore and isinstance(grid, DistanceGrid):
        t.fail("ignore", "a distance-grid module sees no objects, so it takes no ignore rules")
    return ModuleConfig(name=name, grid=grid, ignore=ignore, reward=_reward(t.table("reward", {})))


def _score(t: _Table) -> ScoreRule:
    t.only(*ScoreRule.__dataclass_fields__)
    return ScoreRule(**{k: t.number(k, default=0.0) for k in ScoreRule.__dataclass_fields__})


def parse_score_rule(text: str) -> ScoreRule:
    """`--score kills=100,items=10,shots=-10,survival=1`: a ScoreRule from `term=weight`
    pairs (terms not named weigh 0). Raises QdError naming the bad part."""
    weights: dict[str, float] = {}
    for part in (p.strip() for p in text.split(",")):
        name, sep, value = part.partition("=")
        name = name.strip()
        if not sep or name not in ScoreRule.__dataclass_fields__:
            terms = ", ".join(ScoreRule.__dataclass_fields__)
            raise QdError(f"--score: {part!r} is not TERM=WEIGHT with TERM one of {terms}")
        try:
            weight = float(value)
        except ValueError:
            raise QdError(f"--score: {name}: {value.strip()!r} is not a number") from None
        if not math.isfinite(weight):
            raise QdError(f"--score: {name}: must be finite, got {value.strip()}")
        if name in weights:
            raise QdError(f"--score: {name} given twice")
        weights[name] = weight
    return ScoreRule(**weights)


def _map(t: _Table, name: str) -> MapConfig:
    t.only("wad", "lump", "timeout", "ends_on", "score", "purpose")
    wad = t.string("wad")
    if not wad:
        t.fail("wad", "must be a path to a .wad file, got ''")
    lump = t.string("lump")
    if not _LUMP_NAME.fullmatch(lump):
        t.fail("lump", f"must be a WAD lump name (1-8 letters, digits or _), got {lump!r}")
    return MapConfig(
        name=name,
        wad=wad,
        lump=lump,
        timeout=t.integer("timeout", lo=1),
        ends_on=t.strings("ends_on", choices=END_REASONS, what="end reason", nonempty=True),
        score=_score(t.table("score", {})),
        purpose=t.string("purpose", default=""),
    )


def _schedule(t: _Table, method_steps: int) -> Schedule:
    t.only("start", "end", "steps")
    start = t.number("start", lo=0, hi=1)
    end = t.number("end", lo=0, hi=1)
    if end > start:
        t.fail("end", f"must be <= start ({_show(start)}): schedules only anneal, got {_show(end)}")
    # Omitted = anneal over the whole method (the thesis's alpha schedules).
    steps = t.integer("steps", lo=0, default=method_steps)
    if steps > method_steps:
        t.fail("steps", f"must be <= the method's steps ({method_steps}), got {steps}")
    return Schedule(start=start, end=end, steps=steps)


def _method(t: _Table, name: str, map_names: tuple[str, ...]) -> MethodConfig:
    t.only("maps", "episodes_per_map", "steps", "alpha", "epsilon", "bias")
    maps = t.strings("maps", choices=map_names, what="map")
    if not maps and name != "pretrain":
        t.fail("maps", "must name at least one map (only pretrain may leave it empty)")
    episodes_per_map = t.integer("episodes_per_map", lo=0, default=0)
    if len(maps) > 1 and episodes_per_map < 1:
        t.fail("episodes_per_map", f"must be >= 1 to rotate through {len(maps)} maps, got 0")
    steps = t.integer("steps", lo=0)
    return MethodConfig(
        name=name,
        maps=maps,
        episodes_per_map=episodes_per_map,
        steps=steps,
        alpha=_schedule(t.table("alpha"), steps),
        epsilon=_schedule(t.table("epsilon"), steps),
        bias=t.boolean("bias"),
    )


def _evaluation(t: _Table, map_names: tuple[str, ...]) -> EvalConfig:
    t.only("map", "every", "episodes", "epsilon", "pretrained_only_episodes")
    return EvalConfig(
        map=t.string("map", choices=map_names, what="map"),
        every=t.integer("every", lo=0),  # 0: only before and after training
        episodes=t.integer("episodes", lo=0),
        epsilon=t.number("epsilon", lo=0, hi=1),
        pretrained_only_episodes=t.integer("pretrained_only_episodes", lo=0),
    )


EXPERIMENT_METHODS = (*METHOD_NAMES, "evaluate")
FINETUNE_METHODS = ("finetune", "finetune_rotate", "finetune_modules")
# Not settable per run: the grid itself, provenance, and what a run's own keys say.
_UNSETTABLE = {"experiment": "the grid is not a run's setting", "meta": "provenance, not config",
               "seeds": "use the run's own `seeds` key"}  # fmt: skip
_RUN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def _run_name(t: _Table, name: str, what: str) -> str:
    value = t.string(name)
    if not _RUN_NAME.fullmatch(value):
        t.fail(name, f"must be a {what} (letters, digits, _ . -), got {value!r}")
    return value


def _settings_origin(t: _Table, run_name: str) -> str:
    """What a run's `set` errors start with: the file, the run and `set`."""
    return f"{t.origin}: {t.path} ({run_name}) set"


def _settings(t: _Table, run_name: str) -> dict[str, Any]:
    """A run's `set` table as dotted keys. A nested table stands for its dotted keys
    (`{ agent = { gamma = 0.95 } }` = `{ "agent.gamma" = 0.95 }`), as a `base` merge reads it."""
    out: dict[str, Any] = {}

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, dict) and value:
            for k, v in value.items():
                walk(f"{prefix}.{k}" if prefix else k, v)
        else:
            out[prefix] = value

    walk("", t.table("set").data)
    for key in out:
        top = key.split(".")[0]
        if top in _UNSETTABLE:
            where = _settings_origin(t, run_name)
            raise QdError(f"{where}: {key}: cannot be set per run ({_UNSETTABLE[top]})")
    return out


def _experiment_run(t: _Table, seeds: int, map_names: tuple[str, ...]) -> ExperimentRun:
    t.only(
        "name", "method", "seeds", "steps", "modules", "from", "weights", "map", "episodes", "set"
    )
    method = t.string("method", choices=EXPERIMENT_METHODS, what="method")
    allowed = {
        "steps": method != "evaluate",
        "modules": method in ("pretrain", "finetune_modules"),
        "from": method in FINETUNE_METHODS,
        "weights": method == "evaluate",
        "map": method in ("evaluate", "finetune_modules"),
        "episodes": method == "evaluate",
    }
    for key, ok in allowed.items():
        if key in t.data and not ok:
            t.fail(key, f"does not apply to method {method!r}")
    if method in FINETUNE_METHODS and "from" not in t.data:
        t.fail("from", f"missing: a {method} run starts from the grid's pretrain run")
    if method == "finetune_modules" and "modules" not in t.data:
        t.fail("modules", "missing: a finetune_modules run names the modules it finetunes alone")
    if method == "evaluate" and "weights" not in t.data:
        t.fail("weights", "missing: an evaluate run names the grid run whose weights it plays")
    name = _run_name(t, "name", "folder name")
    return ExperimentRun(
        name=name,
        method=method,
        seeds=t.integer("seeds", lo=1, default=seeds),
        steps=t.integer("steps", lo=0) if "steps" in t.data else None,
        modules=t.strings("modules", choices=MODULE_NAMES, what="module", nonempty=True)
        if "modules" in t.data
        else MODULE_NAMES,
        from_run=t.string("from") if "from" in t.data else None,
        weights=t.string("weights") if "weights" in t.data else None,
        map=t.string("map", choices=map_names, what="map") if "map" in t.data else None,
        episodes=t.integer("episodes", lo=1) if "episodes" in t.data else None,
        settings=_settings(t, name) if "set" in t.data else {},
    )


def _experiment(t: _Table, seeds: int, map_names: tuple[str, ...]) -> ExperimentConfig:
    t.only("name", "seeds", "steps_per_s", "eval_episode_steps", "runs")
    name = _run_name(t, "name", "folder name")
    seeds = t.integer("seeds", lo=1, default=seeds)
    steps_per_s = t.number("steps_per_s", above=0, default=1000.0)
    eval_episode_steps = t.integer("eval_episode_steps", lo=1, default=500)
    tables = t.tables("runs")
    if not tables:
        t.fail("runs", "must list at least one run ([[experiment.runs]])")
    runs = [_experiment_run(rt, seeds, map_names) for rt in tables]
    by_name: dict[str, ExperimentRun] = {}
    for rt, run in zip(tables, runs, strict=True):
        if run.name in by_name:
            rt.fail("name", f"{run.name!r} is listed twice")
        by_name[run.name] = run
    for rt, run in zip(tables, runs, strict=True):
        # What a finetune or evaluate run needs from the run it depends on.
        key, dep = ("from", run.from_run) if run.from_run else ("weights", run.weights)
        if dep is None:
            continue
        src = by_name.get(dep)
        if src is None:
            rt.fail(key, f"no run named {dep!r} in the grid (runs: {', '.join(by_name)})")
        if key == "from" and src.method != "pretrain":
            rt.fail(key, f"{dep!r} is a {src.method} run; finetuning starts from a pretrain run")
        if key == "from" and set(src.modules) != set(MODULE_NAMES):
            rt.fail(key, f"{dep!r} pretrains only {', '.join(src.modules)}; finetuning needs all")
        if key == "weights" and src.method == "evaluate":
            rt.fail(key, f"{dep!r} is an evaluate run: it has no weights")
        if run.seeds > src.seeds:
            rt.fail(
                "seeds",
                f"{run.seeds} seeds, but {dep!r} has only {src.seeds} (seed k uses its seed k)",
            )
    return ExperimentConfig(name, tuple(runs), steps_per_s, eval_episode_steps)


_TOP_KEYS = (
    "seeds", "checkpoint_every", "game", "agent", "modules", "maps", "pretrain_maps",
    "methods", "evaluation", "meta", "experiment",
)  # fmt: skip


def config_from_dict(data: dict[str, Any], origin: str, source: str | None = None) -> Config:
    """Validate a TOML-shaped dict (as `tomllib` returns it) into a `Config`.

    origin: what every error line starts with (a file name); source: `Config.source`
    (default: origin). A top-level `meta` table (provenance in run.toml) is ignored.
    Raises QdError naming `origin`, the dotted key and the problem.
    """
    top = _Table(origin, "", data)
    top.only(*_TOP_KEYS)
    if "meta" in data:
        top.table("meta")  # must be a table; its contents are not configuration

    # Read in the files' order (scalars, game, agent, modules, ...) so that the first
    # error reported is the first one a reader of the file meets.
    seeds = top.integer("seeds", lo=1)
    checkpoint_every = top.integer("checkpoint_every", lo=1)
    game = _game(top.table("game"))
    agent = _agent(top.table("agent"))

    modules_t = top.table("modules")
    modules_t.only(*MODULE_NAMES)
    modules = {name: _module(modules_t.table(name), name) for name in MODULE_NAMES}

    maps_t = top.table("maps")
    maps = {name: _map(maps_t.table(name), name) for name in maps_t.data}
    map_names = tuple(maps)
    if not maps:
        top.fail("maps", "must define at least one map")

    pretrain_t = top.table("pretrain_maps")
    pretrain_t.only(*MODULE_NAMES)
    pretrain_maps = {m: pretrain_t.string(m, choices=map_names, what="map") for m in MODULE_NAMES}

    methods_t = top.table("methods")
    methods_t.only(*METHOD_NAMES)
    methods = {m: _method(methods_t.table(m), m, map_names) for m in METHOD_NAMES}

    cfg = Config(
        source=origin if source is None else source,
        seeds=seeds,
        checkpoint_every=checkpoint_every,
        game=game,
        agent=agent,
        modules=modules,
        maps=maps,
        pretrain_maps=pretrain_maps,
        methods=methods,
        evaluation=_evaluation(top.table("evaluation"), map_names),
    )
    if "experiment" not in data:
        return cfg
    experiment = _experiment(top.table("experiment"), seeds, map_names)
    for i, run in enumerate(experiment.runs):
        if run.settings:  # each run's changes, validated like the file itself
            where = _settings_origin(_Table(origin, f"experiment.runs[{i}]", {}), run.name)
            override(cfg, run.settings, origin=where)
    return replace(cfg, experiment=experiment)


# --------------------------------------------------------------------------- files


def _read_toml(path: Path, shown: str) -> dict[str, Any]:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise QdError(
            f"{shown}: no such config file (shipped, by name: {', '.join(config_names())})"
        ) from None
    except IsADirectoryError:
        raise QdError(f"{shown}: is a directory, not a config file") from None
    except OSError as err:
        raise QdError(f"{shown}: cannot read ({err.strerror})") from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise QdError(f"{shown}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as err:
        raise QdError(f"{shown}: invalid TOML: {err}") from None


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """`over` on top of `base`: tables merge key by key, anything else (arrays too) replaces."""
    merged = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def is_config_name(text: str | Path) -> bool:
    """Whether `--config` text names a shipped config (`thesis`) rather than a file: no
    folder in it and no .toml suffix."""
    s = str(text)
    return bool(s) and "/" not in s and "\\" not in s and not s.endswith(".toml")


def config_file(text: str | Path) -> Path:
    """The file `--config` means: a path as given, or a shipped config's file."""
    return shipped_config(str(text)) if is_config_name(text) else Path(text)


def _anchor_wads(data: dict[str, Any], folder: Path) -> None:
    """Relative `maps.<name>.wad` paths of one file made absolute against its folder,
    before merging, so each path stays relative to the file that wrote it."""
    maps = data.get("maps")
    if not isinstance(maps, dict):
        return  # validation names the problem
    for table in maps.values():
        wad = table.get("wad") if isinstance(table, dict) else None
        if isinstance(wad, str) and wad and not Path(wad).is_absolute():
            table["wad"] = str((folder / wad).resolve())


def _resolve_file(path: Path, shown: str, chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """The file's table with its `base` chain merged underneath it."""
    data = _read_toml(path, shown)
    _anchor_wads(data, path.parent)
    if "base" not in data:
        return data
    base = data.pop("base")
    if not isinstance(base, str) or not base:
        raise QdError(f"{shown}: base: must be a config file name, got {_show(base)}")
    if is_config_name(base):  # a shipped config, e.g. base = "thesis"
        if base not in config_names():
            raise QdError(
                f"{shown}: base: no shipped config {base!r} "
                f"(shipped: {', '.join(config_names())}; or a path to a .toml file)"
            )
        base_path, base_shown = shipped_config(base), base
    else:
        base_path = path.parent / base  # relative to this file, so the pair moves together
        base_shown = str(Path(shown).parent / base)
    here = path.resolve()
    if base_path.resolve() in (*chain, here):
        raise QdError(f"{shown}: base: {base!r} leads back to itself")
    if not base_path.is_file():
        raise QdError(f"{shown}: base: no such config file {base_shown}")
    return _deep_merge(_resolve_file(base_path, base_shown, (*chain, here)), data)


def load_config(path: str | Path = DEFAULT_CONFIG) -> Config:
    """Read, merge (`base = "other.toml"`, relative to the file) and validate a config.

    path: a file (relative to the current directory) or a shipped config's name
    (`thesis`, `quick`; see `is_config_name`). Every problem (missing file,
    TOML syntax, unknown key, wrong type, value out of range, unknown name) raises one
    QdError line `<file>: <dotted.key>: <problem>`. Errors in a merged base file are
    reported against `path`, the file the user asked for.
    """
    shown = str(path)
    file = config_file(path)
    return config_from_dict(_resolve_file(file, shown), origin=shown, source=str(file))


# --------------------------------------------------------------------------- writing


def _grid_dict(grid: ObjectGrid | DistanceGrid) -> dict[str, Any]:
    if isinstance(grid, ObjectGrid):
        return {
            "type": "object",
            "kinds": list(grid.kinds),
            "max_r": grid.max_r,
            "n_dist": grid.n_dist,
            "n_angle": grid.n_angle,
        }
    return {
        "type": "distance",
        "rays": grid.rays,
        "row": grid.row,
        "bins": grid.bins,
        "max_dist": grid.max_dist,
    }


def _schedule_dict(s: Schedule) -> dict[str, Any]:
    return {"start": s.start, "end": s.end, "steps": s.steps}


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """The config as plain TOML-able data (every value explicit, no `base`, no `source`);
    `config_from_dict` of it gives back an equal Config."""
    g, e = cfg.game, cfg.evaluation
    return {
        "seeds": cfg.seeds,
        "checkpoint_every": cfg.checkpoint_every,
        "game": {
            "actions": list(g.actions),
            "frameskip": g.frameskip,
            "resolution": g.resolution,
            "episode_start_time": g.episode_start_time,
            "fov": g.fov,
        },
        "agent": {
            "gamma": cfg.agent.gamma,
            "init_weight": cfg.agent.init_weight,
            "normalize_alpha": cfg.agent.normalize_alpha,
            "arbitrator": cfg.agent.arbitrator,
        },
        "modules": {
            name: {
                "grid": _grid_dict(m.grid),
                "ignore": [
                    {
                        "variable": r.variable,
                        "op": r.op,
                        "threshold": r.threshold,
                        "kinds": list(r.kinds),
                    }
                    for r in m.ignore
                ],
                "reward": {k: getattr(m.reward, k) for k in RewardConfig.__dataclass_fields__},
            }
            for name, m in cfg.modules.items()
        },
        "maps": {
            name: {
                "wad": mp.wad,
                "lump": mp.lump,
                "timeout": mp.timeout,
                "ends_on": list(mp.ends_on),
                "score": {k: getattr(mp.score, k) for k in ScoreRule.__dataclass_fields__},
                "purpose": mp.purpose,
            }
            for name, mp in cfg.maps.items()
        },
        "pretrain_maps": dict(cfg.pretrain_maps),
        "methods": {
            name: {
                "maps": list(m.maps),
                "episodes_per_map": m.episodes_per_map,
                "steps": m.steps,
                "alpha": _schedule_dict(m.alpha),
                "epsilon": _schedule_dict(m.epsilon),
                "bias": m.bias,
            }
            for name, m in cfg.methods.items()
        },
        "evaluation": {
            "map": e.map,
            "every": e.every,
            "episodes": e.episodes,
            "epsilon": e.epsilon,
            "pretrained_only_episodes": e.pretrained_only_episodes,
        },
    }


def dump_config(cfg: Config, meta: dict[str, Any] | None = None) -> str:
    """TOML text of the resolved config (what run.toml holds); `load_config` reads it back.

    meta: optional provenance (package versions, git commit, command line) written as a
    top-level `[meta]` table, which the loader ignores. Values must be TOML-able.
    """
    data = config_to_dict(cfg)
    if meta:
        data["meta"] = meta
    header = f"# qd resolved configuration (from {cfg.source}); every hyperparameter of the run.\n"
    return header + tomli_w.dumps(data)


def _plain(value: object) -> object:
    """Tuples (as dataclasses hold them) as lists, so overrides look like parsed TOML."""
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def parse_set(items: list[str] | tuple[str, ...]) -> dict[str, object]:
    """`--set KEY=VALUE` texts as `override` changes. VALUE is read as a TOML value
    (`0.95`, `true`, `[1, 2]`, `"text"`); anything that is not one is taken as a plain
    string (`RES_320X240`). A relative path given for a map's `wad` is relative to the
    current folder. Validation is `override`'s, like a file's."""
    changes: dict[str, object] = {}
    for item in items:
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise QdError(f"--set {item!r}: expected KEY=VALUE, e.g. --set agent.gamma=0.95")
        try:
            value: object = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        parts = key.split(".")
        if len(parts) == 3 and parts[0] == "maps" and parts[2] == "wad" and isinstance(value, str):
            value = str(Path(value).resolve()) if value else value
        changes[key] = value
    return changes


def override(cfg: Config, changes: dict[str, object], *, origin: str = "overrides") -> Config:
    """A new, validated Config with dotted keys replaced, e.g. {"methods.train.steps": 1000}.

    Changing `methods.<m>.steps` rescales that method's alpha and epsilon windows by the
    same factor (unless the same call sets them), so a `--steps` run at a tiny scale
    anneals like the full one. Errors read `<origin>: <dotted.key>: <problem>`.
    """
    data = config_to_dict(cfg)
    for key, value in changes.items():
        parts = key.split(".")
        if not all(parts):
            raise QdError(f"{origin}: {key!r}: not a dotted key such as methods.train.steps")
        node = data
        for depth, part in enumerate(parts[:-1]):
            node = node.setdefault(part, {})  # a new table for a typo: reported as unknown
            if not isinstance(node, dict):
                raise QdError(f"{origin}: {'.'.join(parts[: depth + 1])}: is a value, not a table")
        node[parts[-1]] = _plain(value)

    for name, method in cfg.methods.items():
        new_steps = changes.get(f"methods.{name}.steps")
        if isinstance(new_steps, bool) or not isinstance(new_steps, int | float):
            continue  # not changed, or a bad value that validation will name
        for sched in ("alpha", "epsilon"):
            if f"methods.{name}.{sched}" in changes or f"methods.{name}.{sched}.steps" in changes:
                continue
            old = getattr(method, sched).steps
            table = data["methods"][name][sched]
            table["steps"] = round(old * new_steps / method.steps) if method.steps else new_steps
    new = config_from_dict(data, origin=origin, source=cfg.source)
    if new.experiment is None and cfg.experiment is not None:
        new = replace(new, experiment=cfg.experiment)  # the grid is not in config_to_dict
    return new
