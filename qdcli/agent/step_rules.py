"""What happened in a step and what each module earns for it, in compiled code: the one
implementation of `modules.step_events` and `Module.reward` (thin wrappers over these),
which the compiled training step (run/loop/compiled_steps.py) calls as they are.

A module's reward rule is one float64 row (`REWARD_COLUMNS`, built by
`Module.reward_row`); its displacement circle one float64 row (centre x, centre y,
whether set). Float operations run in the order the rules state, so a reward is the
same double whichever caller computes it.
"""

from __future__ import annotations

import math

import numpy as np

from qdcli.compiled import hypot, jit

# Stock Doom amounts (docs/engine.md). Shells cap at 50 for a player without a backpack.
SHELL_CAP = 50
SHELL_AMOUNT = 4
SHELLBOX_AMOUNT = 20
MEDIKIT_AMOUNT = 25

# Reward row columns. COUNTS_*: 1.0 when the module's kinds include that pickup kind.
REWARD_COLUMNS = (
    "pickup", "kill", "shot", "living", "circle_radius", "circle_scale", "bump_penalty",
    "counts_health", "counts_ammo", "counts_armor",
)  # fmt: skip
(_PICKUP, _KILL, _SHOT, _LIVING, _RADIUS, _SCALE, _BUMP, _HEALTH, _AMMO, _ARMOR) = range(10)


@jit
def count_events(prev_health, prev_armor, prev_shells, prev_kills, prev_shots, health, armor,
                 shells, kills, shots, died):  # fmt: skip
    """(pickups_health, pickups_ammo, pickups_armor, kills, shots) of a step: see
    `modules.step_events` for the rules."""
    new_kills = kills - prev_kills
    new_kills = new_kills if new_kills > 0 else 0
    if health <= 0 or died:
        return 0, 0, 0, new_kills, 0
    health_gain = health - prev_health
    pickups_health = math.ceil(health_gain / MEDIKIT_AMOUNT) if health_gain > 0 else 0
    pickups_armor = 1 if armor > prev_armor else 0
    new_shots = shots - prev_shots
    new_shots = new_shots if new_shots > 0 else 0
    shell_gain = shells - prev_shells + new_shots
    pickups_ammo = 0
    if shell_gain > 0:
        if shells >= SHELL_CAP:
            pickups_ammo = 1  # capped: the nominal amount is lost
        else:
            units = -(-shell_gain // SHELL_AMOUNT)  # whole 4-shell units: absorbs a drain
            boxes, loose = divmod(units, SHELLBOX_AMOUNT // SHELL_AMOUNT)
            pickups_ammo = boxes + loose
    return pickups_health, pickups_ammo, pickups_armor, new_kills, new_shots


@jit
def module_reward(row, circle, pickups_health, pickups_ammo, pickups_armor, kills, shots,
                  prev_x, prev_y, x, y, rays, done, bump_threshold):  # fmt: skip
    """(reward, exploration progress) of one module for a step: see `Module.reward`.
    circle (3,): centre x, centre y, set (1.0) or not; moved in place. bump_threshold:
    in the rays' precision (a float32 ray compares with the float32 threshold)."""
    total = 0.0
    if pickups_health or pickups_ammo or pickups_armor or kills or shots:
        if row[_HEALTH] or row[_AMMO] or row[_ARMOR]:
            pickups = 0
            if row[_HEALTH]:
                pickups += pickups_health
            if row[_AMMO]:
                pickups += pickups_ammo
            if row[_ARMOR]:
                pickups += pickups_armor
            total += row[_PICKUP] * pickups
        if row[_KILL]:
            total += row[_KILL] * kills
        if row[_SHOT]:
            total -= row[_SHOT] * shots
    progress = 0.0
    if row[_RADIUS] > 0:
        if not circle[2]:  # no reset(): start the circle where the step starts
            circle[0], circle[1], circle[2] = prev_x, prev_y, 1.0
        d_old = hypot(prev_x - circle[0], prev_y - circle[1])
        d_new = hypot(x - circle[0], y - circle[1])
        progress = (d_new - d_old) / row[_SCALE]
        if d_new > row[_RADIUS]:
            circle[0], circle[1] = x, y
    if row[_BUMP] and not done and rays.shape[0]:
        nearest = np.inf
        for r in rays:
            if r != r:  # a NaN ray: no bump (numpy's min would be NaN)
                nearest = np.inf
                break
            nearest = min(nearest, r)
        if nearest < bump_threshold:
            progress -= row[_BUMP]
    return total + progress - row[_LIVING], progress
