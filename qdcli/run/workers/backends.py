"""Running many seeds at once: local worker processes or Ray tasks, one core each.

Seeds are independent and fully seeded, so how many run at once, where, and how
often a worker dies never changes their results: a seed task always starts by
resuming from its own checkpoint (`run/loop/seed_loop.run_seed`), and a checkpoint is written
with the logs at an episode boundary, so a rerun replays nothing twice.

Backends (`run_tasks(..., backend=...)`):

local (default)
    A spawn-process pool of `workers` processes, each holding a core slot for its
    life (cores.py: slots are shared by every qd process on the machine, so two runs
    side by side never pin to the same core). A worker that dies (killed, out of
    memory, an engine segfault) breaks the whole pool: the seeds not yet finished
    are resubmitted on a fresh pool, each resuming from its last checkpoint, at most
    `MAX_POOL_RESTARTS` times. With one worker the seeds run in this process.
    With more workers than seeds, the spare workers evaluate the seeds' frozen
    weights while they train (eval_pool.py).
    Workers die with the qd process (PR_SET_PDEATHSIG), and engines with their
    worker (world/engine_guard.py): a `kill -9` of qd leaves nothing running.

ray
    One seed = one Ray task with `num_cpus=1` and `max_retries=MAX_WORKER_RETRIES`:
    Ray reruns a task whose worker process died, and the rerun resumes from the
    checkpoint. With `address` it joins an existing cluster (`ray.init(address=...)`),
    without it it starts a local Ray instance with one CPU per available core.
    Pinning: Ray schedules at most one 1-CPU task per CPU of a node but does not say
    which core, so a task takes a node-local core slot (cores.py) while the seed
    runs. With no free slot (a node advertising more CPUs than it has cores, or
    other qd runs on it) the task runs unpinned and says so in the seed's events.log.
    Progress: tasks send `Progress` records to a small actor (`num_cpus=0`, fire and
    forget); the driver drains it a few times a second into the same display as the
    local backend.

Where results land: the same `results/<run>/seed=<k>/` layout with either backend.
Local workers write their seed folder in place. A Ray task writes to a node-local
staging folder and ships the seed folder's files back to the driver after each
checkpoint and at the end (ship.py); the driver writes them into the run, and a task
Ray retries starts from the last files shipped, so no node needs the results folder.
Every node also needs qdcli installed (same version) with its maps.

Each seed's events.log says where it ran: host, pid and core of the worker that
started (or resumed) it.
"""

from __future__ import annotations

import functools
import multiprocessing as mp
import os
import queue
import socket
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import replace
from pathlib import Path

from qdcli.errors import QdError
from qdcli.run.folder.checkpoint import checkpoint_path, load_checkpoint
from qdcli.run.folder.event_log import append_event
from qdcli.run.folder.logs import seed_dir
from qdcli.run.loop.eval_pool import share_spare_workers
from qdcli.run.loop.progress import Progress
from qdcli.run.loop.seed_loop import run_seed
from qdcli.run.loop.tasks import EvalTask, SeedTask, with_core
from qdcli.run.machine.cores import available_cores, core_slot, pin_for_life
from qdcli.run.machine.processes import die_with_parent, prepare_worker_process
from qdcli.run.workers.ship import folder_files, input_files, seed_key, staged, write_files
from qdcli.world.engine_guard import reap_orphan_engines

BACKENDS = ("local", "ray")
MAX_POOL_RESTARTS = 3  # local: fresh pools after a worker died, per run_tasks call
MAX_WORKER_RETRIES = 3  # ray: reruns of a task whose worker died
RAY_MISSING = "--backend ray needs the ray extra: pip install 'qdcli[ray]'"

Task = SeedTask | EvalTask

_worker_core: int | None = None  # a pool worker's core slot, held for its life
_worker_progress = None


def check_backend(backend: str, address: str | None = None) -> None:
    """Refuse an unknown backend, a missing ray extra, or --address without ray,
    before anything is written."""
    if backend not in BACKENDS:
        raise QdError(f"--backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "ray":
        _import_ray()
    elif address:
        raise QdError("--address only applies with --backend ray")


def run_tasks(
    tasks: Sequence[Task],
    workers: int | None,
    on_progress: Callable[[Progress], None],
    *,
    backend: str = "local",
    address: str | None = None,
) -> None:
    """Run every task to completion; raise one QdError naming the seeds that failed.

    workers: parallel seeds (local default and cap: the available cores; ray default:
    as many as the cluster schedules).
    """
    check_backend(backend, address)
    if not tasks:
        return
    for t in tasks:  # an unreadable or foreign checkpoint: refused before anything starts
        if isinstance(t, SeedTask):
            load_checkpoint(checkpoint_path(seed_dir(t.run_dir, t.seed)))
    if backend == "ray":
        _run_ray(tasks, workers, on_progress, address)
    else:
        _run_local(tasks, workers or len(available_cores()), on_progress)


# ------------------------------------------------------------------ one seed, anywhere


def _run_one(task: Task, core: int | None, progress) -> None:
    """What every worker process (pool or Ray) does for one task."""
    prepare_worker_process()
    _note_start(task, core)
    run_seed(with_core(task, core), progress)


def _note_start(task: Task, core: int | None) -> None:
    """A line in the seed's events.log saying where the seed (re)starts: host, pid and
    core, and the checkpoint it resumes from (a retry after a dead worker, --resume)."""
    if not isinstance(task, SeedTask):
        return
    folder = seed_dir(task.run_dir, task.seed)
    ckpt = load_checkpoint(checkpoint_path(folder))
    if ckpt is not None and ckpt.done:
        return
    where = f"on {socket.gethostname()} pid {os.getpid()} core {core}"
    if ckpt is None:
        append_event(folder, f"starting {where}")
    else:
        append_event(
            folder,
            f"resuming from checkpoint at step {ckpt.total_step} "
            f"(phase {ckpt.phase_index}, episode {ckpt.episode}) {where}",
        )


def _absolute(task: Task) -> Task:
    """Paths a worker elsewhere (another cwd, another node) can open."""
    task = replace(task, run_dir=Path(task.run_dir).resolve())
    if isinstance(task, EvalTask):
        record = task.record_dir.resolve() if task.record_dir is not None else None
        return replace(task, weights=Path(task.weights).resolve(), record_dir=record)
    phases = tuple(
        replace(p, init_weights=Path(p.init_weights).resolve()) if p.init_weights else p
        for p in task.phases
    )
    return replace(task, phases=phases)


def _one_line(err: BaseException) -> str:
    if isinstance(err, OSError) and err.strerror:  # a full or read-only disk, say
        return f"{err.filename}: {err.strerror}" if err.filename else err.strerror
    text = str(err).strip().splitlines()
    if isinstance(err, QdError):
        return text[0] if text else type(err).__name__
    return f"{type(err).__name__}: {text[0]}" if text else type(err).__name__


# ---------------------------------------------------------------------------- local


def _run_local(tasks, workers: int, on_progress) -> None:
    workers = min(workers, len(available_cores()))
    tasks = share_spare_workers(tasks, workers - len(tasks))  # more workers than seeds
    workers = max(1, min(workers, len(tasks)))
    if workers == 1:
        _run_inline(tasks, on_progress)
        return
    remaining, failures, restarts = list(tasks), [], 0
    while remaining:
        died, failed = _run_pool(remaining, workers, on_progress)
        failures += failed
        if not died:
            break
        restarts += 1
        if restarts > MAX_POOL_RESTARTS:
            failures += [
                f"seed {t.seed}: a worker process died {restarts} times; its checkpoint is "
                "kept (continue with --resume)"
                for t in died
            ]
            break
        for t in died:
            if isinstance(t, SeedTask):
                append_event(
                    seed_dir(t.run_dir, t.seed),
                    f"a worker process died (pool restart {restarts}); resubmitting",
                )
        reap_orphan_engines()  # the engines of the dead and of the terminated workers
        remaining = died
        workers = min(workers, len(remaining))
    if failures:
        raise QdError("; ".join(failures))


def _run_pool(tasks, workers: int, on_progress):
    """One pool over `tasks`. Returns (tasks whose worker died, failure lines)."""
    ctx = mp.get_context("spawn")  # no engine or threads are inherited by a worker
    progress_q = ctx.Queue()
    failures: list[str] = []
    died: list[Task] = []
    with ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_init_worker, initargs=(os.getpid(), progress_q)
    ) as pool:
        pending = {pool.submit(_work, t): t for t in tasks}
        while pending:
            done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            _drain(progress_q, on_progress)
            for fut in done:
                task = pending.pop(fut)
                err = fut.exception()
                if isinstance(err, BrokenProcessPool):
                    died.append(task)
                elif err is not None:
                    failures.append(f"seed {task.seed}: {err}")
        _drain(progress_q, on_progress)
    died.sort(key=lambda t: t.seed)
    return died, failures


def _run_inline(tasks, on_progress) -> None:
    """One worker: run in this process, on a core slot for the duration."""
    with core_slot() as core:
        for t in tasks:
            _note_start(t, core)
            run_seed(with_core(t, None), on_progress)


def _init_worker(parent: int, progress_q) -> None:
    global _worker_core, _worker_progress
    die_with_parent(parent)
    _worker_progress = progress_q
    _worker_core = pin_for_life()


def _work(task: Task) -> None:
    try:
        _run_one(task, _worker_core, _worker_progress.put)
    except QdError:
        raise
    except Exception as err:  # make a worker's unexpected failure one readable line
        raise QdError(_one_line(err)) from None


def _drain(q, on_progress) -> None:
    while True:
        try:
            on_progress(q.get_nowait())
        except queue.Empty:
            return


# ------------------------------------------------------------------------------ ray


def _import_ray():
    try:
        import ray
    except ImportError:
        raise QdError(RAY_MISSING) from None
    return ray


def _ray_work(task: Task, sink, inputs: dict[str, bytes]) -> None:
    """The body of one Ray task (runs on a worker node): in a node-local staging
    folder, shipping the seed folder back through `sink` (ship.py)."""
    ray = _import_ray()
    key = seed_key(task)

    def send(files: dict[str, bytes]) -> None:
        ray.get(sink.ship.remote(key, files))

    start = ray.get(sink.files.remote(key))
    with (
        core_slot() as core,
        staged(task, start, inputs, send, sink.put.remote) as (local, progress),
    ):
        if core is None and isinstance(task, SeedTask):
            append_event(seed_dir(local.run_dir, task.seed), "no free core slot: running unpinned")
        try:
            _run_one(local, core, progress)
        except QdError:
            raise
        except Exception as err:
            raise QdError(_one_line(err)) from None
        progress.final()


@functools.cache
def _ray_remotes():
    ray = _import_ray()

    @ray.remote(num_cpus=0)
    class ProgressSink:
        """Progress records, and the latest shipped files of each seed folder (keyed by
        its path on the driver): what the driver writes, and where a retry resumes."""

        def __init__(self) -> None:
            self.items: list[Progress] = []
            self.latest: dict[str, dict[str, bytes]] = {}
            self.unwritten: dict[str, dict[str, bytes]] = {}

        def put(self, p: Progress) -> None:
            self.items.append(p)

        def drain(self) -> list[Progress]:
            out, self.items = self.items, []
            return out

        def keep(self, key: str, files: dict[str, bytes]) -> None:
            self.latest[key] = files

        def ship(self, key: str, files: dict[str, bytes]) -> None:
            self.latest[key] = self.unwritten[key] = files

        def files(self, key: str) -> dict[str, bytes]:
            return self.latest.get(key, {})

        def drain_files(self) -> dict[str, dict[str, bytes]]:
            out, self.unwritten = self.unwritten, {}
            return out

    work = ray.remote(num_cpus=1, max_retries=MAX_WORKER_RETRIES)(_ray_work)
    return ProgressSink, work


def _start_ray(ray, address: str | None) -> bool:
    """Connect to `address`, or start a local instance sized to this machine. Returns
    whether this call started it (and so must shut it down)."""
    if ray.is_initialized():
        return False
    quiet = {"log_to_driver": False, "logging_level": "ERROR", "configure_logging": True}
    try:
        if address:
            ray.init(address=address, **quiet)
        else:
            ray.init(
                num_cpus=len(available_cores()),
                include_dashboard=False,
                object_store_memory=100 * 1024**2,  # tasks pass configs, not data
                **quiet,
            )
    except (ConnectionError, RuntimeError, ValueError) as err:
        where = f"--address {address}" if address else "local Ray instance"
        raise QdError(f"{where}: cannot start Ray ({_one_line(err)})") from None
    return True


def _run_ray(tasks, workers: int | None, on_progress, address: str | None) -> None:
    ray = _import_ray()
    started = _start_ray(ray, address)
    try:
        sink_cls, work = _ray_remotes()
        sink = sink_cls.remote()
        todo = [_absolute(t) for t in tasks]
        limit = workers or len(todo)
        refs: dict = {}
        failures: list[str] = []

        def drain() -> None:
            for key, files in ray.get(sink.drain_files.remote()).items():
                write_files(Path(key), files)
            for p in ray.get(sink.drain.remote()):
                on_progress(p)

        for t in todo:  # what the driver holds already (--resume) is where a task starts
            ray.get(sink.keep.remote(seed_key(t), folder_files(Path(seed_key(t)))))

        try:
            while todo or refs:
                while todo and len(refs) < limit:
                    t = todo.pop(0)
                    refs[work.remote(t, sink, input_files(t))] = t
                done, _ = ray.wait(list(refs), num_returns=1, timeout=0.2)
                drain()
                for ref in done:
                    t = refs.pop(ref)
                    try:
                        ray.get(ref)
                    except ray.exceptions.RayTaskError as err:
                        failures.append(f"seed {t.seed}: {_one_line(err.cause or err)}")
                    except ray.exceptions.RayError as err:
                        failures.append(
                            f"seed {t.seed}: gave up after {MAX_WORKER_RETRIES} retries "
                            f"({type(err).__name__}); its checkpoint is kept (continue with "
                            "--resume)"
                        )
            drain()
        except BaseException:
            for ref in refs:
                ray.cancel(ref, force=True)
            raise
        finally:
            ray.kill(sink)
        if failures:
            raise QdError("; ".join(failures))
    finally:
        if started:
            ray.shutdown()
