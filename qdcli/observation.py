"""What the game session hands to everything downstream: plain numpy data, no engine.

Only `game.py` imports vizdoom; features, modules, agent and runner see these types,
so they can be tested on hand-made observations.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np


class Kind(IntEnum):
    """Object classes the agent can tell apart. OTHER is never seen by any module."""

    OTHER = 0
    MEDIKIT = 1
    SHELL = 2
    SHELLBOX = 3
    GREEN_ARMOR = 4
    BLUE_ARMOR = 5
    IMP = 6


# Config files name kinds in lower case ("green_armor").
KIND_BY_CONFIG_NAME: dict[str, Kind] = {k.name.lower(): k for k in Kind if k is not Kind.OTHER}

# Engine actor names -> Kind. Our maps use subclasses QdShell/QdShellBox so that the
# map's "all items taken" ticker can count them (docs/engine.md); stock names are kept so
# that users' own WADs work too. Dead monsters are renamed "Dead<Name>" -> OTHER.
KIND_BY_ACTOR: dict[str, Kind] = {
    "Medikit": Kind.MEDIKIT,
    "Shell": Kind.SHELL,
    "QdShell": Kind.SHELL,
    "ShellBox": Kind.SHELLBOX,
    "QdShellBox": Kind.SHELLBOX,
    "GreenArmor": Kind.GREEN_ARMOR,
    "BlueArmor": Kind.BLUE_ARMOR,
    "DoomImp": Kind.IMP,
    "PassiveImp": Kind.IMP,
}


@dataclass(frozen=True, slots=True)
class VisibleObjects:
    """Objects on screen this step, as parallel arrays (length = number of objects).

    kind: int8 `Kind` codes; distance: float32 map units from the player;
    bearing: float32 degrees relative to the view direction, in (-180, 180],
    positive = left of the screen centre. (No object ids: nothing read them, and collecting
    them cost ~4 us of a training step's ~30.)
    """

    kind: np.ndarray
    distance: np.ndarray
    bearing: np.ndarray

    @staticmethod
    def empty() -> VisibleObjects:
        return VisibleObjects(
            kind=np.zeros(0, np.int8),
            distance=np.zeros(0, np.float32),
            bearing=np.zeros(0, np.float32),
        )

    def __len__(self) -> int:
        return int(self.kind.shape[0])


@dataclass(frozen=True, slots=True)
class Observation:
    """The player's situation after one learning step (or at episode start).

    Game variables are as the engine reports them (health 0..100+, armor 0..200,
    shells 0..50, kills = monsters killed this episode). x, y in map units; angle in
    degrees, counter-clockwise, 0 = east. rays: float32 distances in map units at the
    depth-buffer sample points the config asks for (empty if none). `done` marks the
    terminal observation; `end_reason` is one of END_REASONS when done.
    """

    step: int
    health: float
    armor: float
    shells: int
    kills: int
    x: float
    y: float
    angle: float
    shots: int = 0  # shots fired this episode (our maps' shot counter; 0 on other WADs)
    objects: VisibleObjects = field(default_factory=VisibleObjects.empty)
    rays: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    done: bool = False
    end_reason: str | None = None


END_REASONS = ("death", "timeout", "all_items", "all_enemies", "no_ammo")

# The game variables as compiled code reads them: one float64 array in this order.
VARIABLES = ("health", "armor", "shells", "kills", "x", "y", "angle", "shots")
HEALTH, ARMOR, SHELLS, KILLS, X, Y, ANGLE, SHOTS = range(len(VARIABLES))


def variables_of(obs: Observation) -> np.ndarray:
    """An observation's game variables as float64 (VARIABLES order)."""
    return np.array([getattr(obs, name) for name in VARIABLES], np.float64)


_OBSERVATION_FIELDS = (
    "step", "health", "armor", "shells", "kills", "x", "y", "angle", "shots", "objects", "rays",
    "done", "end_reason",
)  # fmt: skip
_SET = tuple(Observation.__dict__[name].__set__ for name in _OBSERVATION_FIELDS)
_set_step, _set_health, _set_armor, _set_shells, _set_kills, _set_x, _set_y = _SET[:7]
_set_angle, _set_shots, _set_objects, _set_rays, _set_done, _set_end_reason = _SET[7:]
_new = object.__new__
_set_kind, _set_distance, _set_bearing = (
    VisibleObjects.__dict__[name].__set__ for name in ("kind", "distance", "bearing")
)


def visible_objects(kind, distance, bearing) -> VisibleObjects:
    """`VisibleObjects(...)` at a third of the cost (see `observation`)."""
    o = _new(VisibleObjects)
    _set_kind(o, kind)
    _set_distance(o, distance)
    _set_bearing(o, bearing)
    return o


def observation(step, health, armor, shells, kills, x, y, angle, shots, objects, rays, done,
                end_reason) -> Observation:  # fmt: skip
    """`Observation(...)` with every field given, in field order, at a third of the cost:
    the frozen dataclass's __init__ sets each slot through object.__setattr__, this sets
    the slots directly (the game session builds ~3000 a second)."""
    o = _new(Observation)
    _set_step(o, step)
    _set_health(o, health)
    _set_armor(o, armor)
    _set_shells(o, shells)
    _set_kills(o, kills)
    _set_x(o, x)
    _set_y(o, y)
    _set_angle(o, angle)
    _set_shots(o, shots)
    _set_objects(o, objects)
    _set_rays(o, rays)
    _set_done(o, done)
    _set_end_reason(o, end_reason)
    return o
