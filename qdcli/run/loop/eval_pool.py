"""Evaluations of a training seed, inline or on spare worker processes.

An evaluation point plays `eval_episodes` frozen-weights episodes; its generator is
derived from (seed, phase index, evaluation index) and its engine seeds from (seed,
episode index), so where and when it runs cannot change its rows. `evaluate_point` is
that computation; the seed loop calls it inline, or hands a frozen copy of the agent
(copied at submission, so training may go on changing the original) to an
`EvalPool`: spawn processes that each hold a core slot (cores.py) for their life
and keep one engine per map. Rows come back in submission order (`collect`), so
evals.parquet is the same file, row for row, as inline.

Checkpoints: a checkpoint never refers to an unfinished evaluation. The seed loop
waits for every submitted evaluation (`collect(wait=True)`) before it writes one, so resuming
needs nothing beyond today's checkpoint. That puts a wait on the critical path only
where a checkpoint falls while an evaluation is still running (with offloading the
loop no longer checkpoints right after each evaluation, only at `checkpoint_every`
and at the end of a phase).
"""

from __future__ import annotations

import copy
import multiprocessing as mp
import os
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import replace

from qdcli.agent.modular_agent import ModularAgent
from qdcli.agent.modules import Module
from qdcli.errors import EngineCrash
from qdcli.run.loop.evaluation import EvalPoint, eval_rng, evaluate_agent
from qdcli.run.loop.tasks import Phase, SeedTask
from qdcli.run.machine.cores import machine_cores, pin_for_life
from qdcli.run.machine.processes import die_with_parent, prepare_worker_process
from qdcli.world.session import GameSession

SessionFor = Callable[[str], GameSession]


def evaluate_point(
    task: SeedTask,
    phase: Phase,
    phase_index: int,
    eval_index: int,
    train_step: int,
    modules: list[Module],
    agent: ModularAgent,
    session_for: SessionFor,
    on_episode: Callable[[int, dict], None] | None = None,
) -> list[dict]:
    """The evals rows of one evaluation point of a seed task (`evaluate_agent`).
    on_episode: called after each episode (the live display's "evaluating i/n")."""
    return evaluate_agent(
        lambda: session_for(phase.eval_map),
        modules,
        agent,
        EvalPoint(task.run, task.method, task.seed, phase.name, eval_index, train_step),
        episodes=task.eval_episodes,
        epsilon=task.eval_epsilon,
        rng=eval_rng(task.seed, phase_index, eval_index),
        on_episode=on_episode,
    )


# -------------------------------------------------------------- the evaluator processes

_sessions: dict[str, GameSession] = {}
_core: int | None = None  # this evaluator's core slot (None: every slot taken, unpinned)


def _init_evaluator(parent: int, cores: list[int]) -> None:
    """cores: the seed process's own before it pinned itself (it inherits one core)."""
    global _core

    die_with_parent(parent)
    _core = pin_for_life(cores)
    prepare_worker_process()


def _evaluate_in_worker(
    task: SeedTask, phase: Phase, phase_index: int, eval_index: int, train_step: int, frozen
) -> list[dict]:
    modules, agent = frozen

    def session_for(map_name: str) -> GameSession:
        if map_name not in _sessions:
            _sessions[map_name] = GameSession.from_config(
                task.config, task.config.maps[map_name], core=_core
            )
        return _sessions[map_name]

    try:
        point = (task, phase, phase_index, eval_index, train_step)
        return evaluate_point(*point, modules, agent, session_for)
    except EngineCrash:
        for s in _sessions.values():
            s.close()
        _sessions.clear()  # a fresh engine for the seed's rerun from its checkpoint
        raise


class EvalPool:
    """Evaluation points of one seed on `workers` processes, collected in submission
    order."""

    def __init__(self, workers: int) -> None:
        self._workers = workers
        self._pool = self._start()
        self._pending: list[Future] = []

    def _start(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            self._workers,
            mp_context=mp.get_context("spawn"),
            initializer=_init_evaluator,
            initargs=(os.getpid(), machine_cores()),
        )

    def submit(
        self,
        task: SeedTask,
        phase: Phase,
        phase_index: int,
        eval_index: int,
        train_step: int,
        modules: list[Module],
        agent: ModularAgent,
    ) -> None:
        # Copied now: training goes on changing `agent` (the pool sends it later).
        frozen = copy.deepcopy((modules, agent))
        args = (task, phase, phase_index, eval_index, train_step, frozen)
        try:
            self._pending.append(self._pool.submit(_evaluate_in_worker, *args))
        except BrokenProcessPool:
            raise EngineCrash("an evaluation worker died") from None

    def collect(self, *, wait: bool = False) -> list[list[dict]]:
        """The rows of each finished evaluation point at the head of the queue (every
        one with wait=True), oldest first."""
        out = []
        while self._pending and (wait or self._pending[0].done()):
            fut = self._pending.pop(0)
            try:
                out.append(fut.result())
            except BrokenProcessPool:
                raise EngineCrash("an evaluation worker died") from None
        return out

    def discard(self) -> None:
        """Forget submitted evaluations and start fresh evaluators (the seed restarts
        from its checkpoint after a crash, perhaps of an evaluator)."""
        self._pending.clear()
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = self._start()

    def close(self) -> None:
        self._pending.clear()
        self._pool.shutdown(wait=True, cancel_futures=True)


def share_spare_workers(tasks: Sequence, spare: int) -> list:
    """Hand the workers beyond one per task to the seed tasks that evaluate, round
    robin (those beyond the spare workers evaluate inline)."""
    evaluating = [i for i, t in enumerate(tasks) if isinstance(t, SeedTask) and t.eval_episodes]
    out = list(tasks)
    if spare <= 0 or not evaluating:
        return out
    for k, i in enumerate(evaluating):
        n = spare // len(evaluating) + (k < spare % len(evaluating))
        if n:
            out[i] = replace(out[i], eval_workers=n)
    return out
