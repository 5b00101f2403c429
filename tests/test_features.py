"""Object and distance grids, binned by hand.

The object grid used throughout: max_r 1000 in 4 distance bins of 250 units
((0, 250], (250, 500], (500, 750], (750, 1000]) and a 90-degree field of view in 3
angle bins of 30 degrees: 0 = left [15, 45], 1 = centre [-15, 15), 2 = right [-45, -15).
Cell = dist_bin * 3 + angle_bin.
"""

import math

import numpy as np
import pytest
from reference_binners import DistanceGridBinner, ObjectGridBinner

from qdcli.agent.features import feature_layout
from qdcli.config import DistanceGrid, ObjectGrid
from qdcli.errors import QdError

GRID = dict(max_r=1000.0, n_dist=4, n_angle=3, fov=90.0)


def object_grid(distance, bearing, *, max_r, n_dist, n_angle, fov):
    """Active cells of a one-off ObjectGridBinner (a module keeps its binner)."""
    binner = ObjectGridBinner(max_r=max_r, n_dist=n_dist, n_angle=n_angle, fov=fov)
    return binner.active(np.asarray(distance), np.asarray(bearing))


def distance_grid(rays, *, bins, max_dist):
    """Active cells of a one-off DistanceGridBinner, one per ray."""
    rays = np.asarray(rays)
    if rays.shape[0] == 0:
        return np.zeros(0, np.int64)
    return DistanceGridBinner(rays=rays.shape[0], bins=bins, max_dist=max_dist).active(rays)


def cells(distances, bearings, **grid):
    d = np.array(distances, np.float32)
    b = np.array(bearings, np.float32)
    return object_grid(d, b, **(grid or GRID)).tolist()


def test_object_at_distance_zero_straight_ahead_is_cell_1():
    assert cells([0.0], [0.0]) == [1]


def test_object_exactly_at_max_r_is_kept_in_the_last_bin():
    assert cells([1000.0], [0.0]) == [3 * 3 + 1]


def test_object_beyond_max_r_is_dropped():
    assert cells([1000.5], [0.0]) == []
    assert cells([5000.0, 100.0], [0.0, 0.0]) == [1]


def test_bearing_exactly_at_the_fov_edges_is_kept_in_the_edge_bins():
    # +45 = left edge -> angle bin 0; -45 = right edge -> angle bin 2.
    assert cells([100.0], [45.0]) == [0]
    assert cells([100.0], [-45.0]) == [2]


def test_bearing_outside_the_fov_or_behind_is_dropped():
    assert cells([100.0] * 5, [45.01, -45.01, 180.0, -179.9, 90.0]) == []


def test_interior_edges():
    # Distance bins are (lo, hi]: 250 is still bin 0, just above is bin 1.
    assert cells([250.0], [0.0]) == [1]
    assert cells([250.1], [0.0]) == [4]
    # A bearing on an interior edge goes to the bin on its left.
    assert cells([100.0], [15.0]) == [0]
    assert cells([100.0], [-15.0]) == [1]
    assert cells([100.0], [14.99]) == [1]


def test_two_objects_in_one_cell_give_one_index_and_output_is_sorted():
    # (100, 20) and (200, 30) share cell 0; (900, -30) is cell 11; (600, 0) is cell 7.
    got = object_grid(
        np.array([900.0, 100.0, 600.0, 200.0], np.float32),
        np.array([-30.0, 20.0, 0.0, 30.0], np.float32),
        **GRID,
    )
    assert got.dtype == np.int64
    assert got.tolist() == [0, 7, 11]


def test_empty_view_gives_no_indices():
    got = object_grid(np.zeros(0, np.float32), np.zeros(0, np.float32), **GRID)
    assert got.dtype == np.int64 and got.shape == (0,)


def test_binner_with_bias_and_drop_offset():
    binner = ObjectGridBinner(**GRID, bias_index=12)
    d = np.array([100.0, 600.0], np.float32)
    b = np.array([0.0, -30.0], np.float32)
    assert binner.active(d, b).tolist() == [1, 8, 12]
    drop_second = np.array([0, binner.drop_offset], np.int64)
    assert binner.active(d, b, drop_second).tolist() == [1, 12]
    assert binner.active(d, b, binner.drop_offset).tolist() == [12]  # only the bias
    # Dropped objects land in the dump slot, which is never reported.
    beyond = np.array([2000.0], np.float32)
    assert binner.active(beyond, np.zeros(1, np.float32)).tolist() == [12]


def test_object_grid_matches_a_plain_loop_on_random_objects():
    rng = np.random.default_rng(7)
    d = (rng.random(200) * 1300).astype(np.float32)
    b = ((rng.random(200) - 0.5) * 360).astype(np.float32)
    grid = dict(max_r=900.0, n_dist=7, n_angle=5, fov=100.0)
    expected = set()
    for dist, bear in zip(d.tolist(), b.tolist(), strict=True):
        if dist <= 900.0 and -50.0 <= bear <= 50.0:
            dist_bin = max(math.ceil(dist / (900.0 / 7)) - 1, 0)
            angle_bin = min(int((50.0 - bear) / 20.0), 4)
            expected.add(dist_bin * 5 + angle_bin)
    assert object_grid(d, b, **grid).tolist() == sorted(expected)


def test_bad_object_grid_parameters_raise_qderror():
    with pytest.raises(QdError):
        ObjectGridBinner(max_r=0.0, n_dist=4, n_angle=3, fov=90.0)
    with pytest.raises(QdError):
        ObjectGridBinner(max_r=10.0, n_dist=4, n_angle=0, fov=90.0)


def test_distance_grid_bins_and_saturation():
    # 4 bins of 100 over [0, 400): [0,100) [100,200) [200,300) [300,400+).
    rays = np.array([0.0, 99.9, 100.0, 399.9, 400.0, 5000.0, -5.0], np.float32)
    got = distance_grid(rays, bins=4, max_dist=400.0)
    assert got.dtype == np.int64
    # bins 0, 0, 1, 3, 3, 3, 0 -> ray * 4 + bin
    assert got.tolist() == [0, 4, 9, 15, 19, 23, 24]


def test_distance_grid_empty_rays():
    assert distance_grid(np.zeros(0, np.float32), bins=4, max_dist=400.0).tolist() == []


def test_distance_binner_appends_bias():
    binner = DistanceGridBinner(rays=3, bins=2, max_dist=100.0, bias_index=6)
    assert binner.active(np.array([10.0, 60.0, 50.0], np.float32)).tolist() == [0, 3, 5, 6]


def test_feature_layouts():
    obj = feature_layout(ObjectGrid(("medikit",), 1000.0, 4, 3), bias=True)
    assert (obj.n_cells, obj.size, obj.bias_index, obj.shape) == (12, 13, 12, (4, 3))
    assert obj.axes == ("distance", "angle") and obj.bias
    rays = feature_layout(DistanceGrid(rays=9, row=0.5, bins=5, max_dist=500.0), bias=False)
    assert (rays.n_cells, rays.size, rays.bias_index, rays.shape) == (45, 45, None, (9, 5))
    assert rays.axes == ("ray", "distance")


def test_bias_is_the_last_index_and_counted_in_the_size():
    with_bias = feature_layout(ObjectGrid(("medikit",), 1000.0, 4, 3), bias=True)
    assert (with_bias.n_cells, with_bias.bias_index, with_bias.size) == (12, 12, 13)
    no_bias = feature_layout(ObjectGrid(("medikit",), 1000.0, 4, 3), bias=False)
    assert (no_bias.n_cells, no_bias.bias_index, no_bias.size) == (12, None, 12)


@pytest.mark.parametrize("bias_index", [None, 35])
def test_active_lists_matches_active_on_random_and_edge_objects(bias_index):
    grid = dict(max_r=900.0, n_dist=7, n_angle=5, fov=100.0)
    binner = ObjectGridBinner(**grid, bias_index=bias_index)
    rng = np.random.default_rng(3)
    # Edge values exactly (in float32), and just either side of them.
    d_edges = binner._dist_edges
    a_edges = binner._angle_edges
    special_d = np.concatenate([d_edges, np.nextafter(d_edges, 0), np.nextafter(d_edges, 1e9)])
    special_b = np.concatenate([a_edges, np.nextafter(a_edges, -1e9), np.nextafter(a_edges, 1e9)])
    for trial in range(300):
        n = int(rng.integers(0, 8))
        d = (rng.random(n) * 1300 - 50).astype(np.float32)
        b = ((rng.random(n) - 0.5) * 360).astype(np.float32)
        if trial % 2:
            d[: n // 2] = rng.choice(special_d, n // 2)
            b[n // 2 :] = rng.choice(special_b, n - n // 2)
        for dtype in (np.float32, np.float64):  # observations are float32; tests may not be
            dd, bb = d.astype(dtype), b.astype(dtype)
            got = binner.active_lists(dd.tolist(), bb.tolist())
            assert got.dtype == np.int64
            assert got.tolist() == binner.active(dd, bb).tolist()
    nan = float("nan")
    assert binner.active_lists([nan, 100.0], [0.0, nan]).tolist() == binner._bias_list
