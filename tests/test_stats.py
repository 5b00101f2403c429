"""Tests of qdcli.stats: hand-checkable matrices, and scipy as the reference where exact."""

import math
import time

import numpy as np
import pytest
from scipy import stats as sps

from qdcli.analysis import stats
from qdcli.errors import QdError

NAN = np.nan


# ------------------------------------------------------------------------ binning


def test_common_grid_is_right_edges():
    np.testing.assert_array_equal(stats.common_grid(100, 4), [25, 50, 75, 100])


@pytest.mark.parametrize("args", [(0, 4), (-5, 4), (100, 0), (np.nan, 3)])
def test_common_grid_rejects_bad_input(args):
    with pytest.raises(QdError):
        stats.common_grid(*args)


def test_bin_by_step_edges_belong_to_the_bin_they_close():
    grid = np.array([10.0, 20.0, 30.0, 40.0])
    # 10 is on edge 0 -> bin 0; 11 and 20 -> bin 1; bin 2 empty; 35 -> bin 3; 41 dropped.
    steps = np.array([3, 10, 11, 20, 35, 41])
    values = np.array([1.0, 3.0, 10.0, 20.0, 7.0, 1000.0])
    out = stats.bin_by_step(steps, values, grid)
    np.testing.assert_array_equal(out, [2.0, 15.0, NAN, 7.0])


def test_bin_by_step_ignores_nan_values_and_orders_freely():
    grid = np.array([10.0, 20.0])
    out = stats.bin_by_step(np.array([15, 5, 12]), np.array([NAN, 4.0, 2.0]), grid)
    np.testing.assert_array_equal(out, [4.0, 2.0])


@pytest.mark.parametrize(
    "grid", [np.array([]), np.array([1.0, 1.0]), np.array([2.0, 1.0]), np.ones((2, 2))]
)
def test_bin_by_step_rejects_bad_grid(grid):
    with pytest.raises(QdError, match="grid"):
        stats.bin_by_step(np.array([1.0]), np.array([1.0]), grid)


def test_bin_by_step_rejects_mismatched_lengths():
    with pytest.raises(QdError, match="same length"):
        stats.bin_by_step(np.array([1, 2]), np.array([1.0]), np.array([5.0]))


def test_seed_matrix_matches_per_seed_binning():
    grid = np.array([10.0, 20.0, 30.0])
    seed = np.array([7, 3, 7, 3, 7, 3])
    step = np.array([5, 5, 25, 15, 30, 16])
    val = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    ids, m = stats.seed_matrix(seed, step, val, grid)
    np.testing.assert_array_equal(ids, [3, 7])
    # seed 3: bin0 {2}, bin1 {4, 6}, bin2 empty; seed 7: bin0 {1}, bin1 empty, bin2 {3, 5}
    np.testing.assert_array_equal(m, [[2.0, 5.0, NAN], [1.0, NAN, 4.0]])
    for k, s in enumerate(ids):
        rows = seed == s
        np.testing.assert_array_equal(m[k], stats.bin_by_step(step[rows], val[rows], grid))


def test_aggregate_curve_combines_binning_ci_and_minmax():
    seed = np.array([0, 0, 1, 1, 2])
    step = np.array([5, 15, 5, 15, 5])
    val = np.array([1.0, 10.0, 3.0, 20.0, 5.0])
    out = stats.aggregate_curve(seed, step, val, np.array([10.0, 20.0]), method="t")
    np.testing.assert_array_equal(out["step"], [10.0, 20.0])
    np.testing.assert_array_equal(out["mean"], [3.0, 15.0])
    np.testing.assert_array_equal(out["min"], [1.0, 10.0])
    np.testing.assert_array_equal(out["max"], [5.0, 20.0])
    np.testing.assert_array_equal(out["seeds"], [3, 2])
    half = sps.t.ppf(0.975, 2) * 2.0 / np.sqrt(3)
    np.testing.assert_allclose([out["lo"][0], out["hi"][0]], [3 - half, 3 + half], rtol=1e-10)


# ------------------------------------------------------------------ point estimates

# rliable's check: every column's mean, median and IQM are all 1.5.
HAND = np.array([[0.0, 3.0], [1.0, 2.0], [2.0, 1.0], [3.0, 0.0]])


def test_hand_matrix_mean_median_iqm():
    mean, _, _ = stats.mean_ci(HAND, method="t")
    np.testing.assert_array_equal(mean, [1.5, 1.5])
    np.testing.assert_array_equal(np.median(HAND, axis=0), [1.5, 1.5])
    np.testing.assert_array_equal(stats.iqm(HAND), [1.5, 1.5])


def test_iqm_trims_a_quarter_each_side():
    # 8 values: cut 2 each side -> mean of 2, 3, 4, 100 (sorted middle) = 27.25
    x = np.array([100.0, -50.0, 2.0, 3.0, 4.0, 1e6, -1e6, 100.0])
    assert stats.iqm(x) == pytest.approx(np.mean([2.0, 3.0, 4.0, 100.0]))


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6, 7, 9, 13, 20, 50])
def test_iqm_matches_scipy_trim_mean(n):
    x = np.random.default_rng(n).normal(size=(n, 3))
    np.testing.assert_allclose(stats.iqm(x), sps.trim_mean(x, 0.25, axis=0), rtol=1e-12)
    np.testing.assert_allclose(stats.iqm(x.T, axis=1), sps.trim_mean(x, 0.25, axis=0))


def test_iqm_drops_nan_per_column():
    x = np.array([[0.0, NAN], [1.0, 5.0], [2.0, NAN], [3.0, NAN]])
    np.testing.assert_array_equal(stats.iqm(x), [1.5, 5.0])
    assert np.isnan(stats.iqm(np.array([NAN, NAN])))


def test_min_max_ignores_nan():
    m = np.array([[1.0, NAN, NAN], [3.0, 2.0, NAN], [-1.0, 4.0, NAN]])
    lo, hi = stats.min_max(m)
    np.testing.assert_array_equal(lo, [-1.0, 2.0, NAN])
    np.testing.assert_array_equal(hi, [3.0, 4.0, NAN])


# ------------------------------------------------------------------ t interval


def test_t_interval_matches_scipy_exactly():
    m = np.random.default_rng(3).normal(10, 2, size=(7, 5))
    mean, lo, hi = stats.mean_ci(m, method="t", confidence=0.9)
    elo, ehi = sps.t.interval(0.9, 6, loc=m.mean(axis=0), scale=sps.sem(m, axis=0))
    np.testing.assert_allclose(mean, m.mean(axis=0), rtol=1e-14)
    np.testing.assert_allclose(lo, elo, rtol=1e-10)
    np.testing.assert_allclose(hi, ehi, rtol=1e-10)


def test_mean_ci_defaults_to_the_t_interval_without_an_rng():
    m = np.array([[0.0], [2.0]])
    assert stats.mean_ci(m) == stats.mean_ci(m, method="t")


def test_t_interval_hand_case():
    # Two seeds 0 and 2: mean 1, sd sqrt(2), se 1, so the 95% bounds are 1 -+ t(0.975, 1).
    mean, lo, hi = stats.mean_ci(np.array([[0.0], [2.0]]), method="t")
    t = np.tan(np.pi * 0.475)
    np.testing.assert_allclose([mean[0], lo[0], hi[0]], [1.0, 1 - t, 1 + t], rtol=1e-12)


def test_t_interval_nan_columns_use_their_own_seed_count():
    m = np.array([[1.0, 5.0, NAN], [3.0, NAN, NAN], [5.0, NAN, NAN]])
    mean, lo, hi = stats.mean_ci(m, method="t")
    np.testing.assert_array_equal(mean[1:], [5.0, NAN])
    assert np.isnan(lo[1:]).all() and np.isnan(hi[1:]).all()
    half = sps.t.ppf(0.975, 2) * 2.0 / np.sqrt(3)  # sd of (1, 3, 5) is 2
    np.testing.assert_allclose([lo[0], hi[0]], [3 - half, 3 + half], rtol=1e-10)


# ------------------------------------------------------------------ bootstrap


def test_bootstrap_ci_close_to_scipy_percentile_bootstrap():
    rng = np.random.default_rng(0)
    m = rng.gamma(2.0, 3.0, size=(20, 4))
    mean, lo, hi = stats.mean_ci(m, method="bootstrap", n_boot=20000, rng=np.random.default_rng(1))
    res = sps.bootstrap(
        (m,), np.mean, axis=0, n_resamples=20000, method="percentile", random_state=2
    )
    width = res.confidence_interval.high - res.confidence_interval.low
    np.testing.assert_allclose(mean, m.mean(axis=0))
    # Monte-Carlo error of a 2.5% quantile from 20000 resamples is ~1% of the width.
    np.testing.assert_allclose(lo, res.confidence_interval.low, atol=0.05 * width.max())
    np.testing.assert_allclose(hi, res.confidence_interval.high, atol=0.05 * width.max())


def test_bootstrap_constant_column_has_zero_width():
    m = np.array([[2.0, 1.0], [2.0, 3.0], [2.0, 5.0]])
    _, lo, hi = stats.mean_ci(m, method="bootstrap", n_boot=500, rng=np.random.default_rng(0))
    assert lo[0] == hi[0] == 2.0
    assert 1.0 <= lo[1] < 3.0 < hi[1] <= 5.0


def test_bootstrap_is_deterministic_for_a_seed_and_chunking_does_not_matter(monkeypatch):
    m = np.random.default_rng(5).normal(size=(10, 30))
    m[::3, ::4] = NAN
    a = stats.mean_ci(m, method="bootstrap", n_boot=300, rng=np.random.default_rng(9))
    b = stats.mean_ci(m, method="bootstrap", n_boot=300, rng=np.random.default_rng(9))
    monkeypatch.setattr(stats, "_CHUNK_ELEMENTS", 7)  # many tiny chunks, same draws
    c = stats.mean_ci(m, method="bootstrap", n_boot=300, rng=np.random.default_rng(9))
    for x, y, z in zip(a, b, c, strict=True):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, z)
    d = stats.mean_ci(m, method="bootstrap", n_boot=300, rng=np.random.default_rng(10))
    assert not np.array_equal(a[1], d[1])


def test_bootstrap_resamples_only_present_seeds():
    # Column 1 has seeds {0, 10} only; resampling 2 of 2 gives means 0, 5, 10, never NaN.
    m = np.array([[1.0, 0.0], [2.0, NAN], [3.0, 10.0], [4.0, NAN]])
    boot = stats._bootstrap_means(m, 4000, np.random.default_rng(0))
    assert set(np.unique(boot[:, 1])) == {0.0, 5.0, 10.0}
    assert np.mean(boot[:, 1] == 5.0) == pytest.approx(0.5, abs=0.03)


def test_mean_ci_fewer_than_two_seeds_gives_nan_bounds():
    m = np.array([[1.0, NAN, 2.0], [NAN, NAN, 4.0]])
    for method in stats.METHODS:
        mean, lo, hi = stats.mean_ci(m, method=method, n_boot=50, rng=np.random.default_rng(0))
        np.testing.assert_array_equal(mean, [1.0, NAN, 3.0])
        assert np.isnan(lo[:2]).all() and np.isnan(hi[:2]).all()
        assert lo[2] <= 3.0 <= hi[2]


def test_mean_ci_rejects_bad_arguments():
    m = np.ones((3, 2))
    with pytest.raises(QdError, match="unknown CI method"):
        stats.mean_ci(m, method="bca")
    with pytest.raises(QdError, match="confidence"):
        stats.mean_ci(m, method="t", confidence=95)
    with pytest.raises(TypeError, match="rng"):
        stats.mean_ci(m, method="bootstrap")  # bootstrap without an explicit rng
    with pytest.raises(QdError, match="matrix"):
        stats.mean_ci(np.ones((2, 2, 2)), method="t")


def test_iqm_ci_brackets_point_and_is_deterministic():
    x = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, NAN])
    a = stats.iqm_ci(x, n_boot=1000, rng=np.random.default_rng(0))
    b = stats.iqm_ci(x, n_boot=1000, rng=np.random.default_rng(0))
    assert a == b
    point, lo, hi = a
    assert point == 3.5
    assert 0.0 <= lo < point < hi <= 7.0
    single = stats.iqm_ci(np.array([4.0]), rng=np.random.default_rng(0))
    assert single[0] == 4.0 and np.isnan(single[1]) and np.isnan(single[2])


# --------------------------------------------------------- probability of improvement


def test_probability_of_improvement_hand_cases():
    x = np.array([1.0, 2.0, 3.0])
    assert stats.probability_of_improvement(x, x) == 0.5
    assert stats.probability_of_improvement(x + 10, x) == 1.0
    assert stats.probability_of_improvement(x, x + 10) == 0.0
    # pairs of (2, 2) vs (1, 2): 2>1 twice (wins), 2=2 twice (half) -> (2 + 1) / 4
    assert stats.probability_of_improvement(np.array([2.0, 2.0]), np.array([1.0, 2.0])) == 0.75
    assert stats.probability_of_improvement(np.array([1.0, NAN]), np.array([0.0])) == 1.0


def test_probability_of_improvement_matches_mann_whitney():
    rng = np.random.default_rng(4)
    x = rng.integers(0, 6, size=23).astype(float)  # many ties
    y = rng.integers(1, 7, size=17).astype(float)
    u = sps.mannwhitneyu(x, y).statistic
    assert stats.probability_of_improvement(x, y) == pytest.approx(u / (23 * 17), rel=1e-14)


def test_probability_of_improvement_ci():
    rng = np.random.default_rng(6)
    x, y = rng.normal(1.0, 1.0, 30), rng.normal(0.0, 1.0, 25)
    a = stats.probability_of_improvement_ci(x, y, n_boot=2000, rng=np.random.default_rng(1))
    assert a == stats.probability_of_improvement_ci(x, y, n_boot=2000, rng=np.random.default_rng(1))
    point, lo, hi = a
    assert point == stats.probability_of_improvement(x, y)
    assert 0.0 <= lo < point < hi <= 1.0
    # Brute-force pairwise table on the same resamples gives the same bootstrap values.
    r = np.random.default_rng(2)
    xs = x[r.integers(0, 30, (50, 30))]
    ys = y[r.integers(0, 25, (50, 25))]
    rx, ry, m = stats._ranks(x, y)
    r = np.random.default_rng(2)
    fast = stats._poi_resamples(rx[r.integers(0, 30, (50, 30))], ry[r.integers(0, 25, (50, 25))], m)
    slow = ((xs[:, :, None] > ys[:, None, :]) + 0.5 * (xs[:, :, None] == ys[:, None, :])).mean(
        axis=(1, 2)
    )
    np.testing.assert_allclose(fast, slow, rtol=1e-14)


def test_probability_of_improvement_rejects_empty():
    with pytest.raises(QdError, match="no scores"):
        stats.probability_of_improvement(np.array([NAN]), np.array([1.0]))


def test_bin_extremes_are_single_episodes_of_all_seeds():
    grid = np.array([10.0, 20.0, 30.0])
    # Bin 0 holds 1, 7 and 4 (two seeds mixed): its lowest and highest episode are 1 and 7,
    # while per-seed means would be (1 + 7) / 2 and 4. Bin 1 has one episode, bin 2 none.
    steps = np.array([3, 5, 9, 15, 31])
    values = np.array([1.0, 7.0, 4.0, 2.0, 99.0])
    lo, hi = stats.bin_extremes(steps, values, grid)
    np.testing.assert_array_equal(lo, [1.0, 2.0, NAN])
    np.testing.assert_array_equal(hi, [7.0, 2.0, NAN])
    curve = stats.aggregate_curve(np.array([0, 0, 1, 1, 1]), steps, values, grid)
    np.testing.assert_array_equal(curve["min"], [4.0, 2.0, NAN])  # seed 0: 4, seed 1: 4
    np.testing.assert_array_equal(curve["min_episode"], [1.0, 2.0, NAN])


# ------------------------------------------------------------- Welch, Newcombe, power


def test_welch_hand_case_and_scipy():
    # x = (0, 2, 4): mean 2, var 4; y = (10, 14): mean 12, var 8. se^2 = 4/3 + 8/2 = 16/3;
    # df = (16/3)^2 / ((4/3)^2 / 2 + 4^2 / 1) = 1.68421...
    diff, lo, hi, df = stats.welch_ci(np.array([0.0, 2, 4]), np.array([10.0, 14]))
    assert diff == -10.0
    assert df == pytest.approx((16 / 3) ** 2 / ((4 / 3) ** 2 / 2 + 16), rel=1e-12)
    half = sps.t.ppf(0.975, df) * np.sqrt(16 / 3)
    assert (lo, hi) == pytest.approx((-10 - half, -10 + half), rel=1e-12)
    ref = sps.ttest_ind([0.0, 2, 4], [10.0, 14], equal_var=False).confidence_interval()
    assert (lo, hi) == pytest.approx((ref.low, ref.high), rel=1e-10)


def test_welch_needs_two_values_each_and_handles_zero_spread():
    assert np.isnan(stats.welch_ci(np.array([1.0]), np.array([1.0, 2.0]))[1])
    assert stats.welch_ci(np.array([3.0, 3.0]), np.array([1.0, 1.0]))[:3] == (2.0, 2.0, 2.0)


def test_newcombe_variance_is_hanley_mcneil_with_n_star():
    # Hanley-McNeil at theta, with Q1 = theta / (2 - theta), Q2 = 2 theta^2 / (1 + theta)
    # and both (n - 1) replaced by N* = (3 + 5) / 2 - 1 = 3.
    t, nx, ny = 0.7, 3, 5
    q1, q2 = t / (2 - t), 2 * t * t / (1 + t)
    hm = (t * (1 - t) + 3 * (q1 - t * t) + 3 * (q2 - t * t)) / (nx * ny)
    assert stats.newcombe_variance(t, nx, ny) == pytest.approx(hm, rel=1e-14)


def test_newcombe_interval_4_vs_4_separated_is_not_a_point():
    # theta_hat = 1, m = n = 4, N* = 3: the lower bound solves
    # (1 - t)^2 = z^2 t (1 - t) / 16 [1 + 3 (1 - t) / (2 - t) + 3 t / (1 + t)]; divided by
    # (1 - t) and multiplied by (2 - t)(1 + t) it is a cubic, solved here by np.roots.
    z2 = sps.norm.ppf(0.975) ** 2
    c = z2 / 16
    left = np.polymul(np.polymul([-1, 1], [-1, 2]), [1, 1])  # (1 - t)(2 - t)(1 + t)
    inner = np.polyadd(np.polyadd(np.polymul([-1, 2], [1, 1]), 3 * np.polymul([-1, 1], [1, 1])),
                       3 * np.polymul([1, 0], [-1, 2]))  # fmt: skip
    roots = np.roots(np.polysub(left, c * np.polymul([1, 0], inner)))
    real = [r.real for r in roots if abs(r.imag) < 1e-12 and 0 < r.real < 1]
    assert len(real) == 1
    lo, hi = stats.newcombe_interval(1.0, 4, 4)
    assert lo == pytest.approx(real[0], abs=1e-10) and hi == 1.0
    assert lo == pytest.approx(0.5823, abs=1e-4)
    point, plo, phi = stats.probability_of_improvement_ci(np.arange(4.0) + 10, np.arange(4.0))
    assert (point, plo, phi) == (1.0, lo, hi)


def test_newcombe_interval_symmetry_and_bounds():
    lo, hi = stats.newcombe_interval(0.5, 6, 6)
    assert lo == pytest.approx(1 - hi, abs=1e-12) and 0 < lo < 0.5 < hi < 1
    a = stats.newcombe_interval(0.8, 5, 7)
    b = stats.newcombe_interval(0.2, 7, 5)  # P(Y > X) = 1 - P(X > Y), sizes swapped
    assert a == pytest.approx((1 - b[1], 1 - b[0]), abs=1e-10)
    z = sps.norm.ppf(0.975)
    for bound in a:  # each bound solves the score equation
        assert abs(0.8 - bound) == pytest.approx(
            z * np.sqrt(stats.newcombe_variance(bound, 5, 7)), abs=1e-9
        )
    # More seeds, narrower.
    wide, narrow = stats.newcombe_interval(0.7, 4, 4), stats.newcombe_interval(0.7, 20, 20)
    assert wide[1] - wide[0] > narrow[1] - narrow[0]


def test_probability_of_improvement_ci_rejects_an_unknown_method():
    with pytest.raises(QdError, match="P\\(X > Y\\) interval"):
        stats.probability_of_improvement_ci(np.ones(2), np.ones(2), method="exact")


@pytest.mark.parametrize(
    ("d", "groups", "n"),
    # The usual table (two-sided 5%, 80% power): one-sample/paired d = 1 needs 10, d = 0.5
    # needs 34; two independent groups need 17 and 64 per group (Cohen 1988; G*Power).
    [(1.0, 1, 10), (0.5, 1, 34), (1.0, 2, 17), (0.5, 2, 64)],
)
def test_seeds_needed_matches_the_textbook_table(d, groups, n):
    assert stats.seeds_needed(d * 3.0, 3.0, groups=groups) == n  # only d = effect / sd counts
    assert (
        stats.t_power(d, 1.0, n, groups=groups) >= 0.8 > stats.t_power(d, 1.0, n - 1, groups=groups)
    )


def test_seeds_needed_edges():
    assert stats.seeds_needed(0.0, 1.0) is None
    assert stats.seeds_needed(math.nan, 1.0) is None
    assert stats.seeds_needed(1.0, 0.0) == 2
    assert stats.seeds_needed(100.0, 1.0) == 2  # huge effect: the fewest a t interval takes
    assert stats.seeds_needed(0.001, 1.0, max_n=50) is None
    assert stats.seeds_needed(-1.0, 1.0) == 10  # the side does not matter, the size does


# ------------------------------------------------------------------ speed


def test_twenty_seeds_of_100k_episodes_aggregate_fast():
    rng = np.random.default_rng(0)
    seeds, episodes = 20, 100_000
    seed = np.repeat(np.arange(seeds), episodes)
    step = np.cumsum(rng.integers(50, 150, size=(seeds, episodes)), axis=1).ravel()
    values = rng.normal(size=seeds * episodes)
    start = time.perf_counter()
    grid = stats.common_grid(step.max(), 200)
    _, m = stats.seed_matrix(seed, step, values, grid)
    mean, lo, hi = stats.mean_ci(m, method="bootstrap", n_boot=2000, rng=np.random.default_rng(1))
    elapsed = time.perf_counter() - start
    assert m.shape == (20, 200)
    assert np.all(lo <= mean) and np.all(mean <= hi)
    assert elapsed < 5.0, f"aggregation took {elapsed:.2f} s"
