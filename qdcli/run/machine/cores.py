"""Core slots: one engine-running process per CPU core, across every qd on the machine.

A process that runs seeds takes a *core slot*: an exclusive `flock` on
`<tmp>/qd-core-slots-<uid>/core<k>.lock` for the first free core k of its affinity,
held while it runs, and pins itself (and the engines it starts) to k. Two runs side
by side therefore never pin to the same core, and the kernel drops the lock when the
process dies, so a killed worker never leaks its core. With no free slot (more
workers than cores, or other qd runs holding them) a process runs unpinned.
The folder is node-local (the temp dir), so Ray workers on one node share it too.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path


def available_cores() -> list[int]:
    return sorted(os.sched_getaffinity(0))


_unpinned: list[int] | None = None  # this process's cores before `pin` narrowed them


def pin(core: int) -> None:
    """Pin this process (and the processes and engines it starts) to `core`, noting
    the cores it had first (`machine_cores`)."""
    global _unpinned
    if _unpinned is None:
        _unpinned = available_cores()
    os.sched_setaffinity(0, {core})


def pin_for_life(cores: Sequence[int] | None = None) -> int | None:
    """A worker process's start: claim a free slot of `cores` (default: its affinity)
    and pin to it until the process exits (the lock fd is left open on purpose); the
    core, or None when every slot is taken (then it runs unpinned)."""
    claim = claim_core(cores)
    if claim is None:
        return None
    pin(claim[0])
    return claim[0]


def machine_cores() -> list[int]:
    """The cores this process could use before it pinned itself: where the processes
    it starts look for a free slot of their own (a pinned seed's spare evaluators would
    otherwise inherit its one core and share it)."""
    return list(_unpinned) if _unpinned is not None else available_cores()


SLOTS_ENV = "QD_CORE_SLOTS"  # another folder of slots: qd runs that share no cores


def core_slot_dir() -> Path:
    """`$QD_CORE_SLOTS`, else `<tmp>/qd-core-slots-<uid>` (the machine's): the test suite
    gives each test a folder of its own, so that no test depends on what else runs."""
    chosen = os.environ.get(SLOTS_ENV)
    return Path(chosen) if chosen else Path(tempfile.gettempdir()) / f"qd-core-slots-{os.getuid()}"


def claim_core(cores: Sequence[int] | None = None) -> tuple[int, int] | None:
    """(core, lock fd) of the first free slot of `cores` (default: this process's
    affinity), the lock held until the fd is closed; None when every slot is taken."""
    folder = core_slot_dir()
    folder.mkdir(parents=True, exist_ok=True)
    for core in list(cores) if cores is not None else available_cores():
        fd = os.open(folder / f"core{core}.lock", os.O_CREAT | os.O_RDWR, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        return core, fd
    return None


@contextlib.contextmanager
def core_slot(cores: Sequence[int] | None = None) -> Iterator[int | None]:
    """Hold a free core slot and pin this process to its core while in the block;
    yields the core, or None when every slot is taken (then nothing is pinned). The
    previous affinity is restored after."""
    claim = claim_core(cores)
    if claim is None:
        yield None
        return
    core, fd = claim
    before = os.sched_getaffinity(0)
    try:
        pin(core)
        yield core
    finally:
        os.sched_setaffinity(0, before)
        os.close(fd)  # releases the slot
