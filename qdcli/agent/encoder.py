"""Every module's features of an observation in one compiled call, packed for the agent.

`FeatureEncoder(modules).encode(obs)` is `kernels.pack(features_of(modules, obs))`, index
for index: the same grids, ignore rules and bias (modules.py, features.py), written
straight into the agent kernels' packed format. Why: in the training loop, right after
the engine's step has evicted our caches, the Python version (a few bisects, a set and
an array per module, then the packing) costs ~15 µs a step; this is one call, and the
compiled training step (compiled_step.py) calls `_encode` itself.

The modules' binning rules, as flat tables (`_tables`):
- object grid: an object is dropped unless its kind is seen under the ignore rules that
  hold now, its distance is <= max_r (NaN dropped) and its angle slot (edges <= bearing)
  is 1..n_angle; its cell is `(inner distance edges < d) * n_angle + n_angle - slot`.
  Cells are sorted and unique, the bias index last.
- distance grid: ray i's cell is `i * bins + (edges <= ray)` (NaN: the last bin, as
  numpy's searchsorted puts it), then the bias index.
Edges are the binners' float32 edges as float64, so comparing a float32 input with them
is the float32 comparison the binners make.
"""

from __future__ import annotations

import numpy as np

from qdcli.agent.modules import Module, features_of
from qdcli.compiled import jit
from qdcli.observation import VARIABLE_INDEX, Kind, Observation, variables_of

# spec columns, one row per module
_OBJECT, _N_ANGLE, _N_RULES, _BIAS, _RAYS, _BINS, _DIST_LO, _N_INNER, _ANGLE_LO = range(9)
_SPEC_COLUMNS = 9
_MAX_RULES = 8  # modules.py allows at most 8 ignore rules

# _encode's answer when the rays are not what a distance module asks for (below every
# answer of kernels.choose_and_learn, so that a compiled step can pass it on).
RAY_MISMATCH = -(1 << 40)


def _view(obs: Observation) -> tuple:
    """An observation as the kernels' arguments (visible objects, rays, game variables)."""
    objects = obs.objects
    return objects.kind, objects.distance, objects.bearing, obs.rays, variables_of(obs)


class FeatureEncoder:
    """The packed features of `modules` (in agent order) for an observation.

    `encode` writes into one of two buffers in turn, so its result stays valid until the
    call after next: long enough for the agent to keep s while it is given s'.
    """

    def __init__(self, modules: list[Module]) -> None:
        self._modules = modules
        self.tables = _tables(modules)  # (spec, edges, max_r, rules, seen): see _tables
        capacity = len(modules) + sum(m.n_features for m in modules)
        self._buffers = (np.zeros(capacity, np.int64), np.zeros(capacity, np.int64))
        self._turn = 0
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile the kernel (or load it from the on-disk cache) now, not in the first
        training step."""
        empty = Observation(0, 0.0, 0.0, 0, 0, 0.0, 0.0, 0.0)
        _encode(*self.tables, *_view(empty), self._buffers[1])

    def _next_buffer(self) -> np.ndarray:
        """The buffer the next encoding goes to (the one not handed out last time)."""
        out = self._buffers[self._turn]
        self._turn ^= 1
        return out

    def encode(self, obs: Observation) -> np.ndarray:
        """Packed active indices of every module (kernels.pack's format)."""
        out = self._next_buffer()
        n = _encode(*self.tables, *_view(obs), out)
        if n == RAY_MISMATCH:
            features_of(self._modules, obs)  # raises the error naming the module
        return out[:n]


def _tables(modules: list[Module]):
    """(spec (M, 9) int64, edges float64, max_r (M,) float64, rules (M, 8, 3) float64,
    seen (M, 2**8, kinds) uint8): the modules' binning rules as flat arrays."""
    m_count = len(modules)
    spec = np.zeros((m_count, _SPEC_COLUMNS), np.int64)
    edges: list[float] = []
    max_r = np.zeros(m_count)
    rules = np.zeros((m_count, _MAX_RULES, 3))  # variable, is_ge, threshold
    seen = np.zeros((m_count, 1 << _MAX_RULES, len(Kind)), np.uint8)
    for j, m in enumerate(modules):
        row = spec[j]
        row[_BIAS] = -1 if m.layout.bias_index is None else m.layout.bias_index
        if m._is_object:
            binner = m._objects
            row[_OBJECT] = 1
            row[_N_ANGLE] = binner._n_angle
            row[_DIST_LO], row[_N_INNER] = len(edges), len(binner._dist_inner)
            edges += binner._dist_inner
            row[_ANGLE_LO] = len(edges)
            edges += binner._angle_list
            max_r[j] = binner._max_r
            row[_N_RULES] = len(m._rules)
            for i, (variable, is_ge, threshold) in enumerate(m._rules):
                rules[j, i] = (VARIABLE_INDEX[variable], is_ge, threshold)
            for combo, table in enumerate(m._seen_tables):
                seen[j, combo] = table
        else:
            binner = m._rays
            row[_RAYS] = binner.rays
            row[_BINS] = len(binner._edges) + 1
            row[_DIST_LO], row[_N_INNER] = len(edges), len(binner._edges)
            edges += binner._edges.astype(np.float64).tolist()
    return spec, np.array(edges, np.float64), max_r, rules, seen


@jit
def _encode(spec, edges, max_r, rules, seen, kind, distance, bearing, rays, v, out):
    """Fill out (counts, then indices) and return its used length, or RAY_MISMATCH.
    v: the game variables (VARIABLES order), which the ignore rules read."""
    m_count = spec.shape[0]
    pos = m_count
    for j in range(m_count):
        lo = pos
        if spec[j, _OBJECT]:
            combo = 0
            for i in range(spec[j, _N_RULES]):
                value = v[int(rules[j, i, 0])]
                threshold = rules[j, i, 2]
                holds = value >= threshold if rules[j, i, 1] else value <= threshold
                if holds:
                    combo |= 1 << i
            n_angle = spec[j, _N_ANGLE]
            d_lo, n_inner, a_lo = spec[j, _DIST_LO], spec[j, _N_INNER], spec[j, _ANGLE_LO]
            for o in range(kind.shape[0]):
                if not seen[j, combo, kind[o]]:
                    continue
                d = np.float64(distance[o])
                if not d <= max_r[j]:
                    continue
                slot = _count_le(edges, a_lo, n_angle + 1, np.float64(bearing[o]))
                if slot < 1 or slot > n_angle:
                    continue
                cell = _count_lt(edges, d_lo, n_inner, d) * n_angle + n_angle - slot
                pos = _insert_sorted(out, lo, pos, cell)
        elif rays.shape[0]:  # a terminal observation may carry no rays: bias only
            n_rays, bins = spec[j, _RAYS], spec[j, _BINS]
            if rays.shape[0] != n_rays:
                return RAY_MISMATCH
            d_lo, n_inner = spec[j, _DIST_LO], spec[j, _N_INNER]
            for i in range(n_rays):
                r = np.float64(rays[i])
                b = n_inner if r != r else _count_le(edges, d_lo, n_inner, r)
                out[pos] = i * bins + b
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
