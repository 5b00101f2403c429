"""`results/<run>/run.toml`: the one writer and reader of a run's identity file.

One TOML document: [run] says how the run was started (name, method, seeds, command,
config file, time, git commit, package versions, and the plan's own facts: the module
selection, the --from run, an evaluation's weights and map) and [config] holds the
resolved config, every hyperparameter explicit. `prepare_run_dir` writes it once, when
the run directory is created; `read_run_toml` reads it back with [config] validated by
the config loader, so resume checks, grids and analysis read typed values.
"""

from __future__ import annotations

import platform
import shlex
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import tomli_w

from qdcli.atomic import write_bytes
from qdcli.config import Config, config_from_dict, config_to_dict
from qdcli.errors import QdError
from qdcli.run.lock import claim_new_run_dir, hold_run_lock

if TYPE_CHECKING:
    from qdcli.run.plan import RunPlan

RUN_TOML = "run.toml"
REPO_ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class RunToml:
    """A run.toml as read back."""

    path: Path
    run: dict[str, Any]  # the [run] table
    config: Config | None  # [config] through the config loader; None without one
    stored_config: dict[str, Any]  # [config] exactly as stored (for comparing)

    @property
    def method(self) -> str | None:
        return self.run.get("method")

    def config_differs(self, cfg: Config) -> bool:
        """Whether `cfg` is not the config this run was made with (exact comparison of
        the stored form, the experiment section included)."""
        return self.stored_config != stored_form(cfg)


def has_run_toml(run_dir: Path) -> bool:
    return (Path(run_dir) / RUN_TOML).is_file()


def read_run_toml(run_dir: Path) -> RunToml:
    """The run.toml of `run_dir`; one QdError line if it is missing or corrupt."""
    path = Path(run_dir) / RUN_TOML
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise QdError(f"{run_dir}: not a run directory (no run.toml)") from None
    except tomllib.TOMLDecodeError as err:
        raise QdError(f"{path}: corrupt run.toml ({err})") from None
    run, stored = data.get("run", {}), data.get("config", {})
    if not isinstance(run, dict) or not isinstance(stored, dict):
        raise QdError(f"{path}: corrupt run.toml ([run] and [config] must be tables)")
    config = config_from_dict(stored, f"{path} [config]") if stored else None
    return RunToml(path, run, config, stored)


def stored_form(cfg: Config) -> dict[str, Any]:
    """The config as run.toml holds it (written and read back)."""
    return tomllib.loads(tomli_w.dumps(config_to_dict(cfg)))


def check_run_dir(plan: RunPlan, *, resume: bool) -> None:
    """Refuse an existing run folder (unless resuming), or a run to resume that is not
    this plan's: a different method, seeds, modules, --from run or config. Takes no
    lock (a --dry-run calls it too); `prepare_run_dir` checks again under the lock."""
    if plan.run_dir.exists() and not resume:
        raise QdError(
            f"{plan.run_dir}: run already exists (use --resume to continue it, "
            "or --name for a new run)"
        )
    if resume:
        if not has_run_toml(plan.run_dir):
            raise QdError(f"{plan.run_dir}: no run to resume (no run.toml)")
        stored = read_run_toml(plan.run_dir)
        difference = run_difference(stored, plan)
        if difference:
            started = stored.run.get("command")
            how = f"; it was started as: {started}" if started else ""
            raise QdError(f"{plan.run_dir}: cannot resume with other options: {difference}{how}")


def run_difference(stored: RunToml, plan: RunPlan) -> str | None:
    """Why `plan` is not the run `stored` describes, or None: first what defines a run
    besides its config (the method, the seeds and the plan's facts: pretrain's modules,
    finetune's --from run, an evaluation's weights and map), then the config."""
    identity = {"method": plan.method, "seeds": plan.seeds, **plan.meta}
    for key, now in identity.items():
        was = stored.run.get(key)
        if key in ("from", "weights") and isinstance(was, str) and isinstance(now, str):
            was, now = str(Path(was).resolve()), str(Path(now).resolve())
        if was != now:
            return f"{key} (run: {was!r}, now: {now!r})"
    found = _first_difference(stored.stored_config, stored_form(plan.config))
    return f"config {found}" if found else None


def _first_difference(stored: object, now: object, key: str = "") -> str | None:
    """The first dotted key where two TOML-shaped values differ, with both values."""
    if isinstance(stored, dict) and isinstance(now, dict):
        for k in (*stored, *(k for k in now if k not in stored)):
            found = _first_difference(stored.get(k), now.get(k), f"{key}.{k}" if key else k)
            if found:
                return found
        return None
    return None if stored == now else f"{key} (run: {stored!r}, now: {now!r})"


def prepare_run_dir(plan: RunPlan, *, resume: bool, argv: list[str]) -> None:
    """Create `results/<run>/run.toml`, or check it on --resume. Never overwrites."""
    if resume:
        if not has_run_toml(plan.run_dir):
            raise QdError(f"{plan.run_dir}: no run to resume (no run.toml)")
        hold_run_lock(plan.run_dir, argv)  # one writer per run (lock.py)
        check_run_dir(plan, resume=True)
        return
    claim_new_run_dir(plan.run_dir, argv)
    run = {
        "name": plan.run_dir.name,
        "method": plan.method,
        "seeds": [t.seed for t in plan.tasks],
        "command": shlex.join(argv),
        "config_file": str(plan.config.source),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "git_commit": _git_commit(),
        "versions": _versions(),
        **plan.meta,
    }
    text = f"# qd run {plan.run_dir.name}: how it was started, and every hyperparameter\n"
    text += tomli_w.dumps({"run": run, "config": config_to_dict(plan.config)})
    write_bytes(plan.run_dir / RUN_TOML, text.encode())


def _git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=5
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "platform": sys.platform}
    for pkg in ("qdcli", "vizdoom", "numpy", "pandas", "pyarrow", "matplotlib"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "missing"
    return out
