"""Runs: turning a method and its options into seed tasks and a run directory.

`plan_*` functions are pure (config in, tasks out); `prepare_run_dir` is the one
place that creates `results/<run>/` and its `run.toml`, refusing to touch an
existing run unless asked to resume it with the same configuration.
"""

from __future__ import annotations

import math
import platform
import shlex
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, replace
from importlib import metadata
from pathlib import Path

from qdcli.atomic import write_bytes
from qdcli.config import MODULE_NAMES, Config, MapConfig, ScoreRule, config_to_dict
from qdcli.errors import QdError
from qdcli.run.lock import claim_new_run_dir, hold_run_lock
from qdcli.run.logs import seed_dir
from qdcli.run.tasks import Phase, SeedTask
from qdcli.world.wad import check_map_lump

REPO_ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class RunPlan:
    run_dir: Path
    method: str
    tasks: tuple[SeedTask, ...]
    meta: dict  # extra [run] facts for run.toml (module selection, --from run, ...)


def seeds_from(n: int | None, seed_list: str | None, default: int) -> tuple[int, ...]:
    if seed_list:
        try:
            seeds = tuple(int(s) for s in seed_list.split(",") if s.strip())
        except ValueError:
            msg = f"--seed-list: expected comma-separated integers, got {seed_list!r}"
            raise QdError(msg) from None
        if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
            raise QdError(f"--seed-list: need distinct non-negative seeds, got {seed_list!r}")
        return seeds
    n = default if n is None else n
    if n < 1:
        raise QdError(f"--seeds: must be >= 1, got {n}")
    return tuple(range(n))


def budget_overrides(
    method: str | None,
    *,
    steps: int | None = None,
    eval_every: int | None = None,
    eval_episodes: int | None = None,
    checkpoint_every: int | None = None,
) -> dict[str, object]:
    """Command-line budget options as `config.override` changes (None: keep the config's)."""
    changes: dict[str, object] = {}
    if steps is not None and method is not None:
        changes[f"methods.{method}.steps"] = steps
    if eval_every is not None:
        changes["evaluation.every"] = eval_every
    if eval_episodes is not None:
        changes["evaluation.episodes"] = eval_episodes
    if checkpoint_every is not None:
        changes["checkpoint_every"] = checkpoint_every
    return changes


def episodes_per_seed(total: int, seeds: int) -> int:
    """Episodes per seed for `total` evaluation episodes drawn across `seeds` seeds (the
    thesis's 1200-episode pretrained-only evaluation); rounded up, so at least `total`."""
    return max(1, math.ceil(total / max(1, seeds)))


def default_run_name(method: str, suffix: str = "") -> str:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return f"{method}{'-' + suffix if suffix else ''}-{stamp}"


def method_phases(
    cfg: Config,
    method: str,
    modules: tuple[str, ...] = MODULE_NAMES,
    init_weights: Path | None = None,
) -> tuple[Phase, ...]:
    """The phases of a method (SPEC "Training methods")."""
    m = cfg.methods[method]
    if method == "pretrain":
        # Each module alone on its own map; evaluated there too, since a single-module
        # agent's validation score says little. The combined pretrained agent is what
        # `qd evaluate --weights <pretrain run>` evaluates on validation.
        return tuple(
            Phase(
                name=mod,
                modules=(mod,),
                maps=(cfg.pretrain_maps[mod],),
                episodes_per_map=0,
                steps=m.steps,
                alpha=m.alpha,
                epsilon=m.epsilon,
                bias=m.bias,
                eval_map=cfg.pretrain_maps[mod],
            )
            for mod in modules
        )
    if method == "finetune_modules":
        # Some modules alone on the method's map, from pretrained weights; evaluated as
        # the combined agent, the other modules frozen at their pretrained weights and
        # every module laid out as finetune's combined agent is (thesis 8.2, Figure 17).
        trained = tuple(x for x in MODULE_NAMES if x in modules)
        return (
            Phase(
                name=method,
                modules=trained,
                maps=m.maps,
                episodes_per_map=m.episodes_per_map,
                steps=m.steps,
                alpha=m.alpha,
                epsilon=m.epsilon,
                bias=m.bias,
                eval_map=cfg.evaluation.map,
                init_weights=init_weights,
                frozen=tuple(x for x in MODULE_NAMES if x not in trained),
                eval_bias=cfg.methods["finetune"].bias,
            ),
        )
    return (
        Phase(
            name=method,
            modules=MODULE_NAMES,
            maps=m.maps,
            episodes_per_map=m.episodes_per_map,
            steps=m.steps,
            alpha=m.alpha,
            epsilon=m.epsilon,
            bias=m.bias,
            eval_map=cfg.evaluation.map,
            init_weights=init_weights,
        ),
    )


def plan_training(
    cfg: Config,
    method: str,
    run_dir: Path,
    seeds: tuple[int, ...],
    *,
    modules: tuple[str, ...] = MODULE_NAMES,
    from_run: Path | None = None,
) -> RunPlan:
    if method not in cfg.methods:
        raise QdError(f"unknown method {method!r} (known: {', '.join(cfg.methods)})")
    tasks = []
    for seed in seeds:
        init = None
        if from_run is not None:
            init = seed_dir(from_run, seed) / "weights.npz"
            if not init.is_file():
                raise QdError(
                    f"--from {from_run}: has no finished seed {seed} "
                    f"({init} is missing); it has seeds {list(finished_seeds(from_run))}"
                )
        tasks.append(
            SeedTask(
                run_dir=run_dir,
                run=run_dir.name,
                method=method,
                seed=seed,
                config=cfg,
                phases=method_phases(cfg, method, modules, init),
                eval_every=cfg.evaluation.every,
                eval_episodes=cfg.evaluation.episodes,
                eval_epsilon=cfg.evaluation.epsilon,
            )
        )
    meta = {"modules": list(modules)}
    if from_run is not None:
        meta["from"] = str(from_run)
    return RunPlan(run_dir, method, tuple(tasks), meta)


def finished_seeds(run_dir: Path) -> tuple[int, ...]:
    return tuple(
        sorted(int(p.parent.name.split("=")[1]) for p in Path(run_dir).glob("seed=*/weights.npz"))
    )


def custom_map(wad: Path, lump: str, like: MapConfig) -> MapConfig:
    """A user's own WAD, played by the full-task rules of `like` (death or timeout,
    100 per kill)."""
    if not wad.is_file():
        raise QdError(f"--map {wad}: no such map name or WAD file")
    check_map_lump(wad, lump)  # refuse what the engine would quietly replace
    return replace(
        like,
        name=wad.stem,
        wad=str(wad.resolve()),
        lump=lump.upper(),
        ends_on=("death", "timeout"),
        score=ScoreRule(kills=100.0),
        purpose=f"user map {wad.name}",
    )


# -- run directories -----------------------------------------------------------------


def prepare_run_dir(plan: RunPlan, cfg: Config, *, resume: bool, argv: list[str]) -> None:
    """Create `results/<run>/run.toml`, or check it on --resume. Never overwrites."""
    path = plan.run_dir / "run.toml"
    if resume:
        if not path.is_file():
            raise QdError(f"{plan.run_dir}: no run to resume (no run.toml)")
        hold_run_lock(plan.run_dir, argv)  # one writer per run (lock.py)
        stored = read_run_toml(plan.run_dir)
        if (
            stored.get("config") != stored_form(cfg)
            or stored.get("run", {}).get("method") != plan.method
        ):
            raise QdError(
                f"{plan.run_dir}: was started with a different method or config; "
                "resume it with the same options"
            )
        return
    claim_new_run_dir(plan.run_dir, argv)
    run = {
        "name": plan.run_dir.name,
        "method": plan.method,
        "seeds": [t.seed for t in plan.tasks],
        "command": shlex.join(argv),
        "config_file": str(cfg.source),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "git_commit": _git_commit(),
        "versions": _versions(),
        **plan.meta,
    }
    import tomli_w

    text = f"# qd run {plan.run_dir.name}: how it was started, and every hyperparameter\n"
    text += tomli_w.dumps({"run": run, "config": config_to_dict(cfg)})
    write_bytes(path, text.encode())


def stored_form(cfg: Config) -> dict:
    """The config as run.toml holds it (read back), for comparing on --resume."""
    import tomli_w

    return tomllib.loads(tomli_w.dumps(config_to_dict(cfg)))


def read_run_toml(run_dir: Path) -> dict:
    path = Path(run_dir) / "run.toml"
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise QdError(f"{run_dir}: not a run directory (no run.toml)") from None
    except tomllib.TOMLDecodeError as err:
        raise QdError(f"{path}: corrupt run.toml ({err})") from None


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
