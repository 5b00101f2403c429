"""This machine's training speed, for the time estimate printed before a run starts.

Measured once (1000 steps of the real training loop on one pinned core, a few seconds)
and cached per machine and engine settings in `$XDG_CACHE_HOME/qd/speed.json` (default
`~/.cache/qd/`), so a plan costs nothing after the first time. Never part of a run: a
cache someone edited only changes an estimate.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

from qdcli.atomic import write_bytes
from qdcli.config import Config
from qdcli.errors import QdError

MEASURE_MAP = "deathmatch_practice"
MEASURE_STEPS = 2000  # long enough that the first episode's warm-up is a small part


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
        f"{g.resolution}/frameskip {g.frameskip}"
    )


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
        return bench_training(cfg, MEASURE_MAP, MEASURE_STEPS, available_cores()[0])
    finally:
        os.sched_setaffinity(0, cores)


def training_speed(cfg: Config, *, remeasure: bool = False) -> Speed:
    """The cached measurement for this machine and cfg's engine settings, else a new one
    (then cached). If the engine cannot be measured, the config's `[experiment]
    steps_per_s` (or 1000), said to be assumed."""
    path, key = cache_path(), _key(cfg)
    cache = _read_cache(path)
    entry = cache.get(key)
    if not remeasure and isinstance(entry, dict):
        rate, when = entry.get("steps_per_s"), entry.get("measured", "?")
        if isinstance(rate, int | float) and not isinstance(rate, bool) and rate > 0:
            return Speed(float(rate), f"measured on this machine {when}, cached in {path}")
    try:
        rate = measure(cfg)
    except QdError as err:
        fallback = cfg.experiment.steps_per_s if cfg.experiment else 1000.0
        return Speed(fallback, f"assumed, could not measure ({err})")
    when = time.strftime("%Y-%m-%d %H:%M")
    cache[key] = {"steps_per_s": round(rate, 1), "measured": when}
    try:
        write_bytes(path, (json.dumps(cache, indent=1, sort_keys=True) + "\n").encode())
        where = f"cached in {path}"
    except OSError:
        where = "not cached"
    return Speed(rate, f"measured now ({MEASURE_STEPS} steps on {MEASURE_MAP}), {where}")
