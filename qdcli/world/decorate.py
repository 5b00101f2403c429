"""DECORATE and MAPINFO text for the actors our maps need (no ACS compiler exists).

Every in-map mechanic is a DECORATE actor placed as a map thing:
- QdPlayer: the shotgun-only player class, its start health and shells from the map.
- QdShotgun: the stock shotgun counting its shots in QdShotCount, read by ViZDoom as
  the ammo of weapon slot SHOT_COUNTER_SLOT (ViZDoom has no shot variable).
- QdShell / QdShellBox: plain subclasses, so a ticker can count them (a `Shell`
  check would also match the shells the player carries and never reach zero).
- PassiveImp: an imp that roams with A_Wander and has no attack states.
- Drains: a ticker that every `every` tics gives the player a CustomInventory whose
  pickup takes `amount` of health, shells or armor, so every item stays collectable.
- Spawners: batch (N imps, the next N once none is alive) or timed (N at start,
  then one every `every` tics); a spawn onto a blocked spot moves to the next free
  spot, so every spawn arrives.
- Enders: Exit_Normal once no item (or no monster) of the map's classes is left.
- Random start: at tic 1, teleports the player to one of the start spots, picked
  with the engine's seeded RNG (so the episode seed decides it).

A map thing's first frame lasts a random 1..N tics (the engine desynchronises
animations), so every mechanic starts with a fixed 1-tic frame before its timing.

Pitfalls that segfault the engine (docs/engine.md): a state label named `Wait:`, several
frames on one line ending in `stop`, and a jump check on the frame it jumps to; every
check frame here is a separate 0-tic frame after a waiting frame.
"""

from __future__ import annotations

from dataclasses import dataclass

# doomednums of our own actors (free range above the stock games' numbers).
DOOMEDNUM = {
    "QdShell": 21001,
    "QdShellBox": 21002,
    "PassiveImp": 21003,
    "QdItemEnder": 21010,
    "QdMonsterEnder": 21011,
    "QdSpawner": 21020,
    "QdDrainHealth": 21030,
    "QdDrainShells": 21031,
    "QdDrainArmor": 21032,
    "QdRandomStart": 21040,
}
START_TID = 1000
"""TID of the TeleportDest at start spot 0; spot i has START_TID + i."""

# What each drain's pickup does to the player.
_DRAIN_ACTION = {
    "health": "DamageThing({amount}, 0)",  # ordinary damage: the player dies at 0
    "shells": 'A_TakeInventory("Shell", {amount})',
    "armor": 'A_TakeInventory("BasicArmor", {amount})',
}
DRAINS = tuple(_DRAIN_ACTION)

_MARKER = "+NOBLOCKMAP\n  +NOGRAVITY\n  +NOTONAUTOMAP\n  +DONTSPLASH"


@dataclass(frozen=True)
class Drain:
    """Take `amount` of `what` (health | shells | armor) from the player every `every` tics."""

    what: str
    amount: int
    every: int


@dataclass(frozen=True)
class Spawner:
    """kind: "batch" (`count` imps, the next `count` once none is alive) or "timed"
    (`count` at start, then one every `every` tics). spots: (x, y, angle) in map units
    and degrees. A batch fills spots from the first (the ones after the count-th are
    spares); a timed spawner cycles through them. A monster whose spot is blocked
    takes the next free one, so every spawn arrives (see `spawner`)."""

    kind: str
    monster: str  # actor class, e.g. "DoomImp"
    count: int
    every: int
    spots: tuple[tuple[int, int, int], ...]


def _actor(header: str, body: str) -> str:
    return f"actor {header}\n{{\n  {body}\n}}\n"


SHOT_COUNTER_SLOT = 9
"""Weapon slot whose ammo is the shot counter: ViZDoom's AMMO<slot> reads it."""


def player_class(health: int, shells: int) -> str:
    """The shotgun-only player: only slot 3, `health` at spawn (max 100), `shells` shells."""
    items = '  Player.StartItem "QdShotgun"\n'
    if shells:
        items += f'  Player.StartItem "Shell", {shells}\n'
    return (
        "actor QdPlayer : DoomPlayer\n{\n"
        f"  Health {health}\n  Player.MaxHealth 100\n"
        '  Player.DisplayName "QdPlayer"\n'
        f"{items}"
        "  Player.WeaponSlot 3, QdShotgun\n"
        f"  Player.WeaponSlot {SHOT_COUNTER_SLOT}, QdShotTally\n}}\n"
    )


def shot_counter() -> str:
    """The stock shotgun, counting its shots in QdShotCount (ViZDoom has no shot variable).

    QdShotgun's Fire state is the stock one plus two 0-tic frames on the tic of
    A_FireShotgun: when a shell is there to spend, give one QdShotCount. A drain that
    takes shells never touches it, and a Fire without a shell (the drain took the
    last one) counts nothing, as A_FireShotgun then fires nothing. QdShotCount is
    the ammo of QdShotTally, a weapon the player never owns, put in slot
    SHOT_COUNTER_SLOT only because ViZDoom's AMMO<n> reads the ammo of slot n's weapon.
    """
    return (
        "actor QdShotCount : Ammo\n{\n  +INVENTORY.IGNORESKILL\n"
        "  Inventory.MaxAmount 1000000\n  Ammo.BackpackMaxAmount 1000000\n}\n"
        'actor QdShotTally : Weapon\n{\n  Weapon.AmmoType "QdShotCount"\n}\n'
        "actor QdShotgun : Shotgun\n{\n  States\n  {\n  Fire:\n    SHTG A 3\n"
        '    SHTG A 0 A_JumpIfNoAmmo("Shoot")\n'
        '    SHTG A 0 A_GiveInventory("QdShotCount", 1)\n'
        "  Shoot:\n    SHTG A 7 A_FireShotgun\n    SHTG BC 5\n    SHTG D 4\n"
        "    SHTG CB 5\n    SHTG A 3\n    SHTG A 7 A_ReFire\n    Goto Ready\n  }\n}\n"
    )


def item_classes() -> str:
    return _actor(f"QdShell : Shell {DOOMEDNUM['QdShell']}", "") + _actor(
        f"QdShellBox : ShellBox {DOOMEDNUM['QdShellBox']}", ""
    )


def passive_imp() -> str:
    """An imp that wanders from its first tic and has no Melee/Missile state."""
    walk = "TROO AABBCCDD 3 A_Wander\n    Loop"
    return (
        f"actor PassiveImp : DoomImp {DOOMEDNUM['PassiveImp']}\n{{\n  States\n  {{\n"
        f"  Spawn:\n    {walk}\n  See:\n    {walk}\n"
        "  Melee:\n    Stop\n  Missile:\n    Stop\n  }\n}\n"
    )


def ender(name: str, classes: tuple[str, ...], radius: int, period: int = 4) -> str:
    """Exit_Normal once no actor of `classes` is within `radius` (every `period` tics)."""
    checks = "".join(
        f'    TNT1 A 0 A_CheckProximity("Idle", "{c}", {radius}, 1, CPXF_NOZ)\n' for c in classes
    )
    return (
        f"actor {name} {DOOMEDNUM[name]}\n{{\n  {_MARKER}\n  States\n  {{\n"
        f"  Spawn:\n    TNT1 A 1\n  Idle:\n    TNT1 A {period}\n{checks}"
        "    TNT1 A 0 Exit_Normal(0)\n    Stop\n  }\n}\n"
    )


def drain(d: Drain, radius: int) -> str:
    """A ticker giving the player `QdDrain<What>Item` every `d.every` tics."""
    what = d.what.capitalize()
    action = _DRAIN_ACTION[d.what].format(amount=d.amount)
    item = (
        f"actor QdDrain{what}Item : CustomInventory\n{{\n  +INVENTORY.ALWAYSPICKUP\n"
        f"  States\n  {{\n  Pickup:\n    TNT1 A 0 {action}\n    Stop\n  }}\n}}\n"
    )
    ticker = (
        f"actor QdDrain{what} {DOOMEDNUM['QdDrain' + what]}\n{{\n  {_MARKER}\n"
        f"  States\n  {{\n  Spawn:\n    TNT1 A 1\n  Drain:\n    TNT1 A {d.every}\n"
        f'    TNT1 A 0 A_RadiusGive("QdDrain{what}Item", {radius}, RGF_PLAYERS | RGF_NOSIGHT)\n'
        "    Loop\n  }\n}\n"
    )
    return item + ticker


def _spawn_frame(s: Spawner, origin: tuple[int, int], spot: tuple[int, int, int]) -> str:
    # SXF_ISTRACER: a monster that did arrive becomes the spawner's tracer, which is
    # how the spawner tells a spawn from a silent failure (a blocked spot).
    dx, dy = spot[0] - origin[0], spot[1] - origin[1]
    return (
        f'    TNT1 A 0 A_SpawnItemEx("{s.monster}", {dx}, {dy}, 0, 0, 0, 0, {spot[2]}, '
        "SXF_ABSOLUTEPOSITION | SXF_ABSOLUTEANGLE | SXF_ISTRACER)\n"
    )


def spawner(s: Spawner, radius: int) -> str:
    """The spawner actor; it stands at the first spot, offsets are relative to it.

    Every monster is placed by one routine: try its spot, then each following spot
    (cyclically) until one takes it; if every spot is blocked, wait a tic and try
    again. A_SpawnItemEx onto a blocked spot (a dying monster, the player) fails
    silently, so each try clears the tracer and checks it was set by the spawn.
    Rounds: a batch places `count` monsters from spot 0 (spots after the count-th
    are spares), then waits until none lives; a timed spawner places `count`, then
    one every `every` tics, the spot moving on by one per monster.
    """
    origin = s.spots[0][:2]
    n = len(s.spots)
    picks = "".join(
        f'    TNT1 A 0 A_JumpIf((user_spot + user_try) % {n} == {i}, "At{i}")\n'
        for i in range(n - 1)
    )
    ats = "".join(
        f"  At{i}:\n{_spawn_frame(s, origin, spot)}    Goto Placed\n"
        for i, spot in enumerate(s.spots)
    )
    if s.kind == "batch":
        # Wait while any monster lives (the check is a separate 0-tic frame), then
        # start the next batch at spot 0.
        after = (
            "  Hold:\n    TNT1 A 35\n"
            f'    TNT1 A 0 A_CheckProximity("Hold", "{s.monster}", {radius}, 1, CPXF_NOZ)\n'
            '    TNT1 A 0 A_SetUserVar("user_spot", 0)\n'
            f'    TNT1 A 0 A_SetUserVar("user_left", {s.count})\n'
            "    Goto Place\n"
        )
    else:
        after = f'  Timer:\n    TNT1 A {s.every} A_SetUserVar("user_left", 1)\n    Goto Place\n'
    body = (
        "  Spawn:\n    TNT1 A 1\n"  # one tic so the player exists before monsters
        f'    TNT1 A 0 A_SetUserVar("user_left", {s.count})\n'
        "  Place:\n"
        '    TNT1 A 0 A_SetUserVar("user_try", 0)\n'
        "  Try:\n"
        "    TNT1 A 0 A_RearrangePointers(AAPTR_DEFAULT, AAPTR_DEFAULT, AAPTR_NULL)\n"
        f"{picks}    Goto At{n - 1}\n{ats}"
        "  Placed:\n"
        '    TNT1 A 0 A_JumpIf(!IsPointerEqual(AAPTR_TRACER, AAPTR_NULL), "Arrived")\n'
        '    TNT1 A 0 A_SetUserVar("user_try", user_try + 1)\n'
        f'    TNT1 A 0 A_JumpIf(user_try < {n}, "Try")\n'
        '    TNT1 A 1 A_SetUserVar("user_try", 0)\n'  # every spot blocked: next tic
        "    Goto Try\n"
        "  Arrived:\n"
        f'    TNT1 A 0 A_SetUserVar("user_spot", (user_spot + 1) % {n})\n'
        '    TNT1 A 0 A_SetUserVar("user_left", user_left - 1)\n'
        '    TNT1 A 0 A_JumpIf(user_left > 0, "Place")\n'
        f"{after}"
    )
    return (
        f"actor QdSpawner {DOOMEDNUM['QdSpawner']}\n{{\n  {_MARKER}\n"
        "  var int user_spot;\n  var int user_try;\n  var int user_left;\n"
        "  States\n  {\n" + body + "  }\n}\n"
    )


def random_start(starts: tuple[tuple[int, int, int], ...], radius: int) -> str:
    """At tic 1, move the player to one of `starts` (x, y, angle), chosen uniformly.

    The ticker draws `random(0, n-1)` (the engine's seeded RNG) into a user variable
    and gives the player QdStart<i>, whose pickup teleports it to TeleportDest TID
    START_TID + i and turns it to the spot's angle. Teleport_NoFog with useangle 0
    keeps the angle but, unlike an angle-changing teleport, does not freeze the
    player for 18 tics; so the angle is set afterwards with A_SetAngle.
    """
    n = len(starts)
    items = "".join(
        f"actor QdStart{i} : CustomInventory\n{{\n  +INVENTORY.ALWAYSPICKUP\n"
        f"  States\n  {{\n  Pickup:\n    TNT1 A 0 Teleport_NoFog({START_TID + i}, 0, 0)\n"
        f"    TNT1 A 0 A_SetAngle({a})\n    Stop\n  }}\n}}\n"
        for i, (_, _, a) in enumerate(starts)
    )
    checks = "".join(f'    TNT1 A 0 A_JumpIf(user_spot == {i}, "Give{i}")\n' for i in range(n - 1))
    gives = "".join(
        f"  Give{i}:\n"
        f'    TNT1 A 0 A_RadiusGive("QdStart{i}", {radius}, RGF_PLAYERS | RGF_NOSIGHT)\n'
        "    Stop\n"
        for i in range(n)
    )
    ticker = (
        f"actor QdRandomStart {DOOMEDNUM['QdRandomStart']}\n{{\n  {_MARKER}\n"
        "  var int user_spot;\n"
        "  States\n  {\n  Spawn:\n    TNT1 A 1\n"
        f'    TNT1 A 0 A_SetUserVar("user_spot", random(0, {n - 1}))\n'
        f"{checks}    Goto Give{n - 1}\n{gives}"
        "  }\n}\n"
    )
    return items + ticker


def mapinfo() -> str:
    """MAPINFO selecting our player class (the only one the game offers)."""
    return 'gameinfo\n{\n  PlayerClasses = "QdPlayer"\n}\n'
