"""The `[experiment]` section: a grid of runs, each a method with its own settings,
checked against the config it varies."""

from __future__ import annotations

import re
from typing import Any

from qdcli.config.checking import MAX_SEEDS, _Table
from qdcli.config.schema import (
    METHOD_NAMES,
    ExperimentConfig,
    ExperimentRun,
)
from qdcli.errors import QdError

EXPERIMENT_METHODS = (*METHOD_NAMES, "evaluate")
FINETUNE_METHODS = ("finetune", "finetune_rotate", "finetune_modules")
# Not settable per run: the grid itself, provenance, and what a run's own keys say.
_UNSETTABLE = {"experiment": "the grid is not a run's setting", "meta": "provenance, not config",
               "seeds": "use the run's own `seeds` key"}  # fmt: skip
_RUN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def is_run_name(text: str) -> bool:
    """Whether `text` is one folder name for a run: no `/`, not `.` or `..`, no leading
    dot or dash (a run folder is always inside its results folder), at most 200
    characters (file systems allow 255 bytes; a run's temporary files add to it)."""
    return len(text) <= 200 and bool(_RUN_NAME.fullmatch(text))


def _run_name(t: _Table, name: str, what: str) -> str:
    value = t.string(name)
    if not is_run_name(value):
        t.fail(name, f"must be a {what} (letters, digits, _ . -), got {value!r}")
    return value


def _settings_origin(t: _Table, run_name: str) -> str:
    """What a run's `set` errors start with: the file, the run and `set`."""
    return f"{t.origin}: {t.path} ({run_name}) set"


def _settings(t: _Table, run_name: str) -> dict[str, Any]:
    """A run's `set` table as dotted keys. A nested table stands for its dotted keys
    (`{ agent = { gamma = 0.95 } }` = `{ "agent.gamma" = 0.95 }`), as a `base` merge reads it."""
    out: dict[str, Any] = {}

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, dict) and value:
            for k, v in value.items():
                walk(f"{prefix}.{k}" if prefix else k, v)
        else:
            out[prefix] = value

    walk("", t.table("set").data)
    for key in out:
        top = key.split(".")[0]
        if top in _UNSETTABLE:
            where = _settings_origin(t, run_name)
            raise QdError(f"{where}: {key}: cannot be set per run ({_UNSETTABLE[top]})")
    return out


def _experiment_run(
    t: _Table, seeds: int, map_names: tuple[str, ...], module_names: tuple[str, ...]
) -> ExperimentRun:
    t.only(
        "name", "method", "seeds", "steps", "modules", "from", "weights", "map", "episodes", "set"
    )
    method = t.string("method", choices=EXPERIMENT_METHODS, what="method")
    allowed = {
        "steps": method != "evaluate",
        "from": method in FINETUNE_METHODS,
        "weights": method == "evaluate",
        "map": method in ("evaluate", "finetune_modules"),
        "episodes": method == "evaluate",
    }
    for key, ok in allowed.items():
        if key in t.data and not ok:
            t.fail(key, f"does not apply to method {method!r}")
    if method in FINETUNE_METHODS and "from" not in t.data:
        t.fail("from", f"missing: a {method} run starts from the grid's pretrain run")
    if method == "finetune_modules" and "modules" not in t.data:
        t.fail("modules", "missing: a finetune_modules run names the modules it finetunes alone")
    if method == "evaluate" and "weights" not in t.data:
        t.fail("weights", "missing: an evaluate run names the grid run whose weights it plays")
    name = _run_name(t, "name", "folder name")
    return ExperimentRun(
        name=name,
        method=method,
        seeds=t.integer("seeds", lo=1, hi=MAX_SEEDS, default=seeds),
        steps=t.integer("steps", lo=0) if "steps" in t.data else None,
        modules=t.strings("modules", choices=module_names, what="module", nonempty=True)
        if "modules" in t.data
        else module_names,
        from_run=t.string("from") if "from" in t.data else None,
        weights=t.string("weights") if "weights" in t.data else None,
        map=t.string("map", choices=map_names, what="map") if "map" in t.data else None,
        episodes=t.integer("episodes", lo=1) if "episodes" in t.data else None,
        settings=_settings(t, name) if "set" in t.data else {},
    )


def _experiment(
    t: _Table, seeds: int, map_names: tuple[str, ...], module_names: tuple[str, ...]
) -> ExperimentConfig:
    t.only("name", "seeds", "steps_per_s", "eval_episode_steps", "runs")
    name = _run_name(t, "name", "folder name")
    seeds = t.integer("seeds", lo=1, hi=MAX_SEEDS, default=seeds)
    steps_per_s = t.number("steps_per_s", above=0, default=1000.0)
    eval_episode_steps = t.integer("eval_episode_steps", lo=1, default=500)
    tables = t.tables("runs")
    if not tables:
        t.fail("runs", "must list at least one run ([[experiment.runs]])")
    runs = [_experiment_run(rt, seeds, map_names, module_names) for rt in tables]
    by_name: dict[str, ExperimentRun] = {}
    for rt, run in zip(tables, runs, strict=True):
        if run.name in by_name:
            rt.fail("name", f"{run.name!r} is listed twice")
        by_name[run.name] = run
    for rt, run in zip(tables, runs, strict=True):
        # What a finetune or evaluate run needs from the run it depends on.
        key, dep = ("from", run.from_run) if run.from_run else ("weights", run.weights)
        if dep is None:
            continue
        src = by_name.get(dep)
        if src is None:
            rt.fail(key, f"no run named {dep!r} in the grid (runs: {', '.join(by_name)})")
        if key == "from" and src.method != "pretrain":
            rt.fail(key, f"{dep!r} is a {src.method} run; finetuning starts from a pretrain run")
        # finetune_modules' `modules` are those it finetunes alone: it needs them all.
        needs = module_names if run.method == "finetune_modules" else run.modules
        lacks = [m for m in needs if m not in src.modules]
        if key == "from" and lacks:
            rt.fail(key, f"{dep!r} does not pretrain {', '.join(lacks)}, which this run needs")
        if key == "weights" and src.method == "evaluate":
            rt.fail(key, f"{dep!r} is an evaluate run: it has no weights")
        if run.seeds > src.seeds:
            rt.fail(
                "seeds",
                f"{run.seeds} seeds, but {dep!r} has only {src.seeds} (seed k uses its seed k)",
            )
    return ExperimentConfig(name, tuple(runs), steps_per_s, eval_episode_steps)
