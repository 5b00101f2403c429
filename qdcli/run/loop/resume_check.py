"""A checkpoint checked against the plan of the seed that resumes from it.

`load_checkpoint` checks a checkpoint's types; this checks that its counters are a
point the uninterrupted run passes through (run/loop/seed_loop.py keeps these
invariants at every save): a checkpoint saying `done` mid-run, `phase_index = 99` or
`total_step = 1e18` is refused with one line instead of resuming to a "complete" run
without weights or with logs unlike the uninterrupted run's.
"""

from __future__ import annotations

from pathlib import Path

from qdcli.errors import QdError
from qdcli.run.folder.checkpoint import Checkpoint
from qdcli.run.loop.tasks import SeedTask, evals_due


def checkpoint_problem(ckpt: Checkpoint, task: SeedTask) -> str | None:
    """Why `ckpt` is no point of `task`'s run, or None."""
    phases = task.phases
    if ckpt.phase_index > len(phases):
        return f"phase_index = {ckpt.phase_index}, the run has {len(phases)} phase(s)"
    done_phases = phases[: ckpt.phase_index]
    if ckpt.phase_index == len(phases):  # every phase trained: only the weights remain
        if ckpt.phase_step or ckpt.eval_index or ckpt.agent is not None:
            return "a finished run's checkpoint holds a phase in progress"
    else:
        phase = phases[ckpt.phase_index]
        if ckpt.done:
            return f"done = true in phase {ckpt.phase_index + 1} of {len(phases)}"
        if ckpt.phase_step > phase.steps:
            return f"phase_step = {ckpt.phase_step}, the phase has {phase.steps} steps"
        most = evals_due(phase.steps, phase.steps, task.eval_every)
        if ckpt.eval_index > most:
            return f"eval_index = {ckpt.eval_index}, the phase has at most {most} evaluations"
        if ckpt.agent is None and (ckpt.phase_step or ckpt.eval_index):
            return "no agent state for a phase in progress"
        if ckpt.agent is not None and list(ckpt.agent.get("module_names", ())) != list(
            phase.modules
        ):
            return f"agent state of modules {ckpt.agent.get('module_names')!r}"
    expected_total = sum(p.steps for p in done_phases) + ckpt.phase_step
    if ckpt.total_step != expected_total:
        return f"total_step = {ckpt.total_step}, the plan's count there is {expected_total}"
    finished = sorted(m for p in done_phases for m in p.modules)
    if sorted(ckpt.finished) != finished:
        return f"finished modules {sorted(ckpt.finished)}, the plan's are {finished}"
    if ckpt.n_episode_rows != ckpt.episode:
        return f"{ckpt.n_episode_rows} episode rows for {ckpt.episode} episodes"
    return None


def check_checkpoint(ckpt: Checkpoint, task: SeedTask, path: Path) -> None:
    """Refuse (one QdError line naming `path`) a checkpoint that is no point of the run."""
    problem = checkpoint_problem(ckpt, task)
    if problem:
        raise QdError(
            f"{path}: checkpoint does not fit this run's plan ({problem}); "
            "delete the seed folder to rerun the seed"
        )
