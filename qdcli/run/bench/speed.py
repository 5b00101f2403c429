"""This machine's training speed, for the time estimate printed before a run starts.

Measured once per install (MEASURE_STEPS of the real training loop on one pinned core,
a few seconds) and cached per machine, engine settings and compiled kernels in
`$XDG_CACHE_HOME/qd/speed.json` (default `~/.cache/qd/`), so a plan costs nothing after
the first time. The measurement is taken warm: a short untimed run first compiles (or
loads) every kernel of the training step, whose compile would otherwise land in the
timed steps (a first, cold measurement read 468 steps/s where the next read 1,279). The
kernels' digest is part of the key, so a new install measures (and compiles, once, in
this process: the seeds' workers then load the compiled step from numba's disk cache).
Never part of a run: a cache someone edited only changes an estimate.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

from qdcli.atomic import write_bytes
from qdcli.config import Config
from qdcli.errors import QdError

MEASURE_MAP = "deathmatch_practice"
MEASURE_STEPS = 2000  # long enough that the first episode's warm-up is a small part
WARM_UP_STEPS = 200  # untimed: every kernel of the step is compiled (or loaded) by then


@dataclass(frozen=True)
class Speed:
    steps_per_s: float  # training steps/s of one worker on one core
    basis: str  # what the number rests on, for the plan's last line


def cache_path() -> Path:
    root = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(root) / "qd" / "speed.json"


def _key(cfg: Config) -> str:
    """What the speed depends on: the machine, the engine build, the screen and frameskip."""
    try:
        vizdoom = metadata.version("vizdoom")
    except metadata.PackageNotFoundError:
        vizdoom = "?"
    g = cfg.game
    return (
        f"{platform.node()}/{platform.machine()}/{os.cpu_count()} cpus/vizdoom {vizdoom}/"
        f"{g.resolution}/frameskip {g.frameskip}/kernels {kernels_digest()[:12]}"
    )


def kernels_digest() -> str:
    """The compiled kernels' source digest (qdcli/compiled.py): a new install or an edit
    of a kernel is a new key, measured (and compiled) anew."""
    from qdcli.compiled import sources_digest

    return sources_digest()


def _read_cache(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def measure(cfg: Config) -> float:
    """Steps/s of `qd train`'s loop on MEASURE_MAP for MEASURE_STEPS steps, on the first
    core this process may use; the process's core set is restored afterwards (the
    engine pins the process that starts it)."""
    from qdcli.run.bench.bench import bench_training
    from qdcli.run.workers.backends import available_cores

    cores = os.sched_getaffinity(0)
    try:
        core = available_cores()[0]
        bench_training(cfg, MEASURE_MAP, WARM_UP_STEPS, core)  # compiles: not timed
        return bench_training(cfg, MEASURE_MAP, MEASURE_STEPS, core)
    finally:
        os.sched_setaffinity(0, cores)


MEASURING = (
    "measuring this machine's training speed for the estimate (once per install; the "
    "first time also compiles the training step, ~15 s)"
)


def _busy() -> tuple[bool, str]:
    """Whether this machine is busy now (1-minute load above half its cores), and how."""
    load, cores = os.getloadavg()[0], len(os.sched_getaffinity(0))
    return load > cores / 2, f"load {load:.1f}, {cores} cores"


def cached_speed(cfg: Config) -> Speed | None:
    """The cached measurement for this machine, cfg's engine settings and this install's
    kernels; None if there is none, or if it was taken on a busy machine and this one is
    idle now (then it is measured again: a busy number would stay in every estimate)."""
    path = cache_path()
    entry = _read_cache(path).get(_key(cfg))
    if isinstance(entry, dict):
        rate, when = entry.get("steps_per_s"), entry.get("measured", "?")
        if isinstance(rate, int | float) and not isinstance(rate, bool) and rate > 0:
            if entry.get("busy") is True:
                if not _busy()[0]:
                    return None
                return Speed(float(rate), f"measured on a busy machine {when}, cached in {path}")
            return Speed(float(rate), f"measured on this machine {when}, cached in {path}")
    return None


def training_speed(
    cfg: Config, *, remeasure: bool = False, say: Callable[[str], None] = lambda line: None
) -> Speed:
    """The cached measurement (cached_speed), else a new one, then cached; `say` hears
    MEASURING first. If the engine cannot be measured, the config's `[experiment]
    steps_per_s` (or 1000), said to be assumed."""
    speed = None if remeasure else cached_speed(cfg)
    if speed is not None:
        return speed
    path, key = cache_path(), _key(cfg)
    cache = _read_cache(path)
    say(MEASURING)
    busy, how = _busy()
    try:
        rate = measure(cfg)
    except QdError as err:
        fallback = cfg.experiment.steps_per_s if cfg.experiment else 1000.0
        return Speed(fallback, f"assumed, could not measure ({err})")
    when = time.strftime("%Y-%m-%d %H:%M")
    cache[key] = {"steps_per_s": round(rate, 1), "measured": when, "busy": busy}
    try:
        write_bytes(path, (json.dumps(cache, indent=1, sort_keys=True) + "\n").encode())
        where = f"cached in {path}"
    except OSError:
        where = "not cached"
    on = f"on a busy machine ({how}; again when it is idle)" if busy else "now"
    return Speed(rate, f"measured {on} ({MEASURE_STEPS} steps on {MEASURE_MAP}), {where}")
