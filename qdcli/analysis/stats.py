"""Aggregate per-seed learning curves into point estimates with confidence intervals.

Pure NumPy, no file I/O, no global random state (every resampling function takes an
explicit `numpy.random.Generator`). The seed is the unit of replication: episodes are
first averaged within one seed and one step bin, then the resulting (seeds x points)
matrix is summarised across seeds.

Conventions: a "matrix" is a float array of shape (seeds, points); NaN marks a bin in
which a seed has no episode. Intervals are two-sided with level `confidence`.

Few seeds: a percentile bootstrap over n seeds is too narrow for small n (it uses z,
not t, and the plug-in spread; at n = 4 its 95% interval of a normal mean covers about
80%, measured), and a bootstrap of P(X > Y) between two separated groups gives 1 [1, 1].
So means get Student's t interval (`mean_ci(method="t")`, the default; `welch_ci` for
a difference between two runs), P(X > Y) gets Newcombe's score interval
(`newcombe_interval`, his method 5), and `seeds_needed` turns a per-seed spread into the
seeds a t interval needs. The bootstrap stays as an option. Quantiles: scipy.stats.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy import optimize
from scipy import stats as sps

from qdcli.errors import QdError

METHODS = ("t", "bootstrap")  # mean_ci's methods; the first is the default

POI_METHODS = ("newcombe", "bootstrap")  # probability_of_improvement_ci's; the first is the default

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


def bin_extremes(
    step_end: np.ndarray, values: np.ndarray, grid: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest single episode value within each step bin, over all rows given
    (all seeds together): the thesis's Figures 8/10/12/14, "the highest and lowest scores
    obtained each episode across runs", on a step grid.

    step_end, values: (rows,) of any number of seeds; grid: (points,) right edges,
    binned as in `bin_by_step`. Returns two (points,) arrays, NaN where a bin is empty.
    """
    grid = _check_grid(grid)
    idx, values, keep = _bin_index(step_end, values, grid)
    lo = np.full(grid.size, np.inf)
    hi = np.full(grid.size, -np.inf)
    np.minimum.at(lo, idx[keep], values[keep])
    np.maximum.at(hi, idx[keep], values[keep])
    empty = np.isinf(lo)
    return np.where(empty, np.nan, lo), np.where(empty, np.nan, hi)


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
    method: str = "t",
    n_boot: int = 2000,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean across seeds with a confidence interval at every point.

    matrix: (seeds, points) (or (seeds,) for one point); NaN = seed missing there.
    method: "t" = mean +- t_{(1+c)/2, k-1} * sd / sqrt(k) with k the seeds present (the
    default: right at any k if seeds are roughly normal, and not too narrow at small k);
    "bootstrap" = percentile bootstrap over seeds (needs `rng`, `n_boot` resamples).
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
        with np.errstate(invalid="ignore"):
            t = np.where(k >= 2, sps.t.ppf(0.5 + confidence / 2, np.maximum(k, 2) - 1), np.nan)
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
    method: str = "newcombe",
    n_boot: int = 2000,
    confidence: float = 0.95,
    rng: np.random.Generator | None = None,
) -> tuple[float, float, float]:
    """`probability_of_improvement(x, y)` with an interval.

    x: (n_x,), y: (n_y,) per-seed scores of two different runs.
    method: "newcombe" (default) = `newcombe_interval`, a score interval that does not
    shrink to a point when the groups are separated (4 vs 4 seeds, all of x above all
    of y: 1.00 [0.58, 1.00], not the bootstrap's 1.00 [1.00, 1.00]); "bootstrap" =
    percentile bootstrap resampling each run's seeds independently (rliable's, needs
    `rng`). Returns (poi, lo, hi).
    """
    confidence = _check_confidence(confidence)
    if method not in POI_METHODS:
        raise QdError(f"unknown P(X > Y) interval {method!r}; expected one of "
                      f"{', '.join(POI_METHODS)}")  # fmt: skip
    x, y = _clean_scores(x, "x"), _clean_scores(y, "y")
    point = probability_of_improvement(x, y)
    if method == "newcombe":
        lo, hi = newcombe_interval(point, x.size, y.size, confidence=confidence)
        return point, lo, hi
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


def newcombe_variance(theta: float, n_x: int, n_y: int) -> float:
    """Variance of the Mann-Whitney estimate of P(X > Y) = theta, Newcombe's form.

    Hanley and McNeil's variance with its Q1 = theta / (2 - theta) and Q2 = 2 theta^2 /
    (1 + theta) written out, and both group sizes minus one replaced by N* = (n_x +
    n_y) / 2 - 1 (Newcombe 2006, Stat Med 25:559, methods 4 and 5):
        theta (1 - theta) / (n_x n_y) * [1 + N* ((1 - theta) / (2 - theta) + theta / (1 + theta))]
    """
    n_star = (n_x + n_y) / 2.0 - 1.0
    bracket = 1.0 + n_star * ((1.0 - theta) / (2.0 - theta) + theta / (1.0 + theta))
    return theta * (1.0 - theta) / (n_x * n_y) * bracket


def newcombe_interval(
    theta: float, n_x: int, n_y: int, *, confidence: float = 0.95
) -> tuple[float, float]:
    """Newcombe's score interval (method 5) for P(X > Y) from n_x and n_y values.

    The bounds are the two solutions theta of (theta_hat - theta)^2 = z^2 V(theta), with V
    `newcombe_variance` at theta itself (not at theta_hat, which is what lets a
    separated result 1.0 keep a lower bound below 1, as Wilson's interval does for a
    proportion). z = the normal quantile at (1 + confidence) / 2. Returns (lo, hi) in
    [0, 1]; (nan, nan) with a group of fewer than 1 value.
    """
    confidence = _check_confidence(confidence)
    if n_x < 1 or n_y < 1 or not 0.0 <= theta <= 1.0:
        return math.nan, math.nan
    z = float(sps.norm.ppf(0.5 + confidence / 2))

    def gap(t: float) -> float:  # > 0 outside the interval, < 0 inside
        return abs(theta - t) - z * math.sqrt(max(newcombe_variance(t, n_x, n_y), 0.0))

    # At theta_hat = 0 or 1 the variance there is 0, so gap(theta_hat) = 0 is no inside
    # point; one just inside is (the variance grows like the distance, the gap like its
    # square root).
    inside = min(max(theta, 1e-12), 1.0 - 1e-12)
    lo = 0.0 if gap(0.0) <= 0 else optimize.brentq(gap, 0.0, inside, xtol=1e-14)
    hi = 1.0 if gap(1.0) <= 0 else optimize.brentq(gap, inside, 1.0, xtol=1e-14)
    return float(lo), float(hi)


def welch_ci(
    x: np.ndarray, y: np.ndarray, *, confidence: float = 0.95
) -> tuple[float, float, float, float]:
    """mean(x) - mean(y) of two independent runs' per-seed values, Welch's t interval.

    x: (n_x,), y: (n_y,); NaN values dropped. The standard error is sqrt(s_x^2 / n_x +
    s_y^2 / n_y) and the degrees of freedom Welch-Satterthwaite's, so unequal spreads
    and seed counts are allowed. Returns (difference, lo, hi, df); lo, hi and df are NaN
    when either run has fewer than 2 values, and lo = hi = the difference when both
    spreads are 0.
    """
    confidence = _check_confidence(confidence)
    x, y = _clean_scores(x, "x"), _clean_scores(y, "y")
    diff = float(x.mean() - y.mean())
    if x.size < 2 or y.size < 2:
        return diff, math.nan, math.nan, math.nan
    vx, vy = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
    se2 = vx + vy
    if se2 == 0.0:
        return diff, diff, diff, math.nan
    df = se2**2 / (vx**2 / (x.size - 1) + vy**2 / (y.size - 1))
    half = float(sps.t.ppf(0.5 + confidence / 2, df)) * math.sqrt(se2)
    return diff, diff - half, diff + half, float(df)


# ------------------------------------------------------------------------- power


def t_power(effect: float, sd: float, n: int, *, groups: int = 1, confidence: float = 0.95):
    """Chance that a t interval at `confidence` lies entirely on the effect's side of 0.

    effect: the true mean (groups=1: of one run's, or of paired, per-seed values) or
    difference of means (groups=2: two independent runs of n seeds each); sd: the
    per-seed standard deviation (groups=2: the root mean square of the two). With the
    noncentral t: P(T' > t_{(1+c)/2}), T' ~ t(df, effect / se), df = n - 1 or 2n - 2,
    se = sd / sqrt(n) or sd sqrt(2 / n). This is the one-sided power of the two-sided
    test (the far tail, which would say the opposite, is left out).
    """
    confidence = _check_confidence(confidence)
    if groups not in (1, 2):
        raise QdError(f"t_power: groups must be 1 or 2, got {groups}")
    if n < 2 or not sd > 0:
        return math.nan
    df = n - 1 if groups == 1 else 2 * n - 2
    se = sd / math.sqrt(n) if groups == 1 else sd * math.sqrt(2.0 / n)
    crit = sps.t.ppf(0.5 + confidence / 2, df)
    return float(sps.nct.sf(crit, df, abs(effect) / se))


def seeds_needed(
    effect: float,
    sd: float,
    *,
    groups: int = 1,
    confidence: float = 0.95,
    power: float = 0.8,
    max_n: int = 10_000,
) -> int | None:
    """The fewest seeds (per run) whose t interval excludes 0 with chance `power`.

    effect, sd, groups as in `t_power`. Known values (two-sided 5%, power 0.8): effect /
    sd = 1 needs 10 seeds for one run (paired) and 17 per run for two runs; 0.5 needs 34
    and 64. Returns None when no n up to max_n is enough (or effect is 0 or NaN), and 2
    when even 2 seeds are enough (a t interval needs 2).
    """
    if not (math.isfinite(effect) and math.isfinite(sd)) or effect == 0:
        return None
    if sd == 0:
        return 2

    def short(n: int) -> bool:
        return t_power(effect, sd, n, groups=groups, confidence=confidence) < power

    if not short(2):
        return 2
    if short(max_n):
        return None
    lo, hi = 2, max_n  # power grows with n: bisect for the first n that is enough
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if short(mid) else (lo, mid)
    return hi


def aggregate_curve(
    seed: np.ndarray,
    step_end: np.ndarray,
    values: np.ndarray,
    grid: np.ndarray,
    *,
    confidence: float = 0.95,
    method: str = "t",
    n_boot: int = 2000,
    rng: np.random.Generator | None = None,
) -> dict[str, np.ndarray]:
    """Everything one learning curve needs, from long-format episode (or eval) rows.

    seed, step_end, values: (rows,) columns; grid: (points,) right edges (`common_grid`).
    Returns a dict of (points,) arrays, ready for `pandas.DataFrame` and the figures:
    step (= grid), mean, lo, hi (`mean_ci`), min, max (`min_max`: of the per-seed bin
    means), min_episode, max_episode (`bin_extremes`: of single episodes, all seeds),
    seeds (how many seeds have an episode in the bin).
    """
    _, matrix = seed_matrix(seed, step_end, values, grid)
    lo_ep, hi_ep = bin_extremes(step_end, values, grid)
    mean, lo, hi = mean_ci(matrix, confidence=confidence, method=method, n_boot=n_boot, rng=rng)
    mn, mx = min_max(matrix)
    return {
        "step": np.asarray(grid, dtype=float),
        "mean": mean,
        "lo": lo,
        "hi": hi,
        "min": mn,
        "max": mx,
        "min_episode": lo_ep,
        "max_episode": hi_ep,
        "seeds": np.sum(~np.isnan(matrix), axis=0),
    }
