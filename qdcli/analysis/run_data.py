"""Run directories as analysis reads them: a run's identity (run.toml) and its tidy logs.

Reads with `logs.read_run` (columns pruned). An episode cut short by the end of the step
budget is not an episode's score and is left out of training curves.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from qdcli.config import Config
from qdcli.errors import QdError
from qdcli.run.folder.logs import EPISODES, EVALS, read_run, run_files
from qdcli.run.folder.run_toml import has_run_toml, read_run_toml

ROTATION_METHODS = ("rotate", "finetune_rotate")

FINETUNE_METHODS = ("finetune", "finetune_rotate", "finetune_modules")

_EPISODE_COLUMNS = ["seed", "phase", "map", "step_end", "score", "end_reason"]

_EVAL_COLUMNS = ["seed", "phase", "map", "eval_index", "train_step", "score"]


@dataclass(frozen=True)
class Run:
    path: Path
    name: str
    method: str
    meta: dict  # run.toml's [run] table
    config: Config | None  # run.toml's [config] (the resolved config); None without one


def _setting_text(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    if isinstance(value, list):
        return "[" + ", ".join(_setting_text(v) for v in value) + "]"
    return str(value)


def run_label(run: Run) -> str:
    """How figures and tables name a run: its name; for a run named after its method
    with `set` changes, the method and what it changes, e.g. "finetune
    (evaluation.epsilon=0.05)" (a key of the run's own method drops the
    `methods.<method>.` prefix). A grid's rows have names of their own (beyond.toml's
    `w_learning`), which say it in fewer words than their settings."""
    settings = run.meta.get("set") or {}
    if not settings or run.name != run.method:
        return run.name
    own = f"methods.{run.method}."
    changes = ", ".join(f"{k.removeprefix(own)}={_setting_text(v)}" for k, v in settings.items())
    return f"{run.method} ({changes})"


def load_run(path: Path) -> Run:
    """A run directory's identity: name, method, [run] and [config] tables of run.toml.

    Raises QdError if it is not a directory or has neither a run.toml nor any logs (a
    run.toml-less folder of logs is accepted; its method is read from the logs).
    """
    path = Path(path)
    if not path.is_dir():
        raise QdError(f"{path}: no such run directory")
    if has_run_toml(path):
        toml = read_run_toml(path)
        meta, config, method = toml.run, toml.config, toml.method
    else:
        meta, config, method = {}, None, None
    if not method:
        table = EPISODES if run_files(path, EPISODES) else EVALS
        methods = read_run(path, table, ["method"])["method"].unique()
        if len(methods) != 1:
            raise QdError(f"{path}: logs hold methods {sorted(methods)}; expected exactly one")
        method = str(methods[0])
    return Run(path, meta.get("name") or path.name, method, meta, config)


def read_episodes(run: Run) -> pd.DataFrame:
    """A run's complete training episodes. An episode cut short by the end of the step
    budget (end_reason "budget") is left out: its partial score is not an episode's."""
    df = read_run(run.path, EPISODES, _EPISODE_COLUMNS)
    if df.empty:
        raise QdError(f"{run.path}: episode logs hold no rows")
    if "end_reason" in df:
        df = df[df["end_reason"] != "budget"].reset_index(drop=True)
    return df


def read_evals(run: Run) -> pd.DataFrame:
    df = read_run(run.path, EVALS, _EVAL_COLUMNS)
    if df.empty:
        raise QdError(f"{run.path}: evaluation logs hold no rows")
    return df


def pretrain_offset(run: Run) -> tuple[int, str | None]:
    """Learning steps a finetune run's weights had before it started (Figure 15's shift).

    = the --from pretrain run's methods.pretrain.steps x the number of its modules this
    run's agent holds (each module is one phase with its own step counter). If that
    run.toml is not found (the stored path, or a sibling of this run with the same name),
    falls back to this run's own config methods.pretrain.steps x its modules and returns
    a note saying so.
    """
    src = run.meta.get("from")
    if src:
        for cand in (Path(src), run.path.parent / Path(src).name):
            if has_run_toml(cand):
                toml = read_run_toml(cand)
                if toml.config is not None:
                    modules = toml.run.get("modules") or toml.config.module_names
                    if run.config is not None:  # a grid row of some of them: its own
                        modules = [m for m in modules if m in run.config.modules]
                    return toml.config.methods["pretrain"].steps * len(modules), None
    steps = run.config.methods["pretrain"].steps if run.config is not None else None
    where = f"pretrain run {src!r} not found" if src else "no --from run recorded"
    if steps is None:
        return 0, f"{run.name}: {where} and no methods.pretrain.steps in its config: not shifted"
    n = len(run.config.modules)
    offset = int(steps) * n
    return offset, (
        f"{run.name}: {where}; shifted by its config's methods.pretrain.steps x "
        f"{n} = {offset} steps"
    )
