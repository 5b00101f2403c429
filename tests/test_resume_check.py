"""A checkpoint's counters against the seed's plan (qdcli/run/loop/resume_check.py)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from qdcli.config import Schedule, load_config
from qdcli.errors import QdError
from qdcli.run.folder.checkpoint import Checkpoint
from qdcli.run.loop.resume_check import check_checkpoint, checkpoint_problem
from qdcli.run.loop.tasks import Phase, SeedTask

CFG = load_config("quick")
SCHED = Schedule(start=0.1, end=0.0, steps=100)


def _phase(name: str, steps: int = 100) -> Phase:
    return Phase(name, (name,), ("validation",), 0, steps, SCHED, SCHED, True, "validation")


# Two phases of 100 steps (pretrain of two modules), an evaluation every 50 steps:
# evaluations at 0, 50 and 100 of each phase.
TASK = SeedTask(Path("run"), "run", "pretrain", 0, CFG, (_phase("ammo"), _phase("health")),
                50, 1, 0.0)  # fmt: skip
AGENT = {"module_names": ["health"]}
MID = Checkpoint(phase_index=1, phase_step=40, total_step=140, episode=3, eval_index=1,
                 agent=AGENT, finished={"ammo": np.zeros((6, 3))}, done=False,
                 n_episode_rows=3, n_eval_rows=4)  # fmt: skip
BOTH = {"ammo": np.zeros((6, 3)), "health": np.zeros((6, 3))}
END = replace(MID, phase_index=2, phase_step=0, total_step=200, eval_index=0, agent=None,
              finished=BOTH, done=True)  # fmt: skip


@pytest.mark.parametrize("ckpt", [MID, END, replace(END, done=False),
                                  replace(MID, phase_index=0, total_step=40, finished={},
                                          agent={"module_names": ["ammo"]}),
                                  replace(MID, phase_step=0, total_step=100, eval_index=0,
                                          agent=None)])  # fmt: skip
def test_points_of_the_run_pass(ckpt):
    assert checkpoint_problem(ckpt, TASK) is None


@pytest.mark.parametrize(
    "change, problem",
    [
        ({"done": True}, "done = true in phase 2 of 2"),
        ({"phase_index": 99}, "phase_index = 99, the run has 2 phase(s)"),
        ({"total_step": 10**18}, "total_step = 1000000000000000000, the plan's count there is 140"),
        ({"agent": None}, "no agent state for a phase in progress"),
        ({"eval_index": 10**6}, "eval_index = 1000000, the phase has at most 3 evaluations"),
        ({"phase_step": 101, "total_step": 201}, "phase_step = 101, the phase has 100 steps"),
        ({"finished": {}}, "finished modules [], the plan's are ['ammo']"),
        ({"agent": {"module_names": ["ammo"]}}, "agent state of modules ['ammo']"),
        ({"n_episode_rows": 2}, "2 episode rows for 3 episodes"),
    ],
)
def test_points_off_the_run_are_named(change, problem):
    assert checkpoint_problem(replace(MID, **change), TASK) == problem


def test_a_finished_run_with_a_phase_in_progress_is_refused():
    assert checkpoint_problem(replace(END, phase_step=5, total_step=205), TASK) == (
        "a finished run's checkpoint holds a phase in progress"
    )


def test_check_checkpoint_is_one_line_naming_the_file():
    with pytest.raises(QdError, match=r"^ck.npz: checkpoint does not fit this run's plan \("):
        check_checkpoint(replace(MID, done=True), TASK, Path("ck.npz"))


@pytest.mark.engine
@pytest.mark.parametrize("method", ["pretrain", "rotate"])
def test_every_checkpoint_of_a_real_run_is_a_point_of_its_plan(tmp_path, monkeypatch, method):
    """The invariants resume_check.py checks hold at every save of a real run (phases,
    evaluations, rotation), so that no real resume is ever refused by them."""
    from typer.testing import CliRunner

    from qdcli.cli.app import app
    from qdcli.run.loop import seed_loop

    saved, problems = [], []

    def checked_save(self, st, agent):
        real_save_state(self, st, agent)
        from qdcli.run.folder.checkpoint import load_checkpoint

        ckpt = load_checkpoint(self.ckpt_path)
        saved.append(ckpt)
        problems.append(checkpoint_problem(ckpt, self.task))

    real_save_state = seed_loop._Seed.save_state
    monkeypatch.setattr(seed_loop._Seed, "save_state", checked_save)
    steps = "150" if method == "pretrain" else "600"
    result = CliRunner().invoke(app, [
        method, "--config", "quick", "--results", str(tmp_path), "--name", "r", "--seeds", "1",
        "--steps", steps, "--eval-every", "100", "--eval-episodes", "1",
        "--checkpoint-every", "50", "--workers", "1",
    ])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert len(saved) >= 3 and saved[-1].done
    assert problems == [None] * len(saved)
