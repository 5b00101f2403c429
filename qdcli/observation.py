"""What the game session hands to everything downstream: plain numpy data, no engine.

Only `world/` imports vizdoom; features, modules, agent and the seed loop see these types,
so they can be tested on hand-made observations.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np


@dataclass(frozen=True)
class ObjectKind:
    """A kind of object a module can see: the engine actor classes that are it, and the
    step event its pickup counts as (None: not an item)."""

    name: str  # as configs name it (a module's grid.kinds)
    actors: tuple[str, ...]  # engine actor class names (the labels buffer's object_name)
    pickup: str | None = None  # the step event taking one counts as (agent/step_events.py)


# Every kind an agent can tell apart: what our maps and ViZDoom's stock scenarios place
# (docs/extending.md). Our maps use subclasses QdShell/QdShellBox so that the map's "all
# items taken" ticker can count them (docs/engine.md); stock names are kept so that
# users' own WADs work too. Dead monsters are renamed "Dead<Name>" and are no kind.
# A new kind is one row here; codes follow the rows (0 is OTHER, never seen).
OBJECT_KINDS: tuple[ObjectKind, ...] = (
    ObjectKind("medikit", ("Medikit",), pickup="pickups_health"),
    ObjectKind("shell", ("Shell", "QdShell"), pickup="pickups_ammo"),
    ObjectKind("shellbox", ("ShellBox", "QdShellBox"), pickup="pickups_ammo"),
    ObjectKind("green_armor", ("GreenArmor",), pickup="pickups_armor"),
    ObjectKind("blue_armor", ("BlueArmor",), pickup="pickups_armor"),
    ObjectKind("imp", ("DoomImp", "PassiveImp")),
    # Projectiles are labelled actors too (a fireball on its way is in the labels buffer).
    ObjectKind("imp_fireball", ("DoomImpBall",)),
    ObjectKind(
        "monster_projectile",
        (
            "CacodemonBall",
            "BaronBall",
            "ArachnotronPlasma",
            "RevenantTracer",
            "FatShot",
            "Rocket",
            "PlasmaBall",
            "BFGBall",
        ),
    ),  # fmt: skip
    ObjectKind("zombie", ("ZombieMan", "ShotgunGuy", "ChaingunGuy", "WolfensteinSS")),
    ObjectKind("demon", ("Demon", "Spectre")),
    ObjectKind("flyer", ("LostSoul", "Cacodemon", "PainElemental")),
    ObjectKind(
        "big_monster",
        (
            "HellKnight",
            "BaronOfHell",
            "Arachnotron",
            "Revenant",
            "Fatso",
            "Archvile",
            "SpiderMastermind",
            "Cyberdemon",
        ),
    ),  # fmt: skip
    ObjectKind("health_bonus", ("Stimpack", "HealthBonus", "Soulsphere", "Megasphere")),
    ObjectKind("armor_bonus", ("ArmorBonus",)),
    ObjectKind(
        "other_ammo", ("Clip", "ClipBox", "RocketAmmo", "RocketBox", "Cell", "CellPack", "Backpack")
    ),  # fmt: skip
    ObjectKind(
        "weapon",
        (
            "Shotgun",
            "SuperShotgun",
            "Chaingun",
            "RocketLauncher",
            "PlasmaRifle",
            "BFG9000",
            "Chainsaw",
            "Pistol",
        ),
    ),  # fmt: skip
    ObjectKind("poison", ("Poison",)),  # health_gathering_supreme's vials (a custom actor)
)

Kind = IntEnum("Kind", {"OTHER": 0, **{k.name.upper(): i for i, k in enumerate(OBJECT_KINDS, 1)}})
Kind.__doc__ = "Object kinds by code (OBJECT_KINDS order from 1; OTHER = 0 is never seen)."

# Config files name kinds in lower case ("green_armor").
KIND_BY_CONFIG_NAME: dict[str, Kind] = {k.name: Kind[k.name.upper()] for k in OBJECT_KINDS}

# Engine actor names -> Kind.
KIND_BY_ACTOR: dict[str, Kind] = {
    actor: Kind[k.name.upper()] for k in OBJECT_KINDS for actor in k.actors
}
assert len(KIND_BY_ACTOR) == sum(len(k.actors) for k in OBJECT_KINDS), "an actor of two kinds"

# The step event a kind's pickup counts as, by Kind code.
PICKUP_EVENT_BY_KIND: dict[Kind, str] = {
    Kind[k.name.upper()]: k.pickup for k in OBJECT_KINDS if k.pickup is not None
}


@dataclass(frozen=True, slots=True)
class VisibleObjects:
    """Objects on screen this step, as parallel arrays (length = number of objects).

    kind: int8 `Kind` codes; distance: float32 map units from the player;
    bearing: float32 degrees relative to the view direction, in (-180, 180],
    positive = left of the screen centre. (No object ids: nothing read them, and collecting
    them cost ~4 us of a training step's ~30.)
    miss: float32, how close (map units) the object's line of flight passes the player
    if it is moving closer, inf if not (world/engine_state.py); None: not known (inf).
    age: int32 steps since the object was last on screen: 0 for what is in view, >= 1 for
    what the session's object memory re-projects from earlier steps; None: all 0.
    """

    kind: np.ndarray
    distance: np.ndarray
    bearing: np.ndarray
    miss: np.ndarray | None = None
    age: np.ndarray | None = None

    @staticmethod
    def empty() -> VisibleObjects:
        return VisibleObjects(
            kind=np.zeros(0, np.int8),
            distance=np.zeros(0, np.float32),
            bearing=np.zeros(0, np.float32),
            miss=np.zeros(0, np.float32),
            age=np.zeros(0, np.int32),
        )

    def __len__(self) -> int:
        return int(self.kind.shape[0])

    def misses(self) -> np.ndarray:
        """`miss`, inf where not known."""
        return np.full(len(self), np.inf, np.float32) if self.miss is None else self.miss

    def ages(self) -> np.ndarray:
        """`age`, 0 where not known."""
        return np.zeros(len(self), np.int32) if self.age is None else self.age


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


@dataclass(frozen=True)
class GameVariable:
    """A game variable the agent reads each step."""

    name: str  # the Observation field, and how configs name it (ignore rules, priorities)
    engine: str  # the ViZDoom GameVariable (SHOT_COUNTER: world/engine.py resolves it)
    integer: bool  # the Observation holds it as an int


# The game variables, in the order compiled code reads them (one float64 array). The
# engine setup, the session's state arrays and the compiled step's arrays are derived
# from this table; a new variable is a row here plus its Observation field above (the
# assertion below keeps the two together).
GAME_VARIABLES: tuple[GameVariable, ...] = (
    GameVariable("health", "HEALTH", integer=False),
    GameVariable("armor", "ARMOR", integer=False),
    GameVariable("shells", "AMMO3", integer=True),
    GameVariable("kills", "KILLCOUNT", integer=True),
    GameVariable("x", "POSITION_X", integer=False),
    GameVariable("y", "POSITION_Y", integer=False),
    GameVariable("angle", "ANGLE", integer=False),
    GameVariable("shots", "SHOT_COUNTER", integer=True),  # our maps' shot counter; 0 elsewhere
)
VARIABLES = tuple(v.name for v in GAME_VARIABLES)
VARIABLE_INDEX = {name: i for i, name in enumerate(VARIABLES)}
HEALTH, ARMOR, SHELLS, KILLS, X, Y, ANGLE, SHOTS = (
    VARIABLE_INDEX[n] for n in ("health", "armor", "shells", "kills", "x", "y", "angle", "shots")
)
_FIELDS = tuple(Observation.__dataclass_fields__)
assert _FIELDS[1 : 1 + len(VARIABLES)] == VARIABLES, "Observation's fields follow GAME_VARIABLES"


def variables_of(obs: Observation) -> np.ndarray:
    """An observation's game variables as float64 (VARIABLES order)."""
    return np.array([getattr(obs, name) for name in VARIABLES], np.float64)


_SET = tuple((name, Observation.__dict__[name].__set__) for name in _FIELDS)
_new = object.__new__
_set_kind, _set_distance, _set_bearing, _set_miss, _set_age = (
    VisibleObjects.__dict__[name].__set__ for name in ("kind", "distance", "bearing", "miss", "age")
)


def visible_objects(kind, distance, bearing, miss, age) -> VisibleObjects:
    """`VisibleObjects(...)` at a third of the cost (see `observation`)."""
    o = _new(VisibleObjects)
    _set_kind(o, kind)
    _set_distance(o, distance)
    _set_bearing(o, bearing)
    _set_miss(o, miss)
    _set_age(o, age)
    return o


def observation(*fields) -> Observation:
    """`Observation(...)` with every field given positionally, in field order (step, the
    GAME_VARIABLES, objects, rays, done, end_reason), at a third of the cost: the frozen
    dataclass's __init__ sets each slot through object.__setattr__, this sets the slots
    directly (the game session's Python path builds thousands a second)."""
    o = _new(Observation)
    for (_, setter), value in zip(_SET, fields, strict=True):
        setter(o, value)
    return o
