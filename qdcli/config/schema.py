"""The configuration's schema: names, limits, and the frozen dataclasses every
part of qd reads (the class and field names are the interface)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

BUTTONS = ("ATTACK", "TURN_LEFT", "TURN_RIGHT", "MOVE_RIGHT", "MOVE_LEFT", "MOVE_FORWARD")
METHOD_NAMES = ("pretrain", "train", "rotate", "finetune", "finetune_rotate", "finetune_modules")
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
class GridSplit:
    """Feature interactions with a game variable: the module's grid is repeated once per
    interval of `variable` that the ascending breakpoints `at` make (len(at) + 1 copies),
    and a step's cells are those of the copy its value falls in (intervals [at[i-1],
    at[i]), so a value equal to a breakpoint is in the interval above it)."""

    variable: str  # a game variable (observation.VARIABLES)
    at: tuple[float, ...]  # ascending breakpoints, at least one


@dataclass(frozen=True)
class ObjectGrid:
    kinds: tuple[str, ...]  # observation.Kind config names this module sees
    max_r: float  # map units; objects farther away are dropped
    n_dist: int  # equal distance bins over [0, max_r]
    n_angle: int  # equal angle bins over the field of view [-fov/2, fov/2]
    # Object memory: objects seen in the last memory_steps steps, re-projected to where
    # the player is now, fill memory_bins angle sectors outside the field of view (0: off).
    memory_steps: int = 0
    memory_bins: int = 0
    # Coming at the player: a second copy of the grid for the objects whose line of flight
    # passes within approach_radius map units of the player (0: off; world/engine_state.py).
    approach_radius: float = 0.0
    split: GridSplit | None = None


@dataclass(frozen=True)
class DistanceGrid:
    rays: int  # depth samples along one screen row, evenly spaced across the width
    row: float  # the row, as a fraction of screen height from the top (0.5 = centre)
    bins: int  # equal distance bins over [0, max_dist]; farther counts as the last bin
    max_dist: float  # map units
    split: GridSplit | None = None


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
    """A module's reward per step: Σ weight x count over the step events it weighs
    (qdcli/step_events.py; e.g. {"kills": 100, "shots": -10}), plus the shaping terms."""

    events: dict[str, float] = field(default_factory=dict)  # event name -> weight per count
    living: float = 0.0  # per step (a penalty: positive number, subtracted)
    circle_radius: float = 0.0  # exploration displacement circle; 0 = no circle reward
    circle_scale: float = 100.0  # reward = change in distance to the centre / scale
    bump_threshold: float = 0.0  # map units; a ray closer than this is a bump
    bump_penalty: float = 0.0  # per step with a bump (positive number, subtracted)


SHAPING_KEYS = ("living", "circle_radius", "circle_scale", "bump_threshold", "bump_penalty")


@dataclass(frozen=True)
class ModuleConfig:
    name: str  # its key in the config's [modules] table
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
class Priority:
    """agent.priorities.<module>: at acting time the module's Q values (top_q: its values
    compared; w_learning: its W value; arbi_q: the arbiter's value of obeying it) count
    factor(variable) times, piecewise linear through the (value, factor) breakpoints `at`
    (values increasing, factors >= 0), constant beyond the ends (agent/arbitrators.py)."""

    module: str  # a module of the config
    variable: str  # a game variable (observation.VARIABLES), e.g. "health"
    at: tuple[tuple[float, float], ...]  # (value, factor) breakpoints


@dataclass(frozen=True)
class AgentConfig:
    gamma: float
    init_weight: float  # every weight starts here (thesis: 1.0)
    # Divide α by the number of active features of the module in s (α/‖x‖²). With raw
    # α=0.5 and several active binary features one update overshoots its target and
    # the weights diverge (measured: |w| ~ 1e110 after 30k health steps).
    normalize_alpha: bool = True
    arbitrator: str = "q_decomposition"  # a name in qdcli.agent.arbitrators.ARBITRATORS
    # A training episode cut by the map's timeout: false, the last step is terminal (no
    # bootstrap: the thesis's reading); true, a truncation (Pardo et al. 2018): the episode
    # stops one step before the engine's timeout, whose end gives no next state, after an
    # ordinary update that bootstraps from that state.
    bootstrap_on_timeout: bool = False
    # Acting only: module weights in the choice by a game variable; none = every module
    # counts once (agent/arbitrators.py, Priorities).
    priorities: tuple[Priority, ...] = ()


@dataclass(frozen=True)
class ExperimentRun:
    """One run of an experiment grid: results/<experiment>/<name>/."""

    name: str  # the run's folder name
    method: str  # one of EXPERIMENT_METHODS
    seeds: int  # seeds 0..seeds-1
    steps: int | None  # learning steps (per module for pretrain); None: the method's
    modules: tuple[str, ...]  # pretrain: the modules to pretrain (default all);
    # finetune_modules: the modules finetuned alone (the others play frozen in evaluation);
    # any other method: the agent's modules, a subset of the config's (default all)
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
    modules: dict[str, ModuleConfig]  # keyed by name, in the file's order (the agent's)
    maps: dict[str, MapConfig]
    pretrain_maps: dict[str, str]  # module name -> its single-task map
    methods: dict[str, MethodConfig]
    evaluation: EvalConfig
    experiment: ExperimentConfig | None = field(default=None, compare=False)

    @property
    def module_names(self) -> tuple[str, ...]:
        """The config's modules, in its order: the agent's module order."""
        return tuple(self.modules)

    @property
    def map_names(self) -> tuple[str, ...]:
        return tuple(self.maps)
