"""The thesis-era numpy binners of the object and distance grids: the reference the
compiled binning (qdcli/agent/encoder.py) is tested against, cell for cell. They bin the
base grid only (no memory, approach layer or split)."""

from __future__ import annotations

from bisect import bisect_left, bisect_right

import numpy as np

from qdcli.errors import QdError


class ObjectGridBinner:
    """The polar object grid of one module, precomputed.

    Distance bins: n_dist equal intervals (i*w, (i+1)*w] over [0, max_r],
    w = max_r / n_dist, bin 0 also holding distance 0 (and negatives); an object
    exactly at max_r is in the last bin, one beyond is dropped. Angle bins: n_angle
    equal intervals over the field of view [-fov/2, +fov/2], numbered from the left;
    exactly +-fov/2 is in the edge bins, anything outside (behind the player) dropped;
    a bearing exactly on an interior edge goes to the bin on its left. Edges are
    float32 like the observation arrays, so "exactly" means in float32.

    How: searchsorted gives every object an extended bin with one overflow slot per
    side, and a lookup table maps (drop offset + extended bin) to a real cell or to a
    dump slot past the end. Objects are dropped (e.g. kinds a module ignores) by
    adding `drop_offset`, which lands in a block of the table that is all dump.
    """

    def __init__(
        self, *, max_r: float, n_dist: int, n_angle: int, fov: float, bias_index: int | None = None
    ) -> None:
        if max_r <= 0 or n_dist < 1 or n_angle < 1 or not 0 < fov <= 360:
            raise QdError(
                f"object grid needs max_r > 0, n_dist >= 1, n_angle >= 1, fov in (0, 360]; "
                f"got max_r={max_r}, n_dist={n_dist}, n_angle={n_angle}, fov={fov}"
            )
        half = np.float32(fov / 2.0)
        n_cells = n_dist * n_angle
        # Distance, side="left": count of edges < d -> 0..n_dist-1 inside, n_dist beyond.
        self._dist_edges = np.append(np.arange(1, n_dist) * (max_r / n_dist), max_r).astype(
            np.float32
        )
        # Bearing, side="right": count of edges <= b -> 0 right of the fov, 1..n_angle
        # inside (n_angle = leftmost), n_angle+1 left of it. The top edge is just above
        # +fov/2 so that +fov/2 itself is inside.
        self._angle_edges = np.append(
            -half + np.arange(n_angle) * np.float32(fov / n_angle),
            np.nextafter(half, np.float32(np.inf)),
        ).astype(np.float32)
        self._row = n_angle + 2  # extended angle slots per extended distance bin
        block = (n_dist + 1) * self._row
        self.size = n_cells if bias_index is None else bias_index + 1
        self._dump = self.size
        ext_dist, ext_angle = np.divmod(np.arange(block), self._row)
        inside = (ext_dist < n_dist) & (ext_angle >= 1) & (ext_angle <= n_angle)
        table = np.where(inside, ext_dist * n_angle + (n_angle - ext_angle), self._dump)
        self._lut = np.concatenate((table, np.full(block, self._dump))).astype(np.int64)
        self.drop_offset = block
        self._bias_index = bias_index
        # The same edges as Python floats (exact: float32 -> float64) for active_lists.
        self._n_angle = n_angle
        self._max_r = float(self._dist_edges[-1])
        self._dist_inner = self._dist_edges[:-1].tolist()
        self._angle_list = self._angle_edges.tolist()
        self._bias_list = [] if bias_index is None else [bias_index]

    def active(
        self, distance: np.ndarray, bearing: np.ndarray, offset: np.ndarray | int = 0
    ) -> np.ndarray:
        """Active cell indices (m,) int64, sorted unique, plus the bias index if set.

        distance: (n,) map units; bearing: (n,) degrees, positive = left; offset: 0 to
        keep an object, `drop_offset` to drop it, per object (n,) int64 or one int.
        """
        ext = (
            self._dist_edges.searchsorted(distance, "left") * self._row
            + self._angle_edges.searchsorted(bearing, "right")
            + offset
        )
        # A boolean occupancy array dedupes and sorts faster than np.unique on ~10 values.
        occupied = np.zeros(self.size + 1, np.bool_)
        occupied[self._lut.take(ext)] = True
        if self._bias_index is not None:
            occupied[self._bias_index] = True
        return occupied[: self.size].nonzero()[0]

    def active_lists(self, distance: list[float], bearing: list[float]) -> np.ndarray:
        """`active(distance, bearing)` for objects given as Python floats (e.g. from
        `.tolist()` of the float32 observation arrays): the same cells, faster for the
        few objects a step sees. No drop offset: pass only the objects to bin.

        Same comparisons as the searchsorted edges (so also the same float32 "exactly"):
        a distance > max_r (or NaN) is dropped, else its bin counts the inner edges
        < d; the angle slot counts the edges <= b, 0 and n_angle + 1 being outside.
        """
        n_angle = self._n_angle
        max_r = self._max_r
        inner = self._dist_inner
        edges = self._angle_list
        cells = set()
        for d, b in zip(distance, bearing, strict=True):
            if not d <= max_r:
                continue
            slot = bisect_right(edges, b)
            if 0 < slot <= n_angle:
                cells.add(bisect_left(inner, d) * n_angle + n_angle - slot)
        return np.array(sorted(cells) + self._bias_list, np.int64)


class DistanceGridBinner:
    """The distance grid of one module, precomputed: `rays` rays x `bins` bins.

    Bins are equal intervals [i*w, (i+1)*w) over [0, max_dist], w = max_dist / bins;
    distances >= max_dist go in the last bin, negative ones in bin 0.
    """

    def __init__(
        self, *, rays: int, bins: int, max_dist: float, bias_index: int | None = None
    ) -> None:
        if rays < 1 or bins < 1 or max_dist <= 0:
            raise QdError(
                f"distance grid needs rays >= 1, bins >= 1, max_dist > 0; "
                f"got rays={rays}, bins={bins}, max_dist={max_dist}"
            )
        self.rays = rays
        # side="right": count of edges <= d -> 0..bins-1 with no clipping needed.
        self._edges = (np.arange(1, bins) * (max_dist / bins)).astype(np.float32)
        self._ray_offsets = np.arange(rays, dtype=np.int64) * bins
        self._bias = None if bias_index is None else np.array([bias_index], np.int64)

    def active(self, rays: np.ndarray) -> np.ndarray:
        """Active cell indices (rays,) int64, `ray_i * bins + bin_i` (sorted: ray i owns
        cells [i*bins, (i+1)*bins)), plus the bias index last if set. rays: (rays,) map units.
        """
        cells = self._edges.searchsorted(rays, "right") + self._ray_offsets
        return cells if self._bias is None else np.concatenate((cells, self._bias))


def reference_features(module, obs) -> np.ndarray:
    """A thesis module's features of `obs` by the reference binners (the base grid: no
    memory, approach layer or split): the kinds it sees under its ignore rules now."""
    grid, bias = module.config.grid, module.layout.bias_index
    nothing = np.array([] if bias is None else [bias], np.int64)
    if not module.kinds:  # a distance grid
        if obs.rays.shape[0] == 0:
            return nothing
        binner = DistanceGridBinner(
            rays=grid.rays, bins=grid.bins, max_dist=grid.max_dist, bias_index=bias
        )
        return binner.active(obs.rays)
    seen = set(module.seen_kinds(obs))
    o = obs.objects
    keep = [i for i, k in enumerate(o.kind.tolist()) if k in seen]
    if not keep:
        return nothing
    binner = ObjectGridBinner(
        max_r=grid.max_r, n_dist=grid.n_dist, n_angle=grid.n_angle, fov=module.fov,
        bias_index=bias,
    )  # fmt: skip
    return binner.active_lists(o.distance[keep].tolist(), o.bearing[keep].tolist())
