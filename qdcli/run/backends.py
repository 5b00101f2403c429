"""Running many seeds at once: local worker processes or Ray tasks, one core each.

Seeds are independent and fully seeded, so how many run at once, where, and how
often a worker dies never changes their results: a seed task always starts by
resuming from its own checkpoint (`runner.run_seed`), and a checkpoint is written
with the logs at an episode boundary, so a rerun replays nothing twice.

Backends (`run_tasks(..., backend=...)`):

local (default)
    A spawn-process pool of `workers` processes, each pinned to its own core (a core
    queue hands each worker one). A worker that dies (killed, out of memory, an
    engine segfault) breaks the whole pool: the seeds not yet finished are
    resubmitted on a fresh pool, each resuming from its last checkpoint, at most
    `MAX_POOL_RESTARTS` times. With one worker the seeds run in this process.

ray
    One seed = one Ray task with `num_cpus=1` and `max_retries=MAX_WORKER_RETRIES`:
    Ray reruns a task whose worker process died, and the rerun resumes from the
    checkpoint. With `address` it joins an existing cluster (`ray.init(address=...)`),
    without it it starts a local Ray instance with one CPU per available core.
    Pinning: Ray schedules at most one 1-CPU task per CPU of a node but does not say
    which core, so a task takes a node-local *core slot*: an exclusive `flock` on
    `<tmp>/qd-core-slots-<uid>/core<k>.lock` for the first free core k of the
    worker's affinity, held while the seed runs and pins the worker (and the engine
    it starts) to k. The kernel drops the lock when the process dies, so a killed
    task never leaks its core. With no free slot (a node advertising more CPUs than
    it has cores, or other qd runs on it) the task runs unpinned and says so in the
    seed's events.log.
    Progress: tasks send `Progress` records to a small actor (`num_cpus=0`, fire and
    forget); the driver drains it a few times a second into the same display as the
    local backend.

Where results land: the same `results/<run>/seed=<k>/` layout with either backend,
because the seed task itself writes its seed folder (logs, checkpoint, weights)
under the run directory, whose path is made absolute before the task is sent. With
Ray this needs the results folder on a filesystem every node sees at the same path
(NFS or similar; always true for a local Ray instance). A task checks that it sees
the run's run.toml and otherwise fails with one line saying so. A cluster without
a shared filesystem would need each task to write to a node-local staging folder
and return the seed folder's files (plus receive the checkpoint and, for finetune,
the --from weights, with the task) so the driver writes them; that is not built:
a retry on another node could then only resume from what the driver holds.
Every node also needs qdcli installed (same version) with its maps.

Fault injection for tests: `QD_FAULT_KILL="<seed>:<step>:<flag file>"` in the
driver's environment makes the worker running that seed SIGKILL itself at its first
progress report at or past `step`, once (it creates the flag file first).
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import multiprocessing as mp
import os
import queue
import signal
import socket
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import replace
from pathlib import Path

from qdcli.errors import QdError
from qdcli.run.checkpoint import load_checkpoint
from qdcli.run.logs import seed_dir
from qdcli.run.progress import Progress
from qdcli.run.seed_loop import run_seed
from qdcli.run.tasks import EvalTask, SeedTask, with_core

BACKENDS = ("local", "ray")
MAX_POOL_RESTARTS = 3  # local: fresh pools after a worker died, per run_tasks call
MAX_WORKER_RETRIES = 3  # ray: reruns of a task whose worker died
FAULT_ENV = "QD_FAULT_KILL"
ENGINE_OWNER_ENV = "QD_ENGINE_OWNER"
RAY_MISSING = "--backend ray needs the ray extra: pip install 'qdcli[ray]'"

Task = SeedTask | EvalTask
Fault = tuple[int, int, str] | None

_worker_core: int | None = None
_worker_progress = None


def available_cores() -> list[int]:
    return sorted(os.sched_getaffinity(0))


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
    fault = _fault_from_env()
    if backend == "ray":
        _run_ray(tasks, workers, on_progress, address, fault)
    else:
        _run_local(tasks, workers or len(available_cores()), on_progress, fault)


# ------------------------------------------------------------------ one seed, anywhere


def _run_one(task: Task, core: int | None, progress, fault: Fault) -> None:
    """What every worker process (pool or Ray) does for one task."""
    _prepare_worker_process()
    _note_resume(task, core)
    run_seed(with_core(task, core), _faulty(progress, task, fault))


def _prepare_worker_process() -> None:
    """Before this worker starts engines: (1) no file descriptor of the worker is
    inherited by them. A pool worker's liveness pipe and a Ray worker's sockets would
    otherwise stay open in an engine that outlives a killed worker, and the pool (or
    raylet) would never notice the death. (2) Engines carry their owner's pid in
    their environment, so that `reap_orphan_engines` can find them once it is dead
    (ViZDoom engines do not exit when their controller does)."""
    for name in os.listdir("/proc/self/fd"):
        fd = int(name)
        if fd > 2:
            with contextlib.suppress(OSError):
                os.set_inheritable(fd, False)
    os.environ[ENGINE_OWNER_ENV] = str(os.getpid())
    reap_orphan_engines()


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[-1].split()[0] != "Z"  # a zombie is dead


def reap_orphan_engines() -> int:
    """SIGKILL this user's processes on this node whose `QD_ENGINE_OWNER` process is
    dead: the engines of a killed worker. Returns how many were killed."""
    killed, uid = 0, os.getuid()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if d.stat().st_uid != uid:
                continue
            environ = (d / "environ").read_bytes()
        except OSError:
            continue
        for item in environ.split(b"\0"):
            if item.startswith(ENGINE_OWNER_ENV.encode() + b"="):
                owner = item.split(b"=", 1)[1]
                if owner.isdigit() and int(owner) != int(d.name) and not _alive(int(owner)):
                    with contextlib.suppress(OSError):
                        os.kill(int(d.name), signal.SIGKILL)
                        killed += 1
                break
    return killed


def _note_resume(task: Task, core: int | None) -> None:
    """A line in the seed's events.log when a task starts from a checkpoint (a retry
    after a dead worker, or --resume): where it resumes and on which core."""
    if not isinstance(task, SeedTask):
        return
    folder = seed_dir(task.run_dir, task.seed)
    ckpt = load_checkpoint(folder / "checkpoint.pkl")
    if ckpt is None or ckpt.get("done"):
        return
    _event(
        folder,
        f"resuming from checkpoint at step {ckpt['total_step']} "
        f"(phase {ckpt['phase_index']}, episode {ckpt['episode']}) "
        f"on {socket.gethostname()} pid {os.getpid()} core {core}",
    )


def _event(folder: Path, text: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "events.log", "a") as f:
        f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {text}\n")


def _fault_from_env() -> Fault:
    spec = os.environ.get(FAULT_ENV)
    if not spec:
        return None
    try:
        seed, step, flag = spec.split(":", 2)
        return int(seed), int(step), flag
    except ValueError:
        raise QdError(f"{FAULT_ENV}: expected <seed>:<step>:<flag file>, got {spec!r}") from None


def _faulty(progress, task: Task, fault: Fault):
    if fault is None or fault[0] != task.seed:
        return progress
    _, step, flag = fault

    def report(p: Progress) -> None:
        progress(p)
        if p.step >= step and not p.done and not os.path.exists(flag):
            Path(flag).touch()
            os.kill(os.getpid(), signal.SIGKILL)

    return report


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
    text = str(err).strip().splitlines()
    if isinstance(err, QdError):
        return text[0] if text else type(err).__name__
    return f"{type(err).__name__}: {text[0]}" if text else type(err).__name__


# ---------------------------------------------------------------------------- local


def _run_local(tasks, workers: int, on_progress, fault: Fault) -> None:
    cores = available_cores()
    workers = max(1, min(workers, len(tasks)))
    if workers == 1:
        _run_inline(tasks, cores[0], on_progress)
        return
    remaining, failures, restarts = list(tasks), [], 0
    while remaining:
        died, failed = _run_pool(remaining, workers, cores, on_progress, fault)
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
                _event(
                    seed_dir(t.run_dir, t.seed),
                    f"a worker process died (pool restart {restarts}); resubmitting",
                )
        reap_orphan_engines()  # the engines of the dead and of the terminated workers
        remaining = died
        workers = min(workers, len(remaining))
    if failures:
        raise QdError("; ".join(failures))


def _run_pool(tasks, workers: int, cores: list[int], on_progress, fault: Fault):
    """One pool over `tasks`. Returns (tasks whose worker died, failure lines)."""
    ctx = mp.get_context("spawn")  # no engine or threads are inherited by a worker
    progress_q = ctx.Queue()
    core_q = ctx.Queue()
    for i in range(workers):
        core_q.put(cores[i % len(cores)])
    failures: list[str] = []
    died: list[Task] = []
    with ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_init_worker, initargs=(core_q, progress_q)
    ) as pool:
        pending = {pool.submit(_work, t, fault): t for t in tasks}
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


def _run_inline(tasks, core: int, on_progress) -> None:
    """One worker: run in this process, pinned for the duration, then unpinned."""
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {core})
    try:
        for t in tasks:
            _note_resume(t, None)
            run_seed(with_core(t, None), on_progress)
    finally:
        os.sched_setaffinity(0, before)


def _init_worker(core_q, progress_q) -> None:
    global _worker_core, _worker_progress
    _worker_core = core_q.get()
    _worker_progress = progress_q
    os.sched_setaffinity(0, {_worker_core})


def _work(task: Task, fault: Fault = None) -> None:
    try:
        _run_one(task, _worker_core, _worker_progress.put, fault)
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


def core_slot_dir() -> Path:
    return Path(tempfile.gettempdir()) / f"qd-core-slots-{os.getuid()}"


@contextlib.contextmanager
def core_slot(cores: Sequence[int] | None = None) -> Iterator[int | None]:
    """Hold the first free node-local core slot of `cores` (default: this process's
    affinity) and pin this process to that core; yields the core, or None when every
    slot is taken (then nothing is pinned). The previous affinity is restored after."""
    cores = list(cores) if cores is not None else available_cores()
    folder = core_slot_dir()
    folder.mkdir(parents=True, exist_ok=True)
    before = os.sched_getaffinity(0)
    for core in cores:
        fd = os.open(folder / f"core{core}.lock", os.O_CREAT | os.O_RDWR, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        try:
            os.sched_setaffinity(0, {core})
            yield core
        finally:
            os.sched_setaffinity(0, before)
            os.close(fd)  # releases the lock
        return
    yield None


def _ray_work(task: Task, sink, fault: Fault) -> None:
    """The body of one Ray task (runs on a worker node)."""
    if not (task.run_dir / "run.toml").is_file():
        raise QdError(
            f"{socket.gethostname()}: cannot see {task.run_dir}/run.toml; --backend ray "
            "needs the results folder on a filesystem shared by every node, at the same path"
        )
    with core_slot() as core:
        if core is None and isinstance(task, SeedTask):
            _event(seed_dir(task.run_dir, task.seed), "no free core slot: running unpinned")
        try:
            _run_one(task, core, sink.put.remote, fault)
        except QdError:
            raise
        except Exception as err:
            raise QdError(_one_line(err)) from None


@functools.cache
def _ray_remotes():
    ray = _import_ray()

    @ray.remote(num_cpus=0)
    class ProgressSink:
        def __init__(self) -> None:
            self.items: list[Progress] = []

        def put(self, p: Progress) -> None:
            self.items.append(p)

        def drain(self) -> list[Progress]:
            out, self.items = self.items, []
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


def _run_ray(tasks, workers: int | None, on_progress, address: str | None, fault: Fault) -> None:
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
            for p in ray.get(sink.drain.remote()):
                on_progress(p)

        try:
            while todo or refs:
                while todo and len(refs) < limit:
                    t = todo.pop(0)
                    refs[work.remote(t, sink, fault)] = t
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
