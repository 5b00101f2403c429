"""Running many seeds at once: local worker processes, each pinned to its own core.

Seeds are independent and fully seeded, so how many run at once (and where) never
changes their results. Workers send `Progress` records back over a queue; the parent
draws them (display.py) and collects failures into one error at the end.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from qdcli.errors import QdError
from qdcli.runner import Progress, SeedTask, run_seed, with_core

_worker_core: int | None = None
_worker_progress = None


def available_cores() -> list[int]:
    return sorted(os.sched_getaffinity(0))


def run_tasks(
    tasks: Sequence[SeedTask], workers: int, on_progress: Callable[[Progress], None]
) -> None:
    """Run every task to completion; raise one QdError naming the seeds that failed."""
    if not tasks:
        return
    cores = available_cores()
    workers = max(1, min(workers, len(tasks)))
    if workers == 1:
        _run_inline(tasks, cores[0], on_progress)
        return
    ctx = mp.get_context("spawn")  # no engine or threads are inherited by a worker
    progress_q = ctx.Queue()
    core_q = ctx.Queue()
    for i in range(workers):
        core_q.put(cores[i % len(cores)])
    failures: list[str] = []
    with ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_init_worker, initargs=(core_q, progress_q)
    ) as pool:
        pending = {pool.submit(_work, t): t for t in tasks}
        while pending:
            done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            _drain(progress_q, on_progress)
            for fut in done:
                task = pending.pop(fut)
                err = fut.exception()
                if err is not None:
                    failures.append(f"seed {task.seed}: {err}")
        _drain(progress_q, on_progress)
    if failures:
        raise QdError("; ".join(failures))


def _run_inline(tasks, core: int, on_progress) -> None:
    """One worker: run in this process, pinned for the duration, then unpinned."""
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {core})
    try:
        for t in tasks:
            run_seed(with_core(t, None), on_progress)
    finally:
        os.sched_setaffinity(0, before)


def _init_worker(core_q, progress_q) -> None:
    global _worker_core, _worker_progress
    _worker_core = core_q.get()
    _worker_progress = progress_q
    os.sched_setaffinity(0, {_worker_core})


def _work(task: SeedTask) -> None:
    try:
        run_seed(with_core(task, _worker_core), _worker_progress.put)
    except QdError:
        raise
    except Exception as err:  # make a worker's unexpected failure one readable line
        raise QdError(f"{type(err).__name__}: {err}") from None


def _drain(q, on_progress) -> None:
    while True:
        try:
            on_progress(q.get_nowait())
        except queue.Empty:
            return
