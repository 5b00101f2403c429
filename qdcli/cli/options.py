"""The options the training, evaluation and experiment commands share, declared once.

Each option is declared here, with its help, in `OPTIONS`. A command names the ones it
takes with `@shared_options("config", "seeds", ...)` and receives them as one `opts:
Options` argument; its own options (`--module`, `--from`, ...) stay its parameters.
"""

from __future__ import annotations

import inspect
import os
import shlex
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Annotated, Any

import typer

from qdcli.config import (
    DEFAULT_CONFIG,
    MAX_COUNT,
    MAX_SEEDS,
    Config,
    is_run_name,
    load_config,
    override,
    parse_set,
)
from qdcli.data import config_names
from qdcli.errors import QdError


def set_option(help_text: str) -> Any:
    """The type of a command's repeatable `--set KEY=VALUE` (each command says in
    `help_text` what it does with the change)."""
    return Annotated[
        list[str] | None,
        typer.Option("--set", metavar="KEY=VALUE", help=help_text, show_default=False),
    ]


@dataclass(frozen=True)
class _Declared:
    type: Any  # Annotated[..., typer.Option(...)]
    default: Any


OPTIONS: dict[str, _Declared] = {
    "config": _Declared(
        Annotated[
            str,
            typer.Option(
                "--config",
                "-c",
                help="Experiment config: a .toml path, or a shipped name "
                f"({', '.join(config_names())}).",
            ),
        ],
        DEFAULT_CONFIG,
    ),
    "seeds": _Declared(
        Annotated[
            int | None,
            typer.Option("--seeds", help="Run seeds 0..N-1 (default: the config's seeds)."),
        ],
        None,
    ),
    "seed_list": _Declared(
        Annotated[str | None, typer.Option("--seed-list", help="Exact seeds, e.g. 3,7.")], None
    ),
    "steps": _Declared(
        Annotated[
            int | None,
            typer.Option(
                "--steps", help="Learning steps per seed (per module when pretraining), >= 1."
            ),
        ],
        None,
    ),
    "eval_every": _Declared(
        Annotated[
            int | None,
            typer.Option(
                "--eval-every",
                help="Learning steps between evaluations; 0: only before and after training.",
            ),
        ],
        None,
    ),
    "eval_episodes": _Declared(
        Annotated[
            int | None,
            typer.Option(
                "--eval-episodes", help="Episodes per evaluation; 0: no evaluation at all."
            ),
        ],
        None,
    ),
    "checkpoint_every": _Declared(
        Annotated[
            int | None,
            typer.Option(
                "--checkpoint-every", help="Steps between checkpoints (default: the config's)."
            ),
        ],
        None,
    ),
    "workers": _Declared(
        Annotated[
            int | None,
            typer.Option("--workers", help="Parallel seeds (default: the number of cores)."),
        ],
        None,
    ),
    "name": _Declared(
        Annotated[str | None, typer.Option("--name", help="Run name (default: method and time).")],
        None,
    ),
    "results": _Declared(
        Annotated[Path, typer.Option("--results", help="Folder holding run folders.")],
        Path("results"),
    ),
    "resume": _Declared(
        Annotated[
            bool,
            typer.Option(
                "--resume",
                help="Continue an interrupted run (with the options it was started with): "
                "unfinished seeds from their checkpoints.",
            ),
        ],
        False,
    ),
    "backend": _Declared(
        Annotated[
            str,
            typer.Option(
                "--backend", help="Where seeds run: local (worker processes) or ray (a cluster)."
            ),
        ],
        "local",
    ),
    "address": _Declared(
        Annotated[
            str | None,
            typer.Option(
                "--address",
                help="With --backend ray: an existing cluster (e.g. ray://head:10001 or auto); "
                "default: a local Ray instance sized to this machine.",
            ),
        ],
        None,
    ),
    "sets": _Declared(
        set_option(
            "Change one config value, validated like the file; a dotted key and a "
            "TOML value, e.g. --set agent.gamma=0.95. Repeatable."
        ),
        None,
    ),
    "dry_run": _Declared(
        Annotated[
            bool, typer.Option("--dry-run", help="Print the plan and stop; nothing is written.")
        ],
        False,
    ),
    "measure": _Declared(
        Annotated[
            bool,
            typer.Option(
                "--measure",
                help="Measure this machine's speed again for the estimate (default: the "
                "cached measurement, or a new one the first time).",
            ),
        ],
        False,
    ),
}


@dataclass(frozen=True)
class Options:
    """The shared options of one command line (None/default where the command lacks one)."""

    config: str = DEFAULT_CONFIG
    seeds: int | None = None
    seed_list: str | None = None
    steps: int | None = None
    eval_every: int | None = None
    eval_episodes: int | None = None
    checkpoint_every: int | None = None
    workers: int | None = None
    name: str | None = None
    results: Path = Path("results")
    resume: bool = False
    backend: str = "local"
    address: str | None = None
    sets: list[str] | None = field(default=None)
    dry_run: bool = False
    measure: bool = False

    def check(self) -> None:
        """The budget flags' ranges, before any config is read (one line each)."""
        for flag, value, lo, hi, meaning in (
            ("--steps", self.steps, 1, MAX_COUNT,
             "0 would train nothing; `qd evaluate` plays weights"),
            ("--eval-every", self.eval_every, 0, MAX_COUNT,
             "0: evaluate only before and after training"),
            ("--eval-episodes", self.eval_episodes, 0, MAX_COUNT, "0: no evaluation"),
            ("--checkpoint-every", self.checkpoint_every, 1, MAX_COUNT, ""),
            ("--workers", self.workers, 1, 4096, ""),
            ("--seeds", self.seeds, 1, MAX_SEEDS, ""),
        ):  # fmt: skip
            if value is not None and value < lo:
                why = f"; {meaning}" if meaning else ""
                raise QdError(f"{flag}: must be >= {lo}, got {value}{why}")
            if value is not None and value > hi:
                raise QdError(f"{flag}: must be <= {hi:,}, got {value:,}")
        if self.name is not None and not is_run_name(self.name):
            raise QdError(
                f"--name: must be one folder name (letters, digits, _ . -; no /), got {self.name!r}"
            )

    def set_changes(self) -> dict[str, object]:
        return parse_set(self.sets or [])

    def config_for(self, method: str | None) -> Config:
        """The command's config: the file, then --set, then the budget flags. A wrong
        file or value is said before the heavy imports (numba, pandas, the engine)."""
        self.check()
        cfg = load_config(self.config)
        changes = self.set_changes()
        if changes:
            cfg = override(cfg, changes, origin="--set")
        from qdcli.run.planning.plan import budget_overrides

        budget = budget_overrides(
            method,
            steps=self.steps,
            eval_every=self.eval_every,
            eval_episodes=self.eval_episodes,
            checkpoint_every=self.checkpoint_every,
        )
        return override(cfg, budget) if budget else cfg

    def worker_count(self) -> int | None:
        """--workers, or the cores this process may use (ray without --workers: None,
        as many as the cluster schedules)."""
        if self.workers is not None:
            return self.workers
        return None if self.backend == "ray" else len(os.sched_getaffinity(0))


def shared_options(*names: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Give a command the named shared options; it receives them as `opts: Options`.

    Typer reads a command's parameters from its signature, so the returned function
    carries the command's own parameters followed by the named ones of OPTIONS.
    """
    unknown = [n for n in names if n not in OPTIONS]
    assert not unknown, unknown

    def decorate(command: Callable[..., Any]) -> Callable[..., Any]:
        own = [
            p
            for p in inspect.signature(command, eval_str=True).parameters.values()
            if p.name != "opts"
        ]
        added = [
            inspect.Parameter(
                n,
                inspect.Parameter.KEYWORD_ONLY,
                annotation=OPTIONS[n].type,
                default=OPTIONS[n].default,
            )
            for n in names
        ]

        def run(**kwargs: Any) -> Any:
            shared = {n: kwargs.pop(n) for n in names}
            return command(**kwargs, opts=Options(**shared))

        run.__signature__ = inspect.Signature([*own, *added])  # type: ignore[attr-defined]
        run.__name__ = command.__name__
        run.__qualname__ = command.__qualname__
        run.__doc__ = command.__doc__
        run.__module__ = command.__module__
        return run

    return decorate


TRAINING = (
    "config", "seeds", "seed_list", "steps", "eval_every", "eval_episodes",
    "checkpoint_every", "workers", "name", "results", "resume", "backend", "address",
    "sets", "dry_run", "measure",
)  # fmt: skip
"""Every option of a training command (pretrain, train, rotate, finetune)."""

assert set(TRAINING) == {f.name for f in fields(Options)}


def resume_command(argv: list[str], *, name: str | None, results: Path) -> str:
    """The command line that continues this run: `argv` without --resume, --dry-run,
    --name and --results, then `--resume [--name NAME] --results RESULTS`."""
    drop_flag = {"--resume", "--dry-run"}
    drop_value = {"--name", "--results"}
    kept: list[str] = []
    skip = False
    for arg in argv:
        if skip:
            skip = False
            continue
        if arg in drop_flag or any(arg.startswith(f"{o}=") for o in drop_value):
            continue
        if arg in drop_value:
            skip = True
            continue
        kept.append(arg)
    kept.append("--resume")
    if name is not None:
        kept += ["--name", name]
    kept += ["--results", str(results)]
    return shlex.join(kept)
