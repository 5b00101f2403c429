"""One writer per run folder: an exclusive lock held by the qd process that runs it.

`hold_run_lock(run_dir, argv)` takes an exclusive `flock` on `<run>/run.lock` and
records the holder in it (pid, host, start time, command); a second qd process on
the same run (a second --resume, a new run racing for the name) is refused with one
line naming the holder. The lock is held until the process exits (the kernel drops
it even on SIGKILL, so a dead run never stays locked) or `release_run_lock`. Within
one process the lock is re-entrant: a process is one writer, however many times its
commands open the run.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import shlex
import socket
import time
from pathlib import Path

from qdcli.atomic import open_no_follow
from qdcli.errors import QdError

LOCK_NAME = "run.lock"

_held: dict[Path, int] = {}  # run folder -> fd of its lock file, in this process


def hold_run_lock(run_dir: Path, argv: list[str]) -> None:
    """Lock `run_dir` (which must exist) for this process, or raise QdError."""
    key = Path(run_dir).resolve()
    if key in _held:
        return
    path = Path(run_dir) / LOCK_NAME
    try:
        # Never through a link: a planted `run.lock -> target` would be truncated below.
        fd = open_no_follow(path, os.O_RDWR | os.O_CREAT)
    except OSError as err:
        where = path if err.errno == errno.ELOOP else run_dir
        raise QdError(f"{where}: cannot write to the run folder ({err.strerror})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _read_holder(fd)
        os.close(fd)
        raise QdError(
            f"{run_dir}: in use by another qd process ({holder}); wait for it or stop it"
        ) from None
    try:
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        info = f"pid {os.getpid()} on {socket.gethostname()} since {stamp}: {shlex.join(argv)}"
        os.ftruncate(fd, 0)
        os.pwrite(fd, (info + "\n").encode(), 0)
    except OSError as err:
        os.close(fd)
        raise QdError(f"{run_dir}: cannot write to the run folder ({err.strerror})") from None
    _held[key] = fd


def release_run_lock(run_dir: Path) -> None:
    fd = _held.pop(Path(run_dir).resolve(), None)
    if fd is not None:
        with contextlib.suppress(OSError):
            os.close(fd)


def _read_holder(fd: int) -> str:
    try:
        text = os.pread(fd, 4096, 0).decode(errors="replace").strip()
    except OSError:
        text = ""
    return text.splitlines()[0] if text else "holder unknown"


def claim_new_run_dir(run_dir: Path, argv: list[str]) -> None:
    """Create `run_dir` for a new run and lock it. Creating the folder is what claims
    the name, so of two runs racing for it exactly one wins; the other is refused."""
    try:
        Path(run_dir).mkdir(parents=True)
    except FileExistsError:
        raise QdError(
            f"{run_dir}: run already exists (use --resume to continue it, or --name for a new run)"
        ) from None
    except OSError as err:
        raise QdError(f"{run_dir}: cannot create the run folder ({err.strerror})") from None
    hold_run_lock(run_dir, argv)
