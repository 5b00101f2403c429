"""Comparing two run folders: the same rows (wall-clock columns aside) and weights."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from qdcli.agent.weights import load_weights
from qdcli.run.folder.logs import WALL_CLOCK_COLUMNS, read_run


def frames(run_dir: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(episodes, evals) of every seed, without the columns that differ between runs."""
    drop = [*WALL_CLOCK_COLUMNS, "run"]
    eps = read_run(run_dir, "episodes").drop(columns=drop)
    evs = read_run(run_dir, "evals").drop(columns=drop)
    return eps, evs


def assert_same_run(a: Path, b: Path) -> None:
    ea, va = frames(a)
    eb, vb = frames(b)
    pd.testing.assert_frame_equal(ea, eb)
    pd.testing.assert_frame_equal(va, vb)
    for wa in sorted(a.glob("seed=*/weights.npz")):
        fa, fb = load_weights(wa), load_weights(b / wa.parent.name / "weights.npz")
        for name, m in fa.modules.items():
            np.testing.assert_array_equal(m.weights, fb.modules[name].weights)
