"""What every qd worker process sets up before it starts engines: no inherited
descriptors, orphaned engines reaped, and death with its parent."""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal

from qdcli.world.engine_guard import reap_orphan_engines

_PR_SET_PDEATHSIG = 1  # prctl option (linux/prctl.h)


def prepare_worker_process() -> None:
    """Before this worker starts engines: no file descriptor of the worker is
    inherited by them. A pool worker's liveness pipe and a Ray worker's sockets would
    otherwise stay open in an engine, and the pool (or raylet) would not notice the
    worker's death until the engine's. Engines left by dead workers are reaped."""
    for name in os.listdir("/proc/self/fd"):
        fd = int(name)
        if fd > 2:
            with contextlib.suppress(OSError):
                os.set_inheritable(fd, False)
    reap_orphan_engines()


def die_with_parent(parent: int) -> None:
    """SIGKILL this worker as soon as its parent (the qd process) dies: an orphaned
    worker would train on with nobody to report to, then hang. Linux only."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:  # it died before the line above
        os._exit(1)
