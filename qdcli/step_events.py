"""What can happen in one learning step: the table of step events.

Every event is counted from two consecutive observations' game variables
(observation.GAME_VARIABLES), by a rule: the `rise` or `fall` of one variable, or one of
the decoding rules of agent/step_rules.py (pickups, which a variable's rise only hints
at). From this table come `StepEvents`, the episode tally, the episode log's columns,
the weights a module's reward may give (`[modules.<name>.reward]`, one key per event)
and the compiled step's arrays. A new event is one row here (plus, for a rule that is
neither a rise nor a fall, one branch in step_rules.count_events).
"""

from __future__ import annotations

from dataclasses import dataclass

from qdcli.observation import OBJECT_KINDS, VARIABLE_INDEX

# How an event is counted: the rise (or fall) of its variable, or a pickup decoding rule.
RULES = ("rise", "fall", "medikits", "armors", "shells")


@dataclass(frozen=True)
class StepEvent:
    name: str  # the reward key, the tally key and the episode log's column
    rule: str  # one of RULES
    variable: str  # the game variable the rule reads
    on_death: bool  # counted on the step the player dies (see below)
    doc: str


# On the step the player dies the terminal observation may carry the engine's reset or
# partial game variables, so a fall in health or shells there is not a shot or a pickup:
# only events marked on_death count then.
EVENTS: tuple[StepEvent, ...] = (
    StepEvent("kills", "rise", "kills", True, "monsters killed (the rise of the kill count)"),
    StepEvent(
        "shots",
        "rise",
        "shots",
        False,
        "shotgun shots fired: the rise of our maps' shot counter, which counts exactly the "
        "shells the shotgun fires and nothing a drain takes",
    ),  # fmt: skip
    StepEvent(
        "pickups_health",
        "medikits",
        "health",
        False,
        "medikits taken: a rise of g health is ceil(g / 25) (a medikit less a drain, or "
        "capped at 100, still counts as one)",
    ),  # fmt: skip
    StepEvent(
        "pickups_armor",
        "armors",
        "armor",
        False,
        "armors taken: any rise is one (Green sets 100, Blue 200)",
    ),  # fmt: skip
    StepEvent(
        "pickups_ammo",
        "shells",
        "shells",
        False,
        "Shell (4) / ShellBox (20) pickups: the rise plus the shells fired, in the fewest "
        "pickups of whole 4-shell units (a drain of up to 3 is absorbed); a rise that ends "
        "at the cap of 50 is one",
    ),  # fmt: skip
    StepEvent(
        "health_lost",
        "fall",
        "health",
        True,
        "points of health lost (down to 0), to anything: monsters, projectiles, a drain",
    ),  # fmt: skip
)

EVENT_NAMES = tuple(e.name for e in EVENTS)
EVENT_INDEX = {name: i for i, name in enumerate(EVENT_NAMES)}
# The events that are item pickups (a map's score rule counts them as `items`).
ITEM_EVENTS = tuple(n for n in EVENT_NAMES if any(k.pickup == n for k in OBJECT_KINDS))

for _e in EVENTS:
    assert _e.rule in RULES, _e
    assert _e.variable in VARIABLE_INDEX, _e
assert all(k.pickup in EVENT_INDEX for k in OBJECT_KINDS if k.pickup), "pickup of no event"
