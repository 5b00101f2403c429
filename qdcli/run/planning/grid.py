"""Experiment grids: every run of an `[experiment]` section, planned, checked and run.

A grid (config.ExperimentConfig) names runs: pretrain, train, rotate, finetune and
finetune_rotate runs (the last two `from` a pretrain run of the grid) and evaluate runs
(the frozen `weights` of a grid run, e.g. the pretrained-only line). `plan_grid` turns
the file plus command-line overrides into `GridRun`s in dependency order, each with its
own resolved Config and folder `results/<experiment>/<run>/`; `grid_status` reads what
is on disk (per seed: done, running = a checkpoint but unfinished, or missing);
`run_grid` runs what is not complete, in order, each run a `RunPlan` executed as the
single-run commands execute theirs (same run directories, run.toml and checks).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

from qdcli.config import Config, ExperimentConfig, ExperimentRun, load_config, override
from qdcli.errors import QdError
from qdcli.run.folder.logs import EVALS, log_path, read_log, seed_dir
from qdcli.run.folder.run_toml import has_run_toml, read_run_toml, stored_form
from qdcli.run.loop.tasks import evals_due
from qdcli.run.planning.plan import (
    PlanCost,
    RunPlan,
    budget_overrides,
    episodes_per_seed,
    method_phases,
    plan_evaluation,
    plan_training,
)
from qdcli.run.planning.run_dir import first_difference, seed_progress

SEED_STATES = ("done", "running", "missing")


@dataclass(frozen=True)
class Overrides:
    """Command-line changes applied to every run of the grid (None: the file's)."""

    seeds: int | None = None
    steps: int | None = None  # training runs; per module for pretrain
    eval_every: int | None = None
    eval_episodes: int | None = None
    episodes: int | None = None  # evaluate runs
    checkpoint_every: int | None = None
    config: dict[str, object] = field(default_factory=dict)  # --set: changes to the file's


@dataclass(frozen=True)
class GridRun:
    spec: ExperimentRun
    run_dir: Path
    config: Config  # this run's resolved config (what its run.toml holds)
    seeds: tuple[int, ...]
    depends_on: str | None  # the grid run it starts from (finetune) or plays (evaluate)
    steps_per_seed: int  # learning steps per seed, all phases (0 for evaluate)
    eval_episodes_per_seed: int  # evaluation episodes per seed, all evaluations
    map: str | None = None  # evaluate: the map played
    episodes: int | None = None  # evaluate: episodes per seed

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def cost(self) -> PlanCost:
        return PlanCost(len(self.seeds), self.steps_per_seed, self.eval_episodes_per_seed)

    @property
    def method(self) -> str:
        return self.spec.method


@dataclass(frozen=True)
class Grid:
    source: Path
    experiment: ExperimentConfig
    root: Path  # results/<experiment name>
    runs: tuple[GridRun, ...]  # dependency order


@dataclass(frozen=True)
class RunStatus:
    run: GridRun
    seeds: dict[int, str]  # seed -> one of SEED_STATES
    steps_done: int  # learning steps in the checkpoints (training runs)
    exists: bool  # run.toml is there
    conflict: str | None  # why the folder on disk is not this run (config or method differ)

    def count(self, state: str) -> int:
        return sum(s == state for s in self.seeds.values())

    @property
    def state(self) -> str:
        """missing (no run), done (every seed finished), partial, or conflict."""
        if self.conflict:
            return "conflict"
        if not self.exists:
            return "missing"
        return "done" if self.count("done") == len(self.seeds) else "partial"


# ------------------------------------------------------------------------------ plan


def load_grid_config(path: Path) -> Config:
    cfg = load_config(path)
    if cfg.experiment is None:
        raise QdError(f"{path}: has no [experiment] section (see experiments/thesis.toml)")
    return cfg


def _order(runs: list[ExperimentRun]) -> list[ExperimentRun]:
    """Dependency order, file order within a level (dependencies are validated acyclic:
    only pretrain and training runs can be depended on)."""
    by_name = {r.name: r for r in runs}

    def depth(r: ExperimentRun) -> int:
        dep = r.from_run or r.weights
        return 0 if dep is None else 1 + depth(by_name[dep])

    return sorted(runs, key=depth)


def _with_settings(cfg: Config, spec: ExperimentRun) -> Config:
    """The file's config with the run's own changes: its `set` table, the training map
    of a finetune_modules run, and the agent's modules of a run that names them (the
    config narrowed to those). Applied before the command line's budget options."""
    changes = dict(spec.settings)
    if spec.method == "finetune_modules" and spec.map is not None:
        changes["methods.finetune_modules.maps"] = [spec.map]
    if changes:
        cfg = override(cfg, changes, origin=f"{cfg.source}: run {spec.name!r} set")
    if spec.method not in ("pretrain", "finetune_modules"):
        cfg = only_modules(cfg, spec.modules)
    return cfg


def only_modules(cfg: Config, names: tuple[str, ...]) -> Config:
    """`cfg` with only the modules `names` (their pretraining maps and priorities): a grid
    row whose agent is some of the config's modules, over a pretraining shared with other
    rows."""
    if set(names) == set(cfg.modules):
        return cfg
    priorities = tuple(p for p in cfg.agent.priorities if p.module in names)
    return replace(
        cfg,
        modules={n: m for n, m in cfg.modules.items() if n in names},
        pretrain_maps={n: m for n, m in cfg.pretrain_maps.items() if n in names},
        agent=replace(cfg.agent, priorities=priorities),
    )


def plan_grid(path: Path, results: Path, overrides: Overrides = Overrides()) -> Grid:
    """The grid of `path` (a config with an [experiment] section) as runs to do."""
    o = overrides
    cfg = load_grid_config(path)
    if o.config:
        cfg = override(cfg, o.config, origin="--set")
    exp = cfg.experiment
    assert exp is not None
    for flag, value, lo in (
        ("--seeds", o.seeds, 1),
        ("--steps", o.steps, 0),
        ("--eval-every", o.eval_every, 0),
        ("--eval-episodes", o.eval_episodes, 0),
        ("--episodes", o.episodes, 1),
        ("--checkpoint-every", o.checkpoint_every, 1),
    ):
        if value is not None and value < lo:
            raise QdError(f"{flag}: must be >= {lo}, got {value}")
    root = results / exp.name
    runs = []
    for spec in _order(list(exp.runs)):
        n_seeds = o.seeds or spec.seeds
        steps = o.steps if o.steps is not None else spec.steps
        changes: dict[str, object] = {"seeds": n_seeds} | budget_overrides(
            None if spec.method == "evaluate" else spec.method,
            steps=steps,
            eval_every=o.eval_every,
            eval_episodes=o.eval_episodes,
            checkpoint_every=o.checkpoint_every,
        )
        run_cfg = override(_with_settings(cfg, spec), changes)
        ev = run_cfg.evaluation
        if spec.method == "evaluate":
            episodes = (
                o.episodes
                or spec.episodes
                or episodes_per_seed(ev.pretrained_only_episodes, n_seeds)
            )
            runs.append(
                GridRun(
                    spec,
                    root / spec.name,
                    run_cfg,
                    tuple(range(n_seeds)),
                    spec.weights,
                    0,
                    episodes,
                    map=spec.map or ev.map,
                    episodes=episodes,
                )
            )
            continue
        phases = method_phases(run_cfg, spec.method, spec.modules)
        runs.append(
            GridRun(
                spec,
                root / spec.name,
                run_cfg,
                tuple(range(n_seeds)),
                spec.from_run,
                sum(p.steps for p in phases),
                sum(evals_due(p.steps, p.steps, ev.every) for p in phases) * ev.episodes,
            )
        )
    by_name = {r.name: r for r in runs}
    for r in runs:
        dep = by_name.get(r.depends_on) if r.depends_on else None
        if dep is not None and len(r.seeds) > len(dep.seeds):
            raise QdError(
                f"--seeds: run {r.name!r} would need {len(r.seeds)} seeds of {dep.name!r}, "
                f"which has {len(dep.seeds)}"
            )
    return Grid(Path(path), exp, root, tuple(runs))


# ---------------------------------------------------------------------------- status


def seed_state(run: GridRun, seed: int) -> tuple[str, int]:
    """(done | running | missing, learning steps checkpointed) of one seed on disk."""
    state, steps = seed_progress(run.run_dir, run.method, seed)
    return state, run.steps_per_seed if state == "done" else steps


def _conflict(run: GridRun) -> str | None:
    stored = read_run_toml(run.run_dir)
    if stored.method != run.method:
        return f"holds a {stored.method!r} run, the grid says {run.method!r}"
    if stored.config_differs(run.config):
        found = first_difference(stored.comparable_config, stored_form(run.config))
        return f"made with another config (or --seeds/--steps/...): {found}"
    return None


def run_status(run: GridRun) -> RunStatus:
    exists = has_run_toml(run.run_dir)
    conflict = _conflict(run) if exists else None
    if not exists and run.run_dir.exists() and any(run.run_dir.iterdir()):
        conflict = "exists but has no run.toml"
    seeds, steps = {}, 0
    for s in run.seeds:
        state, done_steps = seed_state(run, s) if exists else ("missing", 0)
        seeds[s] = state
        steps += done_steps
    return RunStatus(run, seeds, steps, exists, conflict)


def grid_status(grid: Grid) -> list[RunStatus]:
    return [run_status(r) for r in grid.runs]


def latest_evaluation(run_dir: Path, seeds: list[int]) -> tuple[float, int] | None:
    """(mean score, seeds) of the seeds' latest evaluations, from the evals logs they
    have flushed (at each checkpoint, and after each evaluation of an inline one); None
    if no seed has one yet."""
    means = []
    for seed in seeds:
        path = log_path(run_dir, seed, EVALS)
        rows = read_log(path, EVALS) if path.is_file() else []
        if not rows:
            continue
        key = (rows[-1].get("phase"), rows[-1].get("eval_index"))  # rows come in order
        scores = [r["score"] for r in rows if (r.get("phase"), r.get("eval_index")) == key]
        means.append(sum(scores) / len(scores))
    return (sum(means) / len(means), len(means)) if means else None


# ------------------------------------------------------------------------------- run


def run_plan(grid: Grid, run: GridRun) -> RunPlan:
    """The RunPlan of one grid run; its dependency must be complete by now."""
    by_name = {r.name: r for r in grid.runs}
    dep = by_name[run.depends_on].run_dir if run.depends_on else None
    if run.method != "evaluate":
        plan = plan_training(
            run.config, run.method, run.run_dir, run.seeds, modules=run.spec.modules, from_run=dep
        )
        return _record_settings(plan, run)
    assert dep is not None and run.map is not None and run.episodes is not None
    cfg = run.config
    weights = {s: seed_dir(dep, s) / "weights.npz" for s in run.seeds}
    for s, path in weights.items():
        if not path.is_file():
            raise QdError(f"{run.name}: {dep} has no finished seed {s} ({path} is missing)")
    plan = plan_evaluation(
        cfg,
        run.run_dir,
        weights,
        cfg.maps[run.map],
        run.episodes,
        cfg.evaluation.epsilon,
        source=dep,
    )
    return _record_settings(plan, run)


def _record_settings(plan: RunPlan, run: GridRun) -> RunPlan:
    """run.toml's [run] table names the run's `set` changes, which label it in figures."""
    if not run.spec.settings:
        return plan
    return replace(plan, meta={**plan.meta, "set": dict(run.spec.settings)})


def check_grid(statuses: list[RunStatus], resume: bool) -> None:
    """Refuse, before anything runs, a folder that is not the grid's run, or a partial
    run without --resume."""
    for st in statuses:
        if st.conflict:
            raise QdError(f"{st.run.run_dir}: {st.conflict}; move it away or use another --results")
        if st.state == "partial" and not resume:
            raise QdError(
                f"{st.run.run_dir}: partial run ({st.count('done')}/{len(st.seeds)} seeds "
                "finished); continue it with --resume"
            )


RunFn = Callable[[RunPlan, bool], None]


def run_grid(grid: Grid, execute: RunFn, *, resume: bool, echo: Callable[[str], None]) -> None:
    """Run every incomplete run of the grid in order. `execute(plan, resume)` runs one
    plan (the CLI passes `execute.execute` with its backend and display). Complete runs
    are skipped, partial ones resumed."""
    statuses = grid_status(grid)
    check_grid(statuses, resume)
    for st in statuses:
        run = st.run
        if st.state == "done":
            echo(f"{run.name}: complete ({len(run.seeds)} seeds), skipped")
            continue
        plan = run_plan(grid, run)
        execute(plan, st.exists)
        after = run_status(run)
        if after.state != "done":  # run_tasks raises on failure; this guards the rest
            raise QdError(f"{run.run_dir}: not complete after running ({after.seeds})")


def grid_run_dirs(grid: Grid) -> list[Path]:
    return [r.run_dir for r in grid.runs]
