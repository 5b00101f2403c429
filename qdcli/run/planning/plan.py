"""Plans: what a run will do, as tasks, before anything is written.

A plan (`RunPlan`) is one run directory, its method and config, and its tasks: seed
tasks (training: `plan_training`) or evaluation tasks (`plan_evaluation`). The `plan_*`
functions are pure apart from checking the files they start from; `execute.execute`
creates the run directory (run.toml) and runs the tasks, for every command.
`check_plan` refuses, before anything is written, a plan that would fail in its first
seconds (a missing WAD, a `--from` run without the modules it needs). `plan_cost` is
what the printed plan and its time estimate count.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from qdcli.agent import arbitrators
from qdcli.agent.weights import check_compatible, load_weights
from qdcli.config import MAX_SEED, MAX_SEEDS, Config, MapConfig, ScoreRule
from qdcli.errors import QdError
from qdcli.run.folder.logs import seed_dir
from qdcli.run.loop.evaluation import check_eval_task
from qdcli.run.loop.tasks import (
    EvalTask,
    Phase,
    SeedTask,
    Task,
    eval_episodes_total,
    task_work,
    total_steps,
)
from qdcli.world.session import resolve_wad
from qdcli.world.wad import check_map_lump


@dataclass(frozen=True)
class RunPlan:
    """One run: its folder, method ("evaluate" for evaluation runs), config and tasks."""

    run_dir: Path
    method: str
    config: Config
    tasks: tuple[Task, ...]  # SeedTasks (training) or EvalTasks (evaluation), one per seed
    meta: dict  # extra [run] facts for run.toml (module selection, --from run, ...)

    @property
    def seeds(self) -> list[int]:
        return [t.seed for t in self.tasks]

    @property
    def work(self) -> int:
        """What progress counts to, all seeds: learning steps, or evaluation episodes."""
        return sum(task_work(t) for t in self.tasks)


# What a wave of seeds spends before its first step: worker processes spawned, qd and
# numba imported, the compiled step loaded, the engines started. Measured 7 s for two
# workers on this 2-core machine (a 17 s estimate of a 25 s run without it); a constant,
# since it is small beside any run worth estimating.
WAVE_START_S = 6.0


@dataclass(frozen=True)
class PlanCost:
    """What one run plays per seed: the printed plan's numbers and its time estimate."""

    seeds: int
    steps_per_seed: int  # learning steps, all phases (0: an evaluate run)
    eval_episodes_per_seed: int  # evaluation episodes, every evaluation together

    def seconds(self, workers: int | None, steps_per_s: float, eval_episode_steps: int) -> float:
        """Waves of `workers` seeds (None: one wave), each seed's learning steps plus its
        evaluation episodes at `eval_episode_steps` steps each, at `steps_per_s`, and
        each wave's start (WAVE_START_S)."""
        per_seed = self.steps_per_seed + self.eval_episodes_per_seed * eval_episode_steps
        waves = 1 if workers is None else math.ceil(self.seeds / max(1, workers))
        return waves * (per_seed / steps_per_s + WAVE_START_S)


def plan_cost(plan: RunPlan) -> PlanCost:
    seeds = len(plan.tasks)
    if plan.method == "evaluate":
        episodes = plan.tasks[0].episodes if plan.tasks else 0  # type: ignore[union-attr]
        return PlanCost(seeds, 0, episodes)
    task = plan.tasks[0] if plan.tasks else None
    if task is None:
        return PlanCost(0, 0, 0)
    assert isinstance(task, SeedTask)
    return PlanCost(seeds, total_steps(task), eval_episodes_total(task))


def seeds_from(n: int | None, seed_list: str | None, default: int) -> tuple[int, ...]:
    """The run's seeds: --seed-list's, else 0..N-1 of --seeds, else of the config's
    count. Giving both options is refused: which one meant the run is not knowable."""
    if seed_list is not None and n is not None:
        raise QdError(f"--seeds {n} and --seed-list {seed_list!r}: give one of them")
    if seed_list is not None:
        if len(seed_list) > 12 * MAX_SEEDS:
            raise QdError(f"--seed-list: more than {MAX_SEEDS} seeds")
        try:
            seeds = tuple(int(s) for s in seed_list.split(",") if s.strip())
        except ValueError:
            msg = f"--seed-list: expected comma-separated integers, got {seed_list!r}"
            raise QdError(msg) from None
        if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
            raise QdError(f"--seed-list: need distinct non-negative seeds, got {seed_list!r}")
        if len(seeds) > MAX_SEEDS or max(seeds) > MAX_SEED:
            raise QdError(f"--seed-list: at most {MAX_SEEDS} seeds, each <= {MAX_SEED}")
        return seeds
    n = default if n is None else n
    if not 1 <= n <= MAX_SEEDS:
        raise QdError(f"--seeds: must be 1..{MAX_SEEDS}, got {n}")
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
    modules: tuple[str, ...] | None = None,
    init_weights: Path | None = None,
) -> tuple[Phase, ...]:
    """The phases of a method (docs/runs.md). modules: those pretrained, or finetuned
    alone (finetune_modules); default every module of the config."""
    m = cfg.methods[method]
    modules = cfg.module_names if modules is None else modules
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
    joint = Phase(
        name=method,
        modules=cfg.module_names,
        maps=m.maps,
        episodes_per_map=m.episodes_per_map,
        steps=m.steps,
        alpha=m.alpha,
        epsilon=m.epsilon,
        bias=m.bias,
        eval_map=cfg.evaluation.map,
        init_weights=init_weights,
    )
    if method == "finetune_modules":
        # Some modules alone on the method's map, from pretrained weights; evaluated as
        # the combined agent, the other modules frozen at their pretrained weights and
        # every module laid out as finetune's combined agent is (thesis 8.2, Figure 17).
        trained = tuple(x for x in cfg.module_names if x in modules)
        frozen = tuple(x for x in cfg.module_names if x not in trained)
        return (
            replace(joint, modules=trained, frozen=frozen, eval_bias=cfg.methods["finetune"].bias),
        )
    return (joint,)


def plan_training(
    cfg: Config,
    method: str,
    run_dir: Path,
    seeds: tuple[int, ...],
    *,
    modules: tuple[str, ...] | None = None,
    from_run: Path | None = None,
) -> RunPlan:
    if method not in cfg.methods:
        raise QdError(f"unknown method {method!r} (known: {', '.join(cfg.methods)})")
    modules = cfg.module_names if modules is None else modules
    unknown = [m for m in modules if m not in cfg.modules]
    if unknown:
        known = ", ".join(cfg.module_names)
        raise QdError(f"unknown module {unknown[0]!r} (configured: {known})")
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
    meta: dict[str, object] = {"modules": list(modules)}
    if from_run is not None:
        meta["from"] = str(Path(from_run).resolve())
    return RunPlan(run_dir, method, cfg, tuple(tasks), meta)


def plan_evaluation(
    cfg: Config,
    run_dir: Path,
    weights: dict[int, Path],
    map_cfg: MapConfig,
    episodes: int,
    epsilon: float,
    *,
    source: Path,
    record_dir: Path | None = None,
) -> RunPlan:
    """An evaluation run: seed k plays `episodes` frozen-weights episodes of the weights
    file `weights[k]` on `map_cfg`. Every file is checked (present, intact, compatible
    with the config) before the plan is returned. source: the run folder or file the
    weights came from (for run.toml)."""
    tasks = tuple(
        EvalTask(
            run_dir=run_dir,
            run=run_dir.name,
            seed=seed,
            config=cfg,
            weights=path,
            map=map_cfg,
            episodes=episodes,
            epsilon=epsilon,
            record_dir=record_dir,
        )
        for seed, path in weights.items()
    )
    for task in tasks:
        check_eval_task(task)
    meta = {
        "weights": str(source),
        "map": map_cfg.name,
        "episodes": episodes,
        "epsilon": epsilon,
        "score": {k: v for k, v in asdict(map_cfg.score).items() if v},  # the rule played by
    }
    return RunPlan(run_dir, "evaluate", cfg, tasks, meta)


def check_plan(plan: RunPlan) -> None:
    """Refuse, before anything is written, what would stop a seed at its start: a map
    whose WAD is missing or is no WAD with its map, a --record path that is a file,
    starting weights without a module the run trains (or trained with another feature
    grid), or an arbitrator the registry lacks. (What only an engine can find, a map it
    crashes on, stops the run's first seconds: execute.py then removes the new run.)"""
    cfg = plan.config
    arbitrators.rules(cfg.agent.arbitrator)
    maps: dict[str, MapConfig] = {}
    for task in plan.tasks:
        if isinstance(task, EvalTask):
            maps[task.map.name] = task.map
            record = task.record_dir
            if record is not None and record.exists() and not record.is_dir():
                raise QdError(f"--record {record}: exists and is not a folder")
            continue
        for phase in task.phases:
            for name in (*phase.maps, phase.eval_map):
                maps[name] = cfg.maps[name]
            if phase.init_weights is not None:
                file = load_weights(phase.init_weights)
                for m in phase.modules:
                    check_compatible(file, phase.init_weights, cfg.game.actions, cfg.modules[m])
    for m in maps.values():
        wad = resolve_wad(m)
        if not wad.is_file():
            raise QdError(f"map {m.name!r}: no such WAD {wad}")
        check_map_lump(wad, m.lump)  # a file that is no WAD (`wad = "/etc/passwd"`)


def finished_seeds(run_dir: Path) -> tuple[int, ...]:
    """The seeds with a weights.npz (folders seed=<k>, k a whole number; others ignored)."""
    found = (p.parent.name.split("=", 1)[1] for p in Path(run_dir).glob("seed=*/weights.npz"))
    return tuple(sorted(int(k) for k in found if k.isdigit() and k.isascii()))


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
