"""A module's grid as flat tables, and the compiled binning of an observation into every
module's active cells, packed for the agent: the one implementation of the features,
which `Module.features`, `FeatureEncoder` (modules.py) and the compiled training step
(compiled_step.py) all call.

Why compiled: in the training loop, right after the engine's step has evicted our
caches, binning in Python (a few bisects, a set and an array per module, then the
packing) costs ~15 µs a step; this is one call.

A module's cells (features.py draws the layout): an object grid's row is its n_angle
sectors of the field of view (leftmost first) then, with object memory, its memory_bins
sectors outside it (clockwise from the right edge of the view, round the back); rows
are distance bins, nearest first. That grid is one layer; `approach_radius` doubles it
(objects coming at the player in the second copy) and a `split` repeats all of it once
per interval of a game variable. A distance grid's layer is ray i's bins `i * bins +
bin`. The bias index, if on, is last.

The binning rules:
- object grid: an object is dropped unless its kind is seen under the ignore rules that
  hold now, its distance is <= max_r (NaN dropped), and either it is in view (age 0)
  with its angle slot (edges <= bearing) in 1..n_angle, or it is remembered (age 1 ..
  memory_steps) and outside the view; its cell is
  `(inner distance edges < d) * row + column`. Cells are sorted and unique.
- distance grid: ray i's cell is `i * bins + (edges <= ray)` (NaN: the last bin, as
  numpy's searchsorted puts it).
Edges are float32 values as float64, so comparing a float32 input with them is the
float32 comparison of the thesis-era numpy binners (tests/reference_binners.py).
"""

from __future__ import annotations

import numpy as np

from qdcli.agent.features import grid_shape
from qdcli.compiled import jit
from qdcli.config import DistanceGrid, ObjectGrid
from qdcli.observation import VARIABLE_INDEX, Kind, Observation, variables_of

# spec columns, one row per module
(_OBJECT, _N_ANGLE, _N_RULES, _BIAS, _RAYS, _BINS, _DIST_LO, _N_INNER, _ANGLE_LO, _N_BACK,
 _MEMORY, _LAYER_CELLS, _APPROACH, _SPLIT_VAR, _SPLIT_LO, _N_SPLIT) = range(16)  # fmt: skip
_SPEC_COLUMNS = 16
# grid_floats columns: max_r, approach_radius, half the field of view (as float32),
# the width of a memory sector in degrees
_MAX_R, _APPROACH_RADIUS, _HALF_FOV, _BACK_WIDTH = range(4)
MAX_RULES = 8  # a module has at most 8 ignore rules (2**8 seen tables)

# _encode's answer when the rays are not what a distance module asks for (below every
# answer of kernels.choose_and_learn, so that a compiled step can pass it on).
RAY_MISMATCH = -(1 << 40)


def object_edges(grid: ObjectGrid, fov: float) -> tuple[list[float], list[float], float]:
    """(inner distance edges, angle edges, max_r) as the float32 values they bin with:
    distance bins are n_dist equal intervals (i*w, (i+1)*w] over [0, max_r]; angle slots
    count the edges <= bearing over the field of view, the top edge just above +fov/2 so
    that +fov/2 itself is inside."""
    dist = np.append(np.arange(1, grid.n_dist) * (grid.max_r / grid.n_dist), grid.max_r)
    dist = dist.astype(np.float32)
    half = np.float32(fov / 2.0)
    angle = np.append(
        -half + np.arange(grid.n_angle) * np.float32(fov / grid.n_angle),
        np.nextafter(half, np.float32(np.inf)),
    ).astype(np.float32)
    return dist[:-1].tolist(), angle.tolist(), float(dist[-1])


def distance_edges(grid: DistanceGrid) -> list[float]:
    """Inner bin edges of a distance grid (bins [i*w, (i+1)*w) over [0, max_dist])."""
    return (np.arange(1, grid.bins) * (grid.max_dist / grid.bins)).astype(np.float32).tolist()


class GridTables:
    """The binning tables of some modules, stacked (what `_encode` reads): spec (M, 16)
    int64, edges float64, grid_floats (M, 4), rules (M, 8, 3) (variable, is_ge,
    threshold), seen (M, 2**8, kinds) uint8 (per combination of rules that hold, which
    kinds are seen)."""

    def __init__(self, rows: list[tuple]) -> None:
        m = len(rows)
        self.spec = np.zeros((m, _SPEC_COLUMNS), np.int64)
        self.grid_floats = np.zeros((m, 4))
        self.rules = np.zeros((m, MAX_RULES, 3))
        self.seen = np.zeros((m, 1 << MAX_RULES, len(Kind)), np.uint8)
        edges: list[float] = []
        for j, (spec, floats, rules, seen, pieces) in enumerate(rows):
            row = self.spec[j]
            row[:] = spec
            # edge runs: their offsets into the shared edges array
            for column, values in pieces:
                row[column] = len(edges)
                edges += values
            self.grid_floats[j] = floats
            if rules:
                self.rules[j, : len(rules)] = rules
            if seen:
                self.seen[j, : len(seen)] = seen
        self.edges = np.array(edges, np.float64)

    @property
    def arrays(self) -> tuple:
        return self.spec, self.edges, self.grid_floats, self.rules, self.seen


def module_row(
    grid: ObjectGrid | DistanceGrid,
    fov: float,
    bias_index: int | None,
    rules: tuple[tuple[str, bool, float], ...],
    seen: tuple[tuple[bool, ...], ...],
) -> tuple:
    """One module's part of GridTables. rules: (variable, is_ge, threshold); seen: per
    combination of rules that hold (bit i = rule i), a seen flag per Kind code."""
    spec = np.zeros(_SPEC_COLUMNS, np.int64)
    floats = np.zeros(4)
    pieces: list[tuple[int, list[float]]] = []
    layers, n_rows, n_columns = grid_shape(grid)
    spec[_LAYER_CELLS] = n_rows * n_columns
    spec[_BIAS] = -1 if bias_index is None else bias_index
    spec[_SPLIT_VAR] = -1
    if grid.split is not None:
        spec[_SPLIT_VAR] = VARIABLE_INDEX[grid.split.variable]
        spec[_N_SPLIT] = len(grid.split.at)
        pieces.append((_SPLIT_LO, list(grid.split.at)))
    if isinstance(grid, ObjectGrid):
        inner, angle, max_r = object_edges(grid, fov)
        spec[_OBJECT] = 1
        spec[_N_ANGLE] = grid.n_angle
        spec[_N_INNER] = len(inner)
        spec[_N_BACK] = grid.memory_bins
        spec[_MEMORY] = grid.memory_steps
        spec[_APPROACH] = 1 if grid.approach_radius else 0
        spec[_N_RULES] = len(rules)
        pieces += [(_DIST_LO, inner), (_ANGLE_LO, angle)]
        back = (360.0 - fov) / grid.memory_bins if grid.memory_bins else 0.0
        floats[:] = (max_r, grid.approach_radius, float(np.float32(fov / 2.0)), back)
        table = [(VARIABLE_INDEX[v], is_ge, t) for v, is_ge, t in rules]
        seen_rows = [[1 if s else 0 for s in flags] for flags in seen]
    else:
        inner = distance_edges(grid)
        spec[_RAYS] = grid.rays
        spec[_BINS] = grid.bins
        spec[_N_INNER] = len(inner)
        pieces.append((_DIST_LO, inner))
        table, seen_rows = [], []
    return spec, floats, table, seen_rows, pieces


def observation_arrays(obs: Observation) -> tuple:
    """An observation as `_encode`'s arguments (objects, rays, game variables)."""
    o = obs.objects
    return o.kind, o.distance, o.bearing, o.misses(), o.ages(), obs.rays, variables_of(obs)


@jit
def _encode(spec, edges, grid_floats, rules, seen, kind, distance, bearing, miss, age, rays, v,
            out):  # fmt: skip
    """Fill out (counts, then indices) and return its used length, or RAY_MISMATCH.
    v: the game variables (VARIABLES order), which the ignore rules and splits read."""
    m_count = spec.shape[0]
    pos = m_count
    for j in range(m_count):
        lo = pos
        layer = 0
        if spec[j, _N_SPLIT]:
            x = v[spec[j, _SPLIT_VAR]]
            layer = _count_le(edges, spec[j, _SPLIT_LO], spec[j, _N_SPLIT], x)
        cells = spec[j, _LAYER_CELLS]
        if spec[j, _OBJECT]:
            combo = 0
            for i in range(spec[j, _N_RULES]):
                value = v[int(rules[j, i, 0])]
                threshold = rules[j, i, 2]
                holds = value >= threshold if rules[j, i, 1] else value <= threshold
                if holds:
                    combo |= 1 << i
            n_angle, n_back, memory = spec[j, _N_ANGLE], spec[j, _N_BACK], spec[j, _MEMORY]
            width = n_angle + n_back
            d_lo, n_inner, a_lo = spec[j, _DIST_LO], spec[j, _N_INNER], spec[j, _ANGLE_LO]
            approach = spec[j, _APPROACH]
            base = layer * cells * (2 if approach else 1)
            half = grid_floats[j, _HALF_FOV]
            for o in range(kind.shape[0]):
                if not seen[j, combo, kind[o]] or age[o] > memory:
                    continue
                d = np.float64(distance[o])
                if not d <= grid_floats[j, _MAX_R]:
                    continue
                b = np.float64(bearing[o])
                if age[o] == 0:
                    slot = _count_le(edges, a_lo, n_angle + 1, b)
                    if slot < 1 or slot > n_angle:
                        continue
                    column = n_angle - slot
                else:  # remembered: a sector outside the view, clockwise from its right
                    if -half <= b <= half:
                        continue
                    sector = int(((-half - b) % 360.0) / grid_floats[j, _BACK_WIDTH])
                    column = n_angle + min(max(sector, 0), n_back - 1)
                cell = base + _count_lt(edges, d_lo, n_inner, d) * width + column
                if approach and miss[o] <= grid_floats[j, _APPROACH_RADIUS]:
                    cell += cells
                pos = _insert_sorted(out, lo, pos, cell)
        elif rays.shape[0]:  # a terminal observation may carry no rays: bias only
            n_rays, bins = spec[j, _RAYS], spec[j, _BINS]
            if rays.shape[0] != n_rays:
                return RAY_MISMATCH
            d_lo, n_inner = spec[j, _DIST_LO], spec[j, _N_INNER]
            base = layer * cells
            for i in range(n_rays):
                r = np.float64(rays[i])
                b = n_inner if r != r else _count_le(edges, d_lo, n_inner, r)
                out[pos] = base + i * bins + b
                pos += 1
        if spec[j, _BIAS] >= 0:
            out[pos] = spec[j, _BIAS]
            pos += 1
        out[j] = pos - lo
    return pos


@jit
def _count_le(edges, lo, n, x):
    """bisect_right: how many of edges[lo:lo + n] (ascending) are <= x (n for NaN)."""
    a, b = lo, lo + n
    while a < b:
        mid = (a + b) // 2
        if x < edges[mid]:
            b = mid
        else:
            a = mid + 1
    return a - lo


@jit
def _count_lt(edges, lo, n, x):
    """bisect_left: how many of edges[lo:lo + n] (ascending) are < x."""
    a, b = lo, lo + n
    while a < b:
        mid = (a + b) // 2
        if edges[mid] < x:
            a = mid + 1
        else:
            b = mid
    return a - lo


@jit
def _insert_sorted(out, lo, end, cell):
    """Insert cell into the ascending, unique out[lo:end]; return the new end."""
    k = end
    while k > lo and out[k - 1] > cell:
        k -= 1
    if k > lo and out[k - 1] == cell:
        return end
    for i in range(end, k, -1):
        out[i] = out[i - 1]
    out[k] = cell
    return end + 1
