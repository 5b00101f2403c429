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
from qdcli.observation import HEALTH, SHOTS, VARIABLE_INDEX, X, Y
from qdcli.step_events import EVENTS, RULES

# Stock Doom amounts (docs/engine.md). Shells cap at 50 for a player without a backpack.
SHELL_CAP = 50
SHELL_AMOUNT = 4
SHELLBOX_AMOUNT = 20
MEDIKIT_AMOUNT = 25

# The event table as the compiled rules read it (baked in when compiled: step_events.py
# is among compiled.KERNEL_SOURCES).
_RISE, _FALL, _MEDIKITS, _ARMORS, _SHELLS = range(len(RULES))
_EVENT_RULE = np.array([RULES.index(e.rule) for e in EVENTS], np.int64)
_EVENT_VARIABLE = np.array([VARIABLE_INDEX[e.variable] for e in EVENTS], np.int64)
_EVENT_ON_DEATH = np.array([e.on_death for e in EVENTS], np.bool_)
N_EVENTS = len(EVENTS)

# A module's reward row: one weight per event (EVENTS order), then the shaping terms.
SHAPING_TERMS = ("living", "circle_radius", "circle_scale", "bump_penalty")
REWARD_COLUMNS = (*(e.name for e in EVENTS), *SHAPING_TERMS)
_LIVING, _RADIUS, _SCALE, _BUMP = range(N_EVENTS, N_EVENTS + len(SHAPING_TERMS))


@jit
def count_events(prev, v, died, out):
    """Write into out (N_EVENTS,) what happened between the game variables prev and v
    (VARIABLES order): step_events.EVENTS, each by its rule. died: the step ended in
    the player's death (then only on-death events count)."""
    dead = v[HEALTH] <= 0 or died
    for e in range(N_EVENTS):
        out[e] = 0.0
        if dead and not _EVENT_ON_DEATH[e]:
            continue
        i = _EVENT_VARIABLE[e]
        rule = _EVENT_RULE[e]
        if rule == _RISE:
            rise = int(v[i]) - int(prev[i])
            out[e] = rise if rise > 0 else 0
        elif rule == _FALL:
            now = v[i] if v[i] > 0 else 0.0
            fall = prev[i] - now
            out[e] = fall if fall > 0 else 0.0
        elif rule == _MEDIKITS:
            gain = v[i] - prev[i]
            out[e] = math.ceil(gain / MEDIKIT_AMOUNT) if gain > 0 else 0
        elif rule == _ARMORS:
            out[e] = 1 if v[i] > prev[i] else 0
        elif rule == _SHELLS:
            out[e] = _shell_pickups(int(prev[i]), int(v[i]), int(prev[SHOTS]), int(v[SHOTS]))


@jit
def _shell_pickups(prev_shells, shells, prev_shots, shots):
    """Shell / ShellBox pickups of a step: the rise plus the shells fired, decoded."""
    new_shots = shots - prev_shots
    new_shots = new_shots if new_shots > 0 else 0
    shell_gain = shells - prev_shells + new_shots
    if shell_gain <= 0:
        return 0
    if shells >= SHELL_CAP:
        return 1  # capped: the nominal amount is lost
    units = -(-shell_gain // SHELL_AMOUNT)  # whole 4-shell units: absorbs a drain
    boxes, loose = divmod(units, SHELLBOX_AMOUNT // SHELL_AMOUNT)
    return boxes + loose


@jit
def module_reward(row, circle, events, prev, v, rays, done, bump_threshold):
    """(reward, exploration progress) of one module for a step: see `Module.reward`.
    events (N_EVENTS,): count_events' counts; prev, v: the game variables.
    circle (3,): centre x, centre y, set (1.0) or not; moved in place. bump_threshold:
    in the rays' precision (a float32 ray compares with the float32 threshold)."""
    total = 0.0
    for e in range(N_EVENTS):
        if row[e] != 0.0 and events[e] != 0.0:
            total += row[e] * events[e]
    progress = 0.0
    if row[_RADIUS] > 0:
        prev_x, prev_y, x, y = prev[X], prev[Y], v[X], v[Y]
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
