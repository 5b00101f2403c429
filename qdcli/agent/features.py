"""Binary features (thesis 5.1, "fixed sparse representation"): where a module's cells
sit in its weight row.

A module's feature vector x is binary, so it is carried as the sorted int64 indices of
its ones: `Q(s, a) = w[a, indices].sum()` and the Sarsa update touches only those
weights. Two grids exist (the binning itself: agent/encoder.py):

- object grid: polar cells around the player. Cell index =
  `dist_bin * columns + column`; dist_bin 0 is nearest, column 0 the leftmost sector
  of the view (bearing +fov/2), n_angle - 1 its rightmost (-fov/2), then with object
  memory the memory_bins sectors outside the view, clockwise round the back.
- distance grid: one cell per depth ray, index = `ray * bins + dist_bin`; ray 0 is the
  leftmost sample of the row.

Feature interactions repeat that grid in layers: `approach_radius` doubles an object
grid (layer 1: objects coming at the player), a `split` repeats every layer once per
interval of a game variable. The optional bias feature is the last index, `n_cells`.
"""

from __future__ import annotations

from dataclasses import dataclass

from qdcli.config import DistanceGrid, ObjectGrid
from qdcli.errors import QdError


@dataclass(frozen=True, slots=True)
class FeatureLayout:
    """Where a module's features live in its weight row.

    n_cells: grid cells; size: length of the feature vector (n_cells + 1 with bias);
    bias_index: n_cells, or None without bias; shape: the grid as a 2-D array
    (rows, columns) in index order, layers stacked as rows, so
    `w[:n_cells].reshape(shape)` draws it; axes: what rows and columns are,
    ("distance", "angle") for an object grid (angle column 0 = leftmost) or ("ray",
    "distance") for a distance grid; layers: copies of the grid (see the module
    docstring), each `n_cells // layers` cells.
    """

    n_cells: int
    bias: bool
    size: int
    bias_index: int | None
    shape: tuple[int, int]
    axes: tuple[str, str]
    layers: int = 1


def grid_shape(grid: ObjectGrid | DistanceGrid) -> tuple[int, int, int]:
    """(layers, rows, columns) of a grid's cells (see the module docstring)."""
    layers = 1 + len(grid.split.at) if grid.split is not None else 1
    if isinstance(grid, ObjectGrid):
        if grid.approach_radius:
            layers *= 2
        return layers, grid.n_dist, grid.n_angle + grid.memory_bins
    if isinstance(grid, DistanceGrid):
        return layers, grid.rays, grid.bins
    raise QdError(f"unknown grid type {type(grid).__name__}")


def feature_layout(grid: ObjectGrid | DistanceGrid, *, bias: bool) -> FeatureLayout:
    """The layout of a grid config, plus the constant bias feature if `bias`."""
    layers, rows, columns = grid_shape(grid)
    axes = ("distance", "angle") if isinstance(grid, ObjectGrid) else ("ray", "distance")
    if rows < 1 or columns < 1:
        raise QdError(f"grid {axes[0]} x {axes[1]} must be at least 1 x 1, got {(rows, columns)}")
    n_cells = layers * rows * columns
    return FeatureLayout(
        n_cells=n_cells,
        bias=bias,
        size=n_cells + 1 if bias else n_cells,
        bias_index=n_cells if bias else None,
        shape=(layers * rows, columns),
        axes=axes,
        layers=layers,
    )
