"""Evaluations on spare workers: the same evals.parquet, row for row, as inline."""

from __future__ import annotations

from pathlib import Path

import pytest
from same_run import assert_same_run
from typer.testing import CliRunner

from qdcli.cli.app import app
from qdcli.run.folder.logs import EVALS, read_log
from qdcli.run.loop.eval_pool import share_spare_workers
from qdcli.run.loop.tasks import EvalTask, SeedTask
from qdcli.run.workers.backends import available_cores

REPO = Path(__file__).resolve().parent.parent
runner = CliRunner()

# Episodes end within 100 steps; evaluations at 0, 300, 600 (mid-episode) and 700, with
# a checkpoint at 400 that must wait for the evaluation at 300.
TINY = f"""
base = "{REPO / "experiments" / "quick.toml"}"
checkpoint_every = 400
[maps.deathmatch_practice]
timeout = 300
[maps.validation]
timeout = 300
"""
ARGS = ("--seeds", "1", "--steps", "700", "--eval-every", "300", "--eval-episodes", "2")


def _train(cfg: Path, results: Path, name: str, workers: int) -> Path:
    args = ["train", "--config", cfg, "--results", results, "--name", name, *ARGS]
    result = runner.invoke(app, [str(a) for a in [*args, "--workers", workers]])
    assert result.exit_code == 0, result.output
    return results / name


@pytest.mark.engine
@pytest.mark.skipif(len(available_cores()) < 2, reason="needs a spare core")
def test_offloaded_evaluations_give_the_inline_rows(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    inline = _train(cfg, tmp_path, "inline", 1)
    offloaded = _train(cfg, tmp_path, "offloaded", 2)  # one seed, one spare core
    events = (offloaded / "seed=0" / "events.log").read_text()
    assert "evaluations on 1 spare worker(s)" in events
    assert "spare worker" not in (inline / "seed=0" / "events.log").read_text()
    a = read_log(inline / "seed=0" / "evals.parquet", EVALS)
    b = read_log(offloaded / "seed=0" / "evals.parquet", EVALS)
    assert [(r["eval_index"], r["train_step"], r["eval_episode"]) for r in a] == [
        (i, step, e) for i, step in enumerate([0, 300, 600, 700]) for e in range(2)
    ]
    assert [r["score"] for r in a] == [r["score"] for r in b]
    assert_same_run(inline, offloaded)  # every column but wall_s, both logs and weights


def _seed_task(seed: int, eval_episodes: int = 2) -> SeedTask:
    return SeedTask(Path("r"), "r", "train", seed, None, (), 100, eval_episodes, 0.0)


def test_spare_workers_go_round_robin_to_evaluating_seeds():
    tasks = [_seed_task(0), _seed_task(1, eval_episodes=0), _seed_task(2)]
    assert [t.eval_workers for t in share_spare_workers(tasks, 3)] == [2, 0, 1]
    assert [t.eval_workers for t in share_spare_workers(tasks, 1)] == [1, 0, 0]
    assert share_spare_workers(tasks, 0) == tasks
    evaluate = EvalTask(Path("r"), "r", 0, None, Path("w"), None, 1, 0.0)
    assert share_spare_workers([evaluate], 3) == [evaluate]


@pytest.mark.skipif(len(available_cores()) < 2, reason="needs a spare core")
def test_a_pinned_seeds_evaluator_runs_on_a_core_of_its_own():
    """A seed process is pinned to its core, so its evaluators inherit that one core:
    they must look for a free slot among the cores the seed had before pinning."""
    import os

    from qdcli.run.loop.eval_pool import EvalPool
    from qdcli.run.machine.cores import core_slot

    with core_slot() as seed_core:
        assert os.sched_getaffinity(0) == {seed_core}
        pool = EvalPool(1)
        try:
            evaluator = pool._pool.submit(os.sched_getaffinity, 0).result(timeout=60)
        finally:
            pool.close()
    assert len(evaluator) == 1 and seed_core not in evaluator
