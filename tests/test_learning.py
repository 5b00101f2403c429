"""Proof that it learns, on the real maps with small budgets: a pretrained module beats
the untrained (all-ones) agent by a clear margin over 10-20 greedy evaluation episodes.

The untrained agent is the evaluation at step 0 of the same run: the same 20 episodes
(engine seeds depend only on seed and episode index), played before any update.
"""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from qdcli.cli.app import app
from qdcli.run.folder.logs import read_run


def pretrain(tmp_path, module: str, steps: int, episodes: int = 20):
    result = CliRunner().invoke(
        app,
        [
            "pretrain",
            "--module",
            module,
            "--config",
            "experiments/quick.toml",
            "--seeds",
            "2",
            "--steps",
            str(steps),
            "--eval-every",
            "0",
            "--eval-episodes",
            str(episodes),
            "--results",
            str(tmp_path),
            "--name",
            module,
            "--workers",
            "2",
        ],
    )
    assert result.exit_code == 0, result.output
    evals = read_run(tmp_path / module, "evals")
    assert (evals.groupby(["seed", "eval_index"]).size() == episodes).all()
    per_seed = evals.groupby(["seed", "train_step"]).score.mean().unstack()
    return per_seed[0], per_seed[steps]  # untrained, trained; one value per seed


@pytest.mark.engine
def test_pretrained_health_module_beats_the_untrained_one(tmp_path):
    before, after = pretrain(tmp_path, "health", 30_000)
    print(f"health_gathering: untrained {before.tolist()} -> trained {after.tolist()}")
    assert (after > before).all()
    assert after.mean() >= before.mean() + 15  # at least 1.5 more medikits per episode


@pytest.mark.engine
def test_pretrained_shooting_module_beats_the_untrained_one(tmp_path):
    # 10,000 steps and 10 episodes (measured: 50 -> 542 and 60 -> 445 per seed)
    before, after = pretrain(tmp_path, "shooting", 10_000, episodes=10)
    print(f"shooting_practice: untrained {before.tolist()} -> trained {after.tolist()}")
    assert (after > before + 100).all()
    assert after.mean() >= before.mean() + 250  # 2.5 more kills' worth of score
