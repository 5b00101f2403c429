"""What `qd evaluate` will do: which weights (a run, a file, or the newest pretrain run
holding every module of the config), on which map (a config's, or a user's WAD with a
score rule), how many episodes per seed. The CLI parses and prints; this decides."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from qdcli.config import Config, MapConfig, parse_score_rule
from qdcli.errors import QdError
from qdcli.run.folder.run_toml import read_run_toml
from qdcli.run.planning.plan import (
    RunPlan,
    custom_map,
    default_run_name,
    episodes_per_seed,
    finished_seeds,
    plan_evaluation,
    seeds_from,
)


@dataclass(frozen=True)
class EvaluateRequest:
    """`qd evaluate`'s options, as given (None: not given)."""

    weights: Path | None
    map_name: str
    lump: str
    score: str | None
    episodes: int | None
    epsilon: float | None
    seeds: int | None
    seed_list: str | None
    name: str | None
    record: Path | None


def plan_evaluate(cfg: Config, results: Path, req: EvaluateRequest) -> tuple[RunPlan, str]:
    """The evaluation's plan, and a line saying which weights were found when none were
    given (empty otherwise). Checks every weights file and option before anything is
    written."""
    map_cfg = evaluation_map(cfg, req.map_name, req.lump, req.score)
    if req.episodes is not None and req.episodes < 1:
        raise QdError(f"--episodes: must be >= 1, got {req.episodes}")
    eps = cfg.evaluation.epsilon if req.epsilon is None else req.epsilon
    if not 0.0 <= eps <= 1.0:
        raise QdError(f"--epsilon: must be in [0, 1], got {eps}")
    weights, found = req.weights, ""
    if weights is None:
        weights, found = pretrained_only_weights(cfg, results)
    files = _weights_files(weights, req.seeds, req.seed_list)
    # Default: the config's pretrained-only episodes in total, split over the seeds.
    total = cfg.evaluation.pretrained_only_episodes
    n = episodes_per_seed(total, len(files)) if req.episodes is None else req.episodes
    run_dir = results / (req.name or default_run_name("evaluate", map_cfg.name))
    plan = plan_evaluation(
        cfg, run_dir, files, map_cfg, n, eps, source=weights, record_dir=req.record
    )
    return plan, found


def evaluation_map(cfg: Config, map_name: str, lump: str, score: str | None) -> MapConfig:
    """A map of the config, or a user's WAD played by the evaluation map's rules."""
    if map_name in cfg.maps:
        map_cfg = cfg.maps[map_name]
    elif map_name.endswith((".wad", ".WAD")) or Path(map_name).exists():
        map_cfg = custom_map(Path(map_name), lump, cfg.maps[cfg.evaluation.map])
    else:
        raise QdError(
            f"--map: unknown map {map_name!r} (known: {', '.join(cfg.maps)}, or a .wad path)"
        )
    if score is not None:  # the rule is kept in run.toml's [run] table (plan meta)
        map_cfg = replace(map_cfg, score=parse_score_rule(score))
    return map_cfg


def pretrained_only_weights(cfg: Config, results: Path) -> tuple[Path, str]:
    """The pretrained-only agent: the newest complete pretrain run under `results` that
    holds every module of the config. A pretrain run of fewer modules is not it (its
    agent would play without the others): it is named with what it lacks."""
    complete, partial = [], []
    for toml in (*Path(results).glob("*/run.toml"), *Path(results).glob("*/*/run.toml")):
        try:
            run = read_run_toml(toml.parent).run
        except (OSError, UnicodeDecodeError, QdError):
            continue  # not a run someone can evaluate; other commands name the problem
        seeds = run.get("seeds")
        if run.get("method") != "pretrain" or not isinstance(seeds, list) or not seeds:
            continue
        if not set(seeds) <= set(finished_seeds(toml.parent)):
            continue
        modules = run.get("modules")
        has = set(modules) if isinstance(modules, list) else set()
        key = (str(run.get("started", "")), toml.stat().st_mtime, toml.parent)
        (complete if has >= set(cfg.module_names) else partial).append((key, has))
    if complete:
        run_dir = max(complete)[0][2]
        return run_dir, f"evaluating {run_dir}: the newest complete pretrain run in {results}"
    if partial:
        (_, _, run_dir), has = max(partial)
        lacks = [m for m in cfg.module_names if m not in has]
        raise QdError(
            f"--weights: not given, and the newest pretrain run in {results} ({run_dir}) "
            f"lacks modules {lacks}: it is not the pretrained-only agent (pretrain them, or "
            "give --weights RUN|FILE)"
        )
    raise QdError(
        f"--weights: not given, and {results} holds no complete pretrain run "
        "to evaluate (run qd pretrain first, or give --weights RUN|FILE)"
    )


def _weights_files(weights: Path, seeds: int | None, seed_list: str | None) -> dict[int, Path]:
    """Seed -> weights file: each chosen seed's of a run folder, or one file for all."""
    if weights.is_dir():
        available = finished_seeds(weights)
        if not available:
            raise QdError(f"--weights {weights}: no seed=<k>/weights.npz in it")
        chosen = seeds_from(seeds, seed_list, len(available)) if (seeds or seed_list) else available
        missing = [s for s in chosen if s not in available]
        if missing:
            raise QdError(
                f"--weights {weights}: has no weights for seeds {missing} "
                f"(it has {list(available)})"
            )
        return {s: weights / f"seed={s}" / "weights.npz" for s in chosen}
    if weights.is_file():
        return {s: weights for s in seeds_from(seeds, seed_list, 1)}
    raise QdError(f"--weights {weights}: no such run folder or weights file")
