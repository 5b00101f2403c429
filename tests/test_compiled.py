"""The compiled float functions give CPython's results bit for bit (qdcli/compiled.py),
and so does the label geometry built on them (world/engine_state.py)."""

import math
from pathlib import Path

import numba
import numpy as np
import pytest

import qdcli
from qdcli.compiled import KERNEL_SOURCES, hypot
from qdcli.world.engine_state import depth_rays, object_geometry
from qdcli.world.session import DEPTH_LUT


def _python_hypot(x, y):
    return np.array([math.hypot(a, b) for a, b in zip(x.tolist(), y.tolist(), strict=True)])


@numba.njit
def _hypots(x, y):
    out = np.empty(x.shape[0])
    for i in range(x.shape[0]):
        out[i] = hypot(x[i], y[i])
    return out


@pytest.mark.parametrize("scale", [1.0, 3000.0, 1e-300, 1e300])
def test_hypot_is_math_hypot_on_random_inputs(scale):
    rng = np.random.default_rng(int(math.log10(scale) + 400))
    x, y = rng.uniform(-scale, scale, (2, 200_000))
    assert np.array_equal(_hypots(x, y), _python_hypot(x, y))
    assert hypot(float(x[0]), float(y[0])) == math.hypot(x[0], y[0])  # called from Python


def test_hypot_special_values_are_math_hypots():
    special = [0.0, -0.0, math.inf, -math.inf, math.nan, 5e-324, 2.2e-308, 1e308, 3.0, -4.0]
    for x in special:
        for y in special:
            got, want = hypot(x, y), math.hypot(x, y)
            assert got == want or (math.isnan(got) and math.isnan(want)), (x, y)


def test_object_geometry_is_the_python_formula():
    """Distance and bearing of a label as GameSession.observe computed them in Python."""
    rng = np.random.default_rng(5)
    n = 50_000
    rows = np.stack(
        [rng.integers(1, 7, n), *rng.uniform(-4000, 4000, (2, n)), np.zeros(n), np.zeros(n),
         rng.integers(0, 3, n)], axis=1,
    )  # fmt: skip
    rows[:, 1:3] = np.round(rows[:, 1:3] * 16) / 16  # map units in 1/16ths, as the engine's
    x, y, angle = 123.5, -77.25, 271.40625
    kind, distance, bearing, miss, age = object_geometry(rows, x, y, angle)
    assert np.isinf(miss).all()  # nothing moves
    assert age.dtype == np.int32 and np.array_equal(age, rows[:, 5].astype(np.int32))
    want_d, want_b = [], []
    for _, lx, ly, *_ in rows.tolist():
        dx, dy = lx - x, ly - y
        want_d.append(math.hypot(dx, dy))
        want_b.append((math.degrees(math.atan2(dy, dx)) - angle + 180.0) % 360.0 - 180.0)
    assert kind.dtype == np.int8 and np.array_equal(kind, rows[:, 0].astype(np.int8))
    assert np.array_equal(distance, np.array(want_d, np.float32))
    assert np.array_equal(bearing, np.array(want_b, np.float32))
    assert bearing.min() >= -180.0 and bearing.max() < 180.0


def test_depth_rays_are_the_table_lookup():
    depth = np.random.default_rng(1).integers(0, 256, (120, 160)).astype(np.uint8)
    pixels = np.array([9608, 9626, 0, 120 * 160 - 1], np.int64)
    assert np.array_equal(depth_rays(depth, pixels, DEPTH_LUT), DEPTH_LUT[depth.ravel()[pixels]])
    assert depth_rays(np.zeros((0, 0), np.uint8), np.zeros(0, np.int64), DEPTH_LUT).shape == (0,)


def test_kernel_sources_are_every_file_with_compiled_functions():
    """The cache key covers every compiled function's source (compiled._SourceKeyedCache)."""
    root = Path(qdcli.__file__).parent
    with_jit = {
        p.relative_to(root).as_posix() for p in root.rglob("*.py") if "\n@jit" in p.read_text()
    }
    # and the tables the kernels bake in as constants
    assert with_jit | {"observation.py", "step_events.py"} == set(KERNEL_SOURCES)


def test_miss_is_how_close_a_line_of_flight_passes_and_inf_moving_away():
    # the player at the origin; objects 100 units east, flying west (straight at it),
    # west but 30 units north of the line, east (away), and still
    rows = np.array([
        [7, 100.0, 0.0, -20.0, 0.0, 0], [7, 100.0, 30.0, -20.0, 0.0, 0],
        [7, 100.0, 0.0, 20.0, 0.0, 0], [7, 100.0, 0.0, 0.0, 0.0, 0],
        [7, 100.0, 100.0, -10.0, -10.0, 0],
    ])  # fmt: skip
    miss = object_geometry(rows, 0.0, 0.0, 0.0)[3]
    assert miss[:4].tolist() == [0.0, 30.0, np.inf, np.inf]
    assert miss[4] == 0.0  # diagonally straight at the player
