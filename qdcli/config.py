"""Experiment configuration: frozen dataclasses loaded from experiments/*.toml.

INTERFACE (shared by features, modules, agent, schedules, runner): the class and field
names below are fixed; the loader/validator is written below them.
"""

from __future__ import annotations

from dataclasses import dataclass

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
    """Episode score = items*picked + kills*killed + shots*shells_spent + exploration*R,
    where R is the exploration module's reward without the living penalty."""

    items: float = 0.0
    kills: float = 0.0
    shots: float = 0.0
    exploration: float = 0.0


@dataclass(frozen=True)
class MapConfig:
    name: str
    wad: str  # path relative to the repository root, e.g. "maps/validation.wad"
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
    name: str  # pretrain | train | rotate | finetune | finetune_rotate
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


@dataclass(frozen=True)
class Config:
    source: str  # the file it came from
    seeds: int
    checkpoint_every: int  # learning steps between checkpoints
    game: GameConfig
    agent: AgentConfig
    modules: dict[str, ModuleConfig]  # keyed by name, in MODULE_NAMES order
    maps: dict[str, MapConfig]
    pretrain_maps: dict[str, str]  # module name -> its single-task map
    methods: dict[str, MethodConfig]
    evaluation: EvalConfig
