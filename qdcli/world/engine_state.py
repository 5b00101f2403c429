"""What an engine state says, as arrays, in compiled code: the one implementation of the
label geometry, shared by `GameSession.observe` and the compiled training step.

The session reads the engine's labels into rows (kind code, x, y, velocity x, y, age;
ROW_COLUMNS): the engine's objects can only be read from Python. Everything after that
is here: the object memory (`remember`), distance, bearing and how close an object's
flight passes the player (CPython's float results, bit for bit: qdcli/compiled.py), and
the depth rays of a uint8 depth buffer.
"""

from __future__ import annotations

import math

import numpy as np

from qdcli.compiled import hypot, jit

# A label row: the kind code, the world position, the velocity (map units per tic), and
# the steps since it was on screen (0: in view now; remembered rows have no velocity).
ROW_COLUMNS = ("kind", "x", "y", "vx", "vy", "age")
NO_ROWS = np.zeros((0, len(ROW_COLUMNS)))  # no label of a kind we know
NO_DEPTH = np.zeros((0, 0), np.uint8)  # a session without a depth buffer
# A remembered object this close to the player is gone: taken, or walked over.
FORGET_WITHIN = 48.0  # map units: the player's radius 16 + an item's 20, and a step's margin
MEMORY_SLOTS = 64  # remembered objects at most (the oldest make room)


def new_memory() -> np.ndarray:
    """An empty object memory (rows of ROW_COLUMNS; kind 0 = a free slot)."""
    return np.zeros((MEMORY_SLOTS, len(ROW_COLUMNS)))


@jit
def _bearing(dx, dy, angle):
    return np.float32((math.degrees(math.atan2(dy, dx)) - angle + 180.0) % 360.0 - 180.0)


@jit
def object_geometry(rows, x, y, angle):
    """(kind int8, distance float32, bearing float32, miss float32, age int32) of label
    rows (ROW_COLUMNS) seen from (x, y, angle): map units, and degrees in [-180, 180)
    relative to the view direction, positive to the left. miss: for an object moving
    closer, the distance from the player to its line of flight (perpendicular); inf for
    one that is not (or does not move)."""
    n = rows.shape[0]
    kind = np.empty(n, np.int8)
    distance = np.empty(n, np.float32)
    bearing = np.empty(n, np.float32)
    miss = np.empty(n, np.float32)
    age = np.empty(n, np.int32)
    for i in range(n):
        dx = rows[i, 1] - x
        dy = rows[i, 2] - y
        kind[i] = np.int8(rows[i, 0])
        distance[i] = np.float32(hypot(dx, dy))
        bearing[i] = _bearing(dx, dy, angle)
        vx, vy = rows[i, 3], rows[i, 4]
        closing = -(dx * vx + dy * vy)  # > 0: moving towards the player
        speed = hypot(vx, vy)
        miss[i] = np.float32(abs(dx * vy - dy * vx) / speed) if closing > 0.0 else np.inf
        age[i] = np.int32(rows[i, 5])
    return kind, distance, bearing, miss, age


@jit
def remember(memory, rows, x, y, angle, half_fov, keep):
    """The object memory's step: rows (in view now) followed by the remembered objects
    that are still out of view, seen from (x, y, angle); memory is updated in place.

    A remembered object ages one step per call and is forgotten once older than `keep`
    steps, once its bearing is inside the field of view (|bearing| <= half_fov, in
    float32 as the grids compare: what is in view is what the labels show, so a taken
    item or a killed imp is gone), or once the player is within FORGET_WITHIN of it.
    Then what is in view now is remembered (age 0, no velocity), taking a free slot or
    the oldest one."""
    slots = memory.shape[0]
    kept = 0
    for i in range(slots):
        if memory[i, 0] == 0.0:
            continue
        memory[i, 5] += 1.0
        dx, dy = memory[i, 1] - x, memory[i, 2] - y
        b = _bearing(dx, dy, angle)
        if memory[i, 5] > keep or -half_fov <= b <= half_fov or hypot(dx, dy) < FORGET_WITHIN:
            memory[i, 0] = 0.0
        else:
            kept += 1
    n = rows.shape[0]
    out = np.empty((n + kept, rows.shape[1]))
    out[:n] = rows
    k = n
    for i in range(slots):
        if memory[i, 0] != 0.0:
            out[k] = memory[i]
            k += 1
    for r in range(n):
        slot, oldest = 0, -1.0
        for i in range(slots):
            if memory[i, 0] == 0.0:
                slot = i
                break
            if memory[i, 5] > oldest:
                slot, oldest = i, memory[i, 5]
        memory[slot] = rows[r]
        memory[slot, 3] = 0.0
        memory[slot, 4] = 0.0
        memory[slot, 5] = 0.0
    return out


@jit
def depth_rays(depth, flat, lut):
    """The rays of a uint8 depth buffer: lut[depth.flat[flat]] (float32 map units)."""
    pixels = depth.ravel()
    rays = np.empty(flat.shape[0], np.float32)
    for i in range(flat.shape[0]):
        rays[i] = lut[pixels[flat[i]]]
    return rays
