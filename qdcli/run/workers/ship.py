"""Ray without a shared filesystem: a task writes to a node-local staging folder and
ships its seed folder's files back to the driver, which writes them into the run.

The driver keeps the latest shipped files of every seed in the progress actor
(`backends._ray_remotes`), seeded with what its own seed folder already holds (a
`--resume`). A task starts by writing those files into a fresh staging folder, so a
task Ray retries on any node resumes from the last checkpoint that reached the
driver. A task ships after every progress report at which the checkpoint changed
(reports run in the seed loop's thread, so no file is half written then; the logs
are written before their checkpoint, so each shipped set is consistent) and once at
the end. Input files (finetune's init weights, `qd evaluate`'s weights) travel with
the task as bytes. Not shipped: `qd evaluate --record` demos (written where
--record says; that needs a folder the worker can write and the user can read).

The staging root is `$QD_STAGING_DIR`, else `<tmp>/qd-staging-<uid>`; a task's
staging folder is removed when it ends.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

from qdcli.atomic import write_bytes
from qdcli.run.folder.checkpoint import FILE_NAME
from qdcli.run.folder.event_log import append_event
from qdcli.run.folder.logs import seed_dir
from qdcli.run.loop.tasks import EvalTask, SeedTask

STAGING_ENV = "QD_STAGING_DIR"
CHECKPOINT = FILE_NAME

Files = dict[str, bytes]


def staging_root() -> Path:
    return Path(
        os.environ.get(STAGING_ENV) or Path(tempfile.gettempdir()) / f"qd-staging-{os.getuid()}"
    )


def seed_key(task: SeedTask | EvalTask) -> str:
    """Where a task's seed folder lives on the driver (tasks of several runs may share
    a seed number)."""
    return str(seed_dir(task.run_dir, task.seed))


def folder_files(folder: Path) -> Files:
    """The plain files of a seed folder (no temporary files of an atomic write)."""
    if not folder.is_dir():
        return {}
    return {
        p.name: p.read_bytes()
        for p in sorted(folder.iterdir())
        if p.is_file() and not p.name.startswith(".")
    }


def write_files(folder: Path, files: Files) -> None:
    """Each file atomically, the checkpoint last: a crash in between leaves logs newer
    than their checkpoint, which resuming already handles."""
    for name in sorted(files, key=lambda n: n == CHECKPOINT):
        write_bytes(folder / name, files[name])


def input_files(task: SeedTask | EvalTask) -> Files:
    """The driver's files a task reads, keyed by their (absolute) path."""
    if isinstance(task, EvalTask):
        paths = [task.weights]
    else:
        paths = [p.init_weights for p in task.phases if p.init_weights is not None]
    return {str(p): Path(p).read_bytes() for p in paths}


def _with_inputs(task, folder: Path, inputs: Files):
    local = {}
    for i, (path, data) in enumerate(sorted(inputs.items())):
        local[path] = folder / f"input{i}-{Path(path).name}"
        write_bytes(local[path], data)
    if isinstance(task, EvalTask):
        return replace(task, weights=local[str(task.weights)])
    phases = tuple(
        replace(p, init_weights=local[str(p.init_weights)]) if p.init_weights else p
        for p in task.phases
    )
    return replace(task, phases=phases)


class _ShipOnCheckpoint:
    """A progress function that ships the seed folder whenever its checkpoint changed."""

    def __init__(self, folder: Path, ship: Callable[[Files], None], progress) -> None:
        self.folder, self.ship, self.progress = folder, ship, progress
        self.seen: tuple[int, int] | None = self._stamp()

    def _stamp(self) -> tuple[int, int] | None:
        try:
            st = (self.folder / CHECKPOINT).stat()
        except FileNotFoundError:
            return None
        return st.st_mtime_ns, st.st_size

    def __call__(self, p) -> None:
        stamp = self._stamp()
        if stamp != self.seen:
            self.seen = stamp
            self.ship(folder_files(self.folder))
        self.progress(p)

    def final(self) -> None:
        self.ship(folder_files(self.folder))


@contextlib.contextmanager
def staged(
    task: SeedTask | EvalTask,
    start_files: Files,
    inputs: Files,
    ship: Callable[[Files], None],
    progress,
) -> Iterator[tuple[SeedTask | EvalTask, _ShipOnCheckpoint]]:
    """(the task rewritten to a fresh staging folder holding the driver's files, the
    shipping progress function; call its `final()` when the task succeeded)."""
    root = staging_root()
    root.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix=f"{task.run}-seed{task.seed}-", dir=root))
    try:
        local = _with_inputs(replace(task, run_dir=folder / "run"), folder, inputs)
        seed_folder = seed_dir(local.run_dir, task.seed)
        seed_folder.mkdir(parents=True)
        write_files(seed_folder, start_files)
        append_event(seed_folder, f"staging on {socket.gethostname()} in {folder}")
        yield local, _ShipOnCheckpoint(seed_folder, ship, progress)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
