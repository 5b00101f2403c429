"""Executing a plan: the one way every command (train, pretrain, rotate, finetune,
evaluate, experiment run) turns a `RunPlan` into results on disk."""

from __future__ import annotations

from qdcli.errors import QdError
from qdcli.run.loop.progress import ProgressFn
from qdcli.run.planning.plan import RunPlan, check_plan
from qdcli.run.planning.run_dir import discard_unstarted_run, prepare_run_dir
from qdcli.run.workers.backends import check_backend, run_tasks


def execute(
    plan: RunPlan,
    on_progress: ProgressFn,
    *,
    resume: bool,
    argv: list[str],
    workers: int | None = None,
    backend: str = "local",
    address: str | None = None,
) -> None:
    """Create the run directory and its run.toml (or check them on resume), then run
    every task to completion through the backend. The backend is checked before
    anything is written, and so is the plan (WADs, --from weights): a refused plan
    leaves no run folder, and neither does a new run refused before any seed produced
    anything. A failed seed raises one QdError line naming it."""
    check_backend(backend, address)
    check_plan(plan)
    prepare_run_dir(plan, resume=resume, argv=argv)
    try:
        run_tasks(plan.tasks, workers, on_progress, backend=backend, address=address)
    except QdError:
        # A new run refused in its first seconds (a map the engine will not load) made
        # only its run.toml and lock: removed, so the same command can be given again.
        if not resume:
            discard_unstarted_run(plan.run_dir)
        raise
