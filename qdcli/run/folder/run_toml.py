"""`results/<run>/run.toml`: the one writer and reader of a run's identity file.

One TOML document: [run] says how the run was started (name, method, seeds, command,
config file, time, git commit, package versions, and the plan's own facts: the module
selection, the --from run, an evaluation's weights and map) and [config] holds the
resolved config, every hyperparameter explicit. `write_run_toml` writes it once, when
the run directory is created (planning/run_dir.py); `read_run_toml` reads it back with
[config] validated by the config loader, so resume checks, grids and analysis read typed
values.
"""

from __future__ import annotations

import platform
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import tomli_w

from qdcli.atomic import write_bytes
from qdcli.bounded import loads_toml, read_text_bounded
from qdcli.config import Config, config_from_dict, config_to_dict
from qdcli.errors import QdError

RUN_TOML = "run.toml"
REPO_ROOT = Path(__file__).resolve().parents[3]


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

    @property
    def comparable_config(self) -> dict[str, Any]:
        """[config] as today's code reads it, in stored form: a key added since the run
        was written takes its default (what the run did then), a renamed one its new
        name, so that an upgrade alone never makes a run another config's."""
        return stored_form(self.config) if self.config is not None else self.stored_config

    def config_differs(self, cfg: Config) -> bool:
        """Whether `cfg` is not the config this run was made with (exact comparison of
        the comparable form, the experiment section included)."""
        return self.comparable_config != stored_form(cfg)


def has_run_toml(run_dir: Path) -> bool:
    return (Path(run_dir) / RUN_TOML).is_file()


# [run] keys that readers use, and the type each must have when present.
_RUN_TYPES: dict[str, type | tuple[type, ...]] = {
    "name": str, "method": str, "seeds": list, "command": str, "config_file": str,
    "from": str, "weights": str, "map": str, "modules": list, "agent": str,
    "set": dict,
}  # fmt: skip


def read_run_toml(run_dir: Path) -> RunToml:
    """The run.toml of `run_dir`; one QdError line if it is missing or corrupt."""
    path = Path(run_dir) / RUN_TOML
    try:
        data = loads_toml(read_text_bounded(path))
    except FileNotFoundError:
        raise QdError(f"{run_dir}: not a run directory (no run.toml)") from None
    except OSError as err:
        raise QdError(f"{path}: cannot read run.toml ({err.strerror or err})") from None
    except ValueError as err:  # tomllib.TOMLDecodeError too
        raise QdError(f"{path}: corrupt run.toml ({_first_line(err)})") from None
    run, stored = data.get("run", {}), data.get("config", {})
    if not isinstance(run, dict) or not isinstance(stored, dict):
        raise QdError(f"{path}: corrupt run.toml ([run] and [config] must be tables)")
    for key, kind in _RUN_TYPES.items():
        if key in run and not isinstance(run[key], kind):
            raise QdError(f"{path}: corrupt run.toml ([run] {key} = {_short(run[key])})")
    seeds = run.get("seeds", [])
    if not all(type(s) is int and 0 <= s < 2**31 for s in seeds):
        raise QdError(f"{path}: corrupt run.toml ([run] seeds = {_short(seeds)})")
    config = config_from_dict(stored, f"{path} [config]") if stored else None
    return RunToml(path, run, config, stored)


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _first_line(err: Exception) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def stored_form(cfg: Config) -> dict[str, Any]:
    """The config as run.toml holds it (written and read back)."""
    return tomllib.loads(tomli_w.dumps(config_to_dict(cfg)))


def write_run_toml(run_dir: Path, run: dict[str, Any], cfg: Config) -> None:
    """Write run.toml once: the [run] table and the resolved config (run_dir.py builds
    the [run] table from a plan)."""
    text = f"# qd run {run_dir.name}: how it was started, and every hyperparameter\n"
    text += tomli_w.dumps({"run": run, "config": config_to_dict(cfg)})
    write_bytes(run_dir / RUN_TOML, text.encode())


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=5
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "platform": sys.platform}
    for pkg in ("qdcli", "vizdoom", "numpy", "pandas", "pyarrow", "matplotlib"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "missing"
    return out
