"""Schedules: the thesis's α and ε schedules (docs/runs.md) at hand-computed points."""

import numpy as np
import pytest

from qdcli.agent.schedules import RateTable, value
from qdcli.config import Schedule

ALPHA_TRAIN = Schedule(start=0.5, end=0.001, steps=300_000)
EPS_TRAIN = Schedule(start=0.3, end=0.01, steps=2_500_000)
ALPHA_FINETUNE = Schedule(start=0.01, end=0.0, steps=1_500_000)


@pytest.mark.parametrize(
    ("schedule", "step", "expected"),
    [
        # alpha 0.5 -> 0.001 over 3e5: middle = (0.5 + 0.001) / 2 = 0.2505
        (ALPHA_TRAIN, 0, 0.5),
        (ALPHA_TRAIN, 150_000, 0.2505),
        (ALPHA_TRAIN, 75_000, 0.5 - 0.499 / 4),  # a quarter of the way: 0.37525
        (ALPHA_TRAIN, 300_000, 0.001),
        (ALPHA_TRAIN, 1_000_000, 0.001),
        # epsilon 0.3 -> 0.01 over 2.5e6, then constant 0.01
        (EPS_TRAIN, 0, 0.3),
        (EPS_TRAIN, 1_250_000, 0.155),
        (EPS_TRAIN, 2_000_000, 0.3 - 0.29 * 0.8),  # 0.068
        (EPS_TRAIN, 2_500_000, 0.01),
        (EPS_TRAIN, 3_000_000, 0.01),
        # finetune alpha 0.01 -> 0 over the whole run
        (ALPHA_FINETUNE, 0, 0.01),
        (ALPHA_FINETUNE, 750_000, 0.005),
        (ALPHA_FINETUNE, 1_500_000, 0.0),
        (ALPHA_FINETUNE, 2_000_000, 0.0),
    ],
)
def test_value_at_points(schedule, step, expected):
    got = value(schedule, step)
    assert isinstance(got, float)
    assert got == pytest.approx(expected, rel=1e-12, abs=1e-15)


def test_value_vectorised_matches_scalar():
    steps = np.array([[0, 150_000], [300_000, 400_000]])
    got = value(ALPHA_TRAIN, steps)
    assert got.shape == (2, 2)
    np.testing.assert_allclose(got, [[0.5, 0.2505], [0.001, 0.001]], rtol=1e-12)


def test_zero_steps_is_end_at_once():
    s = Schedule(start=0.5, end=0.01, steps=0)
    assert value(s, 0) == 0.01
    assert value(s, 10) == 0.01
    np.testing.assert_array_equal(value(s, np.arange(3)), [0.01, 0.01, 0.01])


def test_negative_step_is_start():
    assert value(EPS_TRAIN, -5) == 0.3


def test_increasing_schedule():
    # Nothing assumes start > end.
    s = Schedule(start=0.0, end=1.0, steps=4)
    assert [value(s, k) for k in range(6)] == [0.0, 0.25, 0.5, 0.75, 1.0, 1.0]


def test_rate_table_holds_value_exactly_for_every_step():
    alpha, epsilon = Schedule(0.1, 0.0, 2500), Schedule(1.0, 0.1, 0)
    table = RateTable(alpha, epsilon, size=64)
    for step in [0, 1, 63, 64, 65, 2499, 2500, 3000, 5, 200]:  # forwards, and back again
        first, alphas, epsilons = table.window(step)
        for s in (step, step + 1):
            assert alphas[s - first] == value(alpha, s)
            assert epsilons[s - first] == value(epsilon, s)
