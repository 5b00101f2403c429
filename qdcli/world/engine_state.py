"""What an engine state says, as arrays, in compiled code: the one implementation of the
label geometry, shared by `GameSession.observe` and the compiled training step.

The session reads the engine's labels into rows (kind code, x, y): the engine's objects
can only be read from Python. Everything after that is here: distance and bearing from
the player (CPython's float results, bit for bit: qdcli/compiled.py), and the depth
rays of a uint8 depth buffer.
"""

from __future__ import annotations

import math

import numpy as np

from qdcli.compiled import hypot, jit

NO_ROWS = np.zeros((0, 3))  # no label of a kind we know
NO_DEPTH = np.zeros((0, 0), np.uint8)  # a session without a depth buffer


@jit
def object_geometry(rows, x, y, angle):
    """(kind int8, distance float32, bearing float32) of label rows (kind, x, y) seen
    from (x, y, angle): map units, and degrees in [-180, 180) relative to the view
    direction, positive to the left."""
    n = rows.shape[0]
    kind = np.empty(n, np.int8)
    distance = np.empty(n, np.float32)
    bearing = np.empty(n, np.float32)
    for i in range(n):
        dx = rows[i, 1] - x
        dy = rows[i, 2] - y
        kind[i] = np.int8(rows[i, 0])
        distance[i] = np.float32(hypot(dx, dy))
        bearing[i] = np.float32((math.degrees(math.atan2(dy, dx)) - angle + 180.0) % 360.0 - 180.0)
    return kind, distance, bearing


@jit
def depth_rays(depth, flat, lut):
    """The rays of a uint8 depth buffer: lut[depth.flat[flat]] (float32 map units)."""
    pixels = depth.ravel()
    rays = np.empty(flat.shape[0], np.float32)
    for i in range(flat.shape[0]):
        rays[i] = lut[pixels[flat[i]]]
    return rays
