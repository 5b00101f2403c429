"""Aggregate per-seed learning curves into point estimates with confidence intervals.

Pure NumPy, no file I/O, no global random state (every resampling function takes an
explicit `numpy.random.Generator`). The seed is the unit of replication: episodes are
first averaged within one seed and one step bin, then the resulting (seeds x points)
matrix is summarised across seeds.

Conventions: a "matrix" is a float array of shape (seeds, points); NaN marks a bin in
which a seed has no episode. Intervals are two-sided with level `confidence`.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from qdcli.errors import QdError

METHODS = ("bootstrap", "t")

# Bootstrap work is done in chunks of resamples so the gathered (chunk, seeds, points)
# arrays stay around 16 MB whatever n_boot is.
_CHUNK_ELEMENTS = 1 << 21


# --------------------------------------------------------------------------- binning


def common_grid(max_step: float, n_points: int) -> np.ndarray:
    """Right bin edges shared by all seeds: (n_points,) floats, evenly spaced.

    grid = [max_step / n, 2 max_step / n, ..., max_step]; with `bin_by_step`, bin 0 holds
    every episode ending at or before grid[0] and bin i holds those ending in
    (grid[i-1], grid[i]]. Each point is plotted at its right edge: the training step
    by which those episodes had finished.
    """
    if not (np.isfinite(max_step) and max_step > 0):
        raise QdError(f"grid needs a positive max step, got {max_step}")
    if int(n_points) < 1:
        raise QdError(f"grid needs at least one point, got {n_points}")
    n = int(n_points)
    return max_step * np.arange(1, n + 1, dtype=float) / n


def _check_grid(grid: np.ndarray) -> np.ndarray:
    grid = np.asarray(grid, dtype=float)
    if grid.ndim != 1 or grid.size == 0:
        raise QdError(f"step grid must be a non-empty 1-D array, got shape {grid.shape}")
    if not np.all(np.isfinite(grid)) or np.any(np.diff(grid) <= 0):
        raise QdError("step grid must be finite and strictly increasing")
    return grid


def _bin_index(step_end: np.ndarray, values: np.ndarray, grid: np.ndarray):
    """Bin of each episode (searchsorted 'left' makes bins right-closed) and a keep mask."""
    step_end = np.asarray(step_end, dtype=float)
    values = np.asarray(values, dtype=float)
    if step_end.shape != values.shape or step_end.ndim != 1:
        raise QdError(
            f"step_end and values must be 1-D and the same length, "
            f"got {step_end.shape} and {values.shape}"
        )
    idx = np.searchsorted(grid, step_end, side="left")
    # Episodes past the last edge are outside the plotted range; NaN values (a metric a
    # seed did not log) must not count as an episode.
    keep = (idx < grid.size) & ~np.isnan(values) & ~np.isnan(step_end)
    return idx, values, keep


def bin_by_step(step_end: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Mean episode value of ONE seed within each step bin.

    step_end: (episodes,) training step at which each episode ended.
    values: (episodes,) the episode's value (score, reward, ...); NaN values are ignored.
    grid: (points,) strictly increasing right edges, e.g. from `common_grid`.
    Bins: bin 0 = (-inf, grid[0]], bin i = (grid[i-1], grid[i]]: an episode ending
    exactly on an edge belongs to the bin that edge closes. Episodes ending after
    grid[-1] are dropped.
    Returns (points,) float: the mean per bin, NaN where the bin has no episode.
    """
    grid = _check_grid(grid)
    idx, values, keep = _bin_index(step_end, values, grid)
    sums = np.bincount(idx[keep], weights=values[keep], minlength=grid.size)
    counts = np.bincount(idx[keep], minlength=grid.size)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def seed_matrix(
    seed: np.ndarray, step_end: np.ndarray, values: np.ndarray, grid: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Bin long-format episode rows of many seeds onto one grid.

    seed, step_end, values: (rows,) columns of a tidy episode log (e.g.
    `df["seed"].to_numpy()`), rows of all seeds mixed in any order.
    grid: (points,) right edges, binned as in `bin_by_step`.
    Returns (seed_ids (seeds,) sorted unique seeds, matrix (seeds, points)), where row k
    equals `bin_by_step` of the rows with seed == seed_ids[k].
    """
    grid = _check_grid(grid)
    seed = np.asarray(seed)
    idx, values, keep = _bin_index(step_end, values, grid)
    if seed.shape != values.shape:
        raise QdError(f"seed column has shape {seed.shape}, values have {values.shape}")
    seed_ids, row = np.unique(seed, return_inverse=True)
    # One bincount over the flattened (seed, bin) index instead of a loop over seeds.
    flat = row[keep] * grid.size + idx[keep]
    size = seed_ids.size * grid.size
    sums = np.bincount(flat, weights=values[keep], minlength=size)
    counts = np.bincount(flat, minlength=size)
    with np.errstate(invalid="ignore", divide="ignore"):
        matrix = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return seed_ids, matrix.reshape(seed_ids.size, grid.size)


# --------------------------------------------------------------------- point estimates


def _as_matrix(matrix: np.ndarray) -> np.ndarray:
    matrix = np.asarray(matrix, dtype=float)
    if matrix.ndim == 1:
        matrix = matrix[:, None]
    if matrix.ndim != 2:
        raise QdError(f"expected a (seeds, points) matrix, got shape {matrix.shape}")
    return matrix


def _nanmean0(matrix: np.ndarray) -> np.ndarray:
    """Mean over axis 0 ignoring NaN; NaN (no warning) where a column has no value."""
    counts = np.sum(~np.isnan(matrix), axis=0)
    sums = np.nansum(matrix, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def min_max(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum and maximum across seeds: matrix (seeds, points) -> two (points,) arrays.

    NaN entries are ignored; a point with no seed at all is NaN in both.
    """
    matrix = _as_matrix(matrix)
    empty = np.all(np.isnan(matrix), axis=0)
    filled_lo = np.where(np.isnan(matrix), np.inf, matrix)
    filled_hi = np.where(np.isnan(matrix), -np.inf, matrix)
    lo = np.where(empty, np.nan, filled_lo.min(axis=0, initial=np.inf))
    hi = np.where(empty, np.nan, filled_hi.max(axis=0, initial=-np.inf))
    return lo, hi


def iqm(scores: np.ndarray, axis: int = 0) -> np.ndarray | float:
    """Interquartile mean along `axis` (the seed axis), as rliable defines it.

    Same as `scipy.stats.trim_mean(x, 0.25, axis)`: with n values, floor(n/4) are cut
    from each end of the sorted values and the rest averaged. NaN values are dropped
    first (n counts the non-NaN ones); an all-NaN slice gives NaN.
    scores: any shape; returns that shape without `axis` (a float for 1-D input).
    """
    x = np.moveaxis(np.asarray(scores, dtype=float), axis, 0)
    x = np.sort(x, axis=0)  # NaN sorts last, so the first n rows are the values
    n = np.sum(~np.isnan(x), axis=0)
    cut = n // 4
    rank = np.arange(x.shape[0]).reshape((-1,) + (1,) * (x.ndim - 1))
    middle = (rank >= cut) & (rank < n - cut)
    sums = np.sum(np.where(middle, x, 0.0), axis=0)
    kept = n - 2 * cut
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(kept > 0, sums / np.maximum(kept, 1), np.nan)
    return float(out) if out.ndim == 0 else out


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + 0.5 P(X = Y) over all (x_i, y_j) pairs (rliable's definition).

    Equals the Mann-Whitney U statistic of x divided by n_x * n_y.
    x: (n_x,) final scores of method X, one per seed; y: (n_y,) of method Y.
    NaN scores are dropped. Returns a float in [0, 1].
    """
    x, y = _clean_scores(x, "x"), _clean_scores(y, "y")
    rx, ry, m = _ranks(x, y)
    return float(_poi_resamples(rx[None, :], ry[None, :], m)[0])


def _clean_scores(scores: np.ndarray, name: str) -> np.ndarray:
    scores = np.asarray(scores, dtype=float)
    if scores.ndim != 1:
        raise QdError(f"{name} must be a 1-D array of per-seed scores, got {scores.shape}")
    scores = scores[~np.isnan(scores)]
    if scores.size == 0:
        raise QdError(f"{name} has no scores (all seeds missing)")
    return scores


def _ranks(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Rank of every score among the distinct values of x and y together (ties share one)."""
    uniq, inv = np.unique(np.concatenate([x, y]), return_inverse=True)
    return inv[: x.size], inv[x.size :], uniq.size


def _poi_resamples(rx: np.ndarray, ry: np.ndarray, m: int) -> np.ndarray:
    """Probability of improvement for each row pair of ranks: rx (B, n_x), ry (B, n_y).

    Ranks are in [0, m). A per-row histogram of y's ranks (B, m) gives, for every x, the
    count of y below it and equal to it: O(B (n + m)) instead of the O(B n_x n_y)
    pairwise table. Returns (B,).
    """
    b, nx = rx.shape
    ny = ry.shape[1]
    offsets = (np.arange(b) * m)[:, None]
    hist = np.bincount((ry + offsets).ravel(), minlength=b * m).reshape(b, m)
    below = np.cumsum(hist, axis=1) - hist  # count of y strictly below each rank
    rows = np.arange(b)[:, None]
    wins = below[rows, rx] + 0.5 * hist[rows, rx]
    return wins.sum(axis=1) / (nx * ny)


# ----------------------------------------------------------------- Student-t quantile


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction for the incomplete beta (modified Lentz, Numerical Recipes)."""
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 100_000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-16:
            return h
    raise ArithmeticError("incomplete beta continued fraction did not converge")


def _betainc(a: float, b: float, x: float, y: float) -> float:
    """Regularized incomplete beta I_x(a, b) for a, b > 0, 0 <= x <= 1 and y = 1 - x.

    y is passed in, not computed, because near x = 1 the caller can form it without
    the cancellation of 1 - x (the t quantile near p = 0.5 needs that).
    """
    if x <= 0.0:
        return 0.0
    if y <= 0.0:
        return 1.0
    log_front = (
        math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log(y)
    )
    front = math.exp(log_front)
    # The continued fraction converges fast only on this side of the mean; use the
    # symmetry I_x(a, b) = 1 - I_{1-x}(b, a) on the other.
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, y) / b


def _t_sf(t: float, df: float) -> float:
    """Upper tail P(T > t) of Student's t for t >= 0, computed directly (no 1 - cdf)."""
    t2 = t * t
    return 0.5 * _betainc(0.5 * df, 0.5, df / (df + t2), t2 / (df + t2))


def _t_centre(t: float, df: float) -> float:
    """P(0 < T < t) of Student's t for t >= 0: accurate where the upper tail is ~0.5."""
    t2 = t * t
    return 0.5 * _betainc(0.5, 0.5 * df, t2 / (df + t2), df / (df + t2))


def _t_pdf(t: float, df: float) -> float:
    log_norm = math.lgamma(0.5 * (df + 1.0)) - math.lgamma(0.5 * df) - 0.5 * math.log(df * math.pi)
    return math.exp(log_norm - 0.5 * (df + 1.0) * math.log1p(t * t / df))


def t_quantile(p: float, df: float) -> float:
    """Quantile (inverse CDF) of Student's t with `df` > 0 degrees of freedom, p in (0, 1).

    NumPy has none and the library must not need scipy, so the upper tail is computed
    from the regularized incomplete beta and inverted by Newton steps kept inside a
    bisection bracket (Newton alone overshoots in the heavy tails of small df).
    Matches scipy.stats.t.ppf to ~1e-12 relative.
    """
    if not 0.0 < p < 1.0:
        raise QdError(f"quantile level must be in (0, 1), got {p}")
    if not df > 0:
        raise QdError(f"degrees of freedom must be positive, got {df}")
    if p == 0.5:
        return 0.0
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    # Solve excess(t) = 0 for t > 0, excess decreasing with slope -pdf. Near the centre
    # aim at P(0 < T < t) = p - 0.5 (exact in floating point) rather than at the tail
    # 1 - p, whose rounding would swamp a quantile close to zero.
    if p < 0.75:
        target, prob = p - 0.5, _t_centre
        sign = -1.0
    else:
        target, prob = 1.0 - p, _t_sf
        sign = 1.0

    def excess(x: float) -> float:
        return sign * (prob(x, df) - target)

    lo, hi = 0.0, 1.0
    while excess(hi) > 0:
        lo, hi = hi, hi * 2.0
    t = 0.5 * (lo + hi)
    for _ in range(200):
        f = excess(t)
        if f > 0:
            lo = t
        else:
            hi = t
        step = f / _t_pdf(t, df)  # d excess / dt = -pdf, so Newton is t + f / pdf
        new = t + step
        if not lo < new < hi:
            new = 0.5 * (lo + hi)
        if abs(new - t) <= 1e-15 * max(1.0, abs(t)):
            return new
        t = new
    return t


# ------------------------------------------------------------------ interval estimates


def _check_confidence(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise QdError(f"confidence must be in (0, 1), got {confidence}")
    return float(confidence)


def _check_rng(rng: np.random.Generator | None) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError("bootstrap needs an explicit rng=numpy.random.default_rng(seed)")
    return rng


def _bootstrap_means(matrix: np.ndarray, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """Bootstrap means of every column: matrix (seeds, points) -> (n_boot, points).

    Each column is resampled among its own k non-NaN seeds (k draws with replacement),
    so a point is not penalised for seeds missing elsewhere. All columns share the same
    uniform draws; with no NaN this is exactly resampling whole seeds (rliable style).
    """
    s, p = matrix.shape
    ordered = np.sort(matrix, axis=0)  # NaN last: rows [0, k_p) of column p are its seeds
    k = np.sum(~np.isnan(matrix), axis=0)
    kk = np.maximum(k, 1)
    cols = np.arange(p)
    used = np.arange(s)[:, None] < k[None, :]  # (s, p): draws j < k_p count
    out = np.empty((n_boot, p))
    chunk = max(1, _CHUNK_ELEMENTS // max(1, s * p))
    for start in range(0, n_boot, chunk):
        n = min(chunk, n_boot - start)
        u = rng.random((n, s))
        rows = np.minimum((u[:, :, None] * kk).astype(np.intp), kk - 1)  # (n, s, p)
        drawn = ordered[rows, cols]
        out[start : start + n] = np.where(used, drawn, 0.0).sum(axis=1) / kk
    out[:, k == 0] = np.nan
    return out


def _percentiles(boot: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    alpha = 1.0 - confidence
    # Linear interpolation between order statistics: what scipy.stats.bootstrap's
    # percentile method uses.
    lo, hi = np.percentile(boot, [100 * alpha / 2, 100 * (1 - alpha / 2)], axis=0)
    return lo, hi


def mean_ci(
    matrix: np.ndarray,
    *,
    confidence: float = 0.95,
    method: str = "bootstrap",
    n_boot: int = 2000,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean across seeds with a confidence interval at every point.

    matrix: (seeds, points) (or (seeds,) for one point); NaN = seed missing there.
    method: "bootstrap" = percentile bootstrap over seeds (needs `rng`, `n_boot`
    resamples); "t" = mean +- t_{(1+c)/2, k-1} * sd / sqrt(k) with k the seeds present.
    Returns (mean, lo, hi), each (points,). Mean is NaN where no seed is present; lo and
    hi are NaN where fewer than 2 seeds are present (one seed says nothing about spread).
    """
    confidence = _check_confidence(confidence)
    if method not in METHODS:
        raise QdError(f"unknown CI method {method!r}; expected one of {', '.join(METHODS)}")
    matrix = _as_matrix(matrix)
    k = np.sum(~np.isnan(matrix), axis=0)
    mean = _nanmean0(matrix)
    if method == "t":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # columns with k < 2
            sd = np.nanstd(matrix, axis=0, ddof=1)
        quant = {int(n): t_quantile(0.5 + confidence / 2, n - 1) for n in np.unique(k[k >= 2])}
        t = np.array([quant.get(int(n), np.nan) for n in k])
        with np.errstate(invalid="ignore", divide="ignore"):
            half = t * sd / np.sqrt(k)
        lo, hi = mean - half, mean + half
    else:
        if int(n_boot) < 1:
            raise QdError(f"n_boot must be at least 1, got {n_boot}")
        boot = _bootstrap_means(matrix, int(n_boot), _check_rng(rng))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            lo, hi = _percentiles(boot, confidence)
    few = k < 2
    lo = np.where(few, np.nan, lo)
    hi = np.where(few, np.nan, hi)
    return mean, lo, hi


def iqm_ci(
    scores: np.ndarray,
    *,
    n_boot: int = 2000,
    confidence: float = 0.95,
    rng: np.random.Generator | None = None,
) -> tuple[float, float, float]:
    """Interquartile mean of per-seed scores with a percentile-bootstrap interval.

    scores: (seeds,) e.g. each seed's final validation score; NaN seeds are dropped.
    Returns (iqm, lo, hi); lo/hi are NaN with fewer than 2 seeds.
    """
    confidence = _check_confidence(confidence)
    x = _clean_scores(scores, "scores")
    point = iqm(x)
    if x.size < 2:
        return point, math.nan, math.nan
    rng = _check_rng(rng)
    boot = iqm(x[rng.integers(0, x.size, size=(int(n_boot), x.size))], axis=1)
    lo, hi = _percentiles(boot, confidence)
    return point, float(lo), float(hi)


def probability_of_improvement_ci(
    x: np.ndarray,
    y: np.ndarray,
    *,
    n_boot: int = 2000,
    confidence: float = 0.95,
    rng: np.random.Generator | None = None,
) -> tuple[float, float, float]:
    """`probability_of_improvement(x, y)` with a percentile-bootstrap interval.

    x: (n_x,), y: (n_y,) per-seed scores; the two methods' seeds are resampled
    independently (they are different runs), as rliable does.
    Returns (poi, lo, hi).
    """
    confidence = _check_confidence(confidence)
    x, y = _clean_scores(x, "x"), _clean_scores(y, "y")
    point = probability_of_improvement(x, y)
    rng = _check_rng(rng)
    n_boot = int(n_boot)
    boot = np.empty(n_boot)
    rx, ry, m = _ranks(x, y)  # rank once; resampling ranks is resampling scores
    chunk = max(1, _CHUNK_ELEMENTS // (x.size + y.size + m))
    for start in range(0, n_boot, chunk):
        n = min(chunk, n_boot - start)
        xs = rx[rng.integers(0, x.size, size=(n, x.size))]
        ys = ry[rng.integers(0, y.size, size=(n, y.size))]
        boot[start : start + n] = _poi_resamples(xs, ys, m)
    lo, hi = _percentiles(boot, confidence)
    return point, float(lo), float(hi)


def aggregate_curve(
    seed: np.ndarray,
    step_end: np.ndarray,
    values: np.ndarray,
    grid: np.ndarray,
    *,
    confidence: float = 0.95,
    method: str = "bootstrap",
    n_boot: int = 2000,
    rng: np.random.Generator | None = None,
) -> dict[str, np.ndarray]:
    """Everything one learning curve needs, from long-format episode (or eval) rows.

    seed, step_end, values: (rows,) columns; grid: (points,) right edges (`common_grid`).
    Returns a dict of (points,) arrays, ready for `pandas.DataFrame` and the figures:
    step (= grid), mean, lo, hi (`mean_ci`), min, max (`min_max`), seeds (how many
    seeds have an episode in the bin).
    """
    _, matrix = seed_matrix(seed, step_end, values, grid)
    mean, lo, hi = mean_ci(matrix, confidence=confidence, method=method, n_boot=n_boot, rng=rng)
    mn, mx = min_max(matrix)
    return {
        "step": np.asarray(grid, dtype=float),
        "mean": mean,
        "lo": lo,
        "hi": hi,
        "min": mn,
        "max": mx,
        "seeds": np.sum(~np.isnan(matrix), axis=0),
    }
