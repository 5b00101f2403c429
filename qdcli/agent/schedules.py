"""Annealing schedules for the learning rate α and the exploration rate ε (thesis 6.3).

A `Schedule(start, end, steps)` is linear from `start` at learning step 0 to `end` at
learning step `steps`, then held at `end`. Pure functions, no state: the runner asks for
the value at its global learning-step counter, so a resumed run gets the same values.
"""

from __future__ import annotations

import numpy as np

from qdcli.config import Schedule


def value(schedule: Schedule, step: int | np.ndarray) -> float | np.ndarray:
    """The scheduled value at learning step(s) `step` (0-based count of steps taken).

    step: a non-negative int, or an integer array of any shape (e.g. for plotting).
    Returns a float for an int step, else a float64 array of `step`'s shape.
    Negative steps are treated as step 0; `schedule.steps == 0` means `end` at once.
    """
    if isinstance(step, int | np.integer):  # the runner's per-step call: plain floats, fast
        if schedule.steps <= 0 or step >= schedule.steps:
            return float(schedule.end)
        frac = max(int(step), 0) / schedule.steps
        return float(schedule.start + (schedule.end - schedule.start) * frac)
    if schedule.steps <= 0:
        if np.ndim(step) == 0:
            return float(schedule.end)
        return np.full(np.shape(step), float(schedule.end))
    # Fraction of the annealing window done, clipped to [0, 1]: held at `end` after it.
    frac = np.clip(np.asarray(step, dtype=np.float64) / schedule.steps, 0.0, 1.0)
    out = schedule.start + (schedule.end - schedule.start) * frac
    if np.ndim(out) == 0:
        return float(out)
    return out


class RateTable:
    """α and ε for a window of steps, as lists of `value`'s floats, refilled as the steps
    move past it. Why: right after each engine step every Python call runs on cold caches
    (~2 us each in `qd bench`'s profile), so the training loop reads its two rates by list
    index and calls `value` in a batch once per `size` steps."""

    def __init__(self, alpha: Schedule, epsilon: Schedule, size: int = 1024) -> None:
        self._alpha, self._epsilon, self._size = alpha, epsilon, size
        self._start, self._end = 0, 0  # steps [start, end) have both values and the next
        self._alphas: list[float] = []
        self._epsilons: list[float] = []

    def window(self, step: int) -> tuple[int, list[float], list[float]]:
        """(first step, α values, ε values) of a window holding steps `step` and
        `step + 1`; the values at step s are at index s - first."""
        if not self._start <= step < self._end:
            steps = range(step, step + self._size + 1)
            self._start, self._end = step, step + self._size
            self._alphas = [value(self._alpha, s) for s in steps]
            self._epsilons = [value(self._epsilon, s) for s in steps]
        return self._start, self._alphas, self._epsilons
