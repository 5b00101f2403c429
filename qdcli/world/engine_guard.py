"""Engines never outlive the process that started them.

A ViZDoom engine is a child process that vizdoom's C++ code starts; it ignores
SIGTERM and keeps running, reparented to init, when its owner dies
(docs/engine.md "Failure modes"). So every engine carries its owner's pid in its
environment (`QD_ENGINE_OWNER`), set in `os.environ` only while `engine_start()` lets
vizdoom start it (`DoomGame.init()`), then removed: any other child of the owner (the
user's own, in a Gymnasium env's process) never carries the mark, so is never killed.

- `guard_engines()`, called before every engine start (`engine_start`), gives the
  calling process one watchdog: a small process blocked reading a pipe whose write end
  only the owner holds. When the owner dies, however it dies (SIGKILL included), the
  kernel closes that end, the read returns, and the watchdog SIGKILLs the owner's
  engines and exits.
  It ignores SIGINT/SIGTERM/SIGHUP, so it lives exactly as long as its owner.
- `reap_orphan_engines()` does the same for every dead owner of this user on this
  machine: a backstop for a watchdog that was itself killed.

This module imports no engine code: the watchdog (`python -m qdcli.world.engine_guard`)
starts in a few tens of milliseconds.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

OWNER_ENV = "QD_ENGINE_OWNER"

_guarded_pid: int | None = None  # the process whose watchdog runs (fork changes the pid)
_guard_fd: int | None = None  # its end of the watchdog's pipe, open for its whole life


def guard_engines() -> None:
    """Make sure the engines this process starts die with it (idempotent)."""
    global _guarded_pid, _guard_fd
    pid = os.getpid()
    if _guarded_pid == pid:
        return
    read_end, write_end = os.pipe()  # both non-inheritable: engines never hold them
    env = {k: v for k, v in os.environ.items() if k != OWNER_ENV}
    subprocess.Popen(
        [sys.executable, "-m", "qdcli.world.engine_guard", str(pid), str(read_end)],
        pass_fds=(read_end,),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,  # holds no caller's pipe open after the owner's exit
        env=env,  # the watchdog is no engine of this owner
    )
    os.close(read_end)
    if _guard_fd is not None and _guarded_pid != pid:
        # A forked child inherited the parent's end: let the parent's watchdog see
        # only the parent's death.
        with contextlib.suppress(OSError):
            os.close(_guard_fd)
    _guarded_pid, _guard_fd = pid, write_end


@contextlib.contextmanager
def engine_start() -> Iterator[None]:
    """Around the call that starts an engine process (`game.init()`): the owner's mark in
    the environment the engine inherits, and only there. Guards first (idempotent)."""
    guard_engines()
    before = os.environ.get(OWNER_ENV)
    os.environ[OWNER_ENV] = str(os.getpid())
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(OWNER_ENV, None)
        else:  # a caller's own value (a test's), as it was
            os.environ[OWNER_ENV] = before


def _owner_of(pid: str) -> int | None:
    try:
        environ = Path(f"/proc/{pid}/environ").read_bytes()
    except OSError:
        return None
    key = OWNER_ENV.encode() + b"="
    for item in environ.split(b"\0"):
        if item.startswith(key):
            owner = item[len(key) :]
            return int(owner) if owner.isdigit() else None
    return None


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[-1].split()[0] != "Z"  # a zombie is dead


def _owned(owner_test) -> list[int]:
    """Pids of this user's processes (not this one) whose owner passes `owner_test`."""
    found, uid, me = [], os.getuid(), os.getpid()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == me:
            continue
        try:
            if d.stat().st_uid != uid:
                continue
        except OSError:
            continue
        owner = _owner_of(d.name)
        if owner is not None and owner != int(d.name) and owner_test(owner):
            found.append(int(d.name))
    return found


def engines_of(owner: int) -> list[int]:
    """Pids of the live processes (engines) that `owner` started."""
    return [pid for pid in _owned(lambda o: o == owner) if _alive(pid)]


def _kill_all(pids: list[int]) -> int:
    killed = 0
    for pid in pids:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
            killed += 1
    return killed


def reap_orphan_engines() -> int:
    """SIGKILL this user's engines whose owner is dead; returns how many."""
    return _kill_all([p for p in _owned(lambda owner: not _alive(owner)) if _alive(p)])


def _watch(owner: int, fd: int) -> None:
    """The watchdog: wait for `owner` to die, then kill its engines."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    with contextlib.suppress(OSError):
        while os.read(fd, 4096):
            pass  # the owner never writes; EOF = the owner's end closed = it died
    # An engine start under way when the owner died may show up a moment later.
    for _ in range(3):
        _kill_all(_owned(lambda o: o == owner))
        time.sleep(0.2)


if __name__ == "__main__":
    _watch(int(sys.argv[1]), int(sys.argv[2]))
