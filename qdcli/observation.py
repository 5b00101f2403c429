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
    positive = left of the screen centre; id: int32 engine object ids (stable in an episode).
    """

    kind: np.ndarray
    distance: np.ndarray
    bearing: np.ndarray
    id: np.ndarray

    @staticmethod
    def empty() -> VisibleObjects:
        return VisibleObjects(
            kind=np.zeros(0, np.int8),
            distance=np.zeros(0, np.float32),
            bearing=np.zeros(0, np.float32),
            id=np.zeros(0, np.int32),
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
