"""What a run is made of: phases, seed tasks and evaluation tasks (one task = one seed).

A seed task is a sequence of phases. `qd train`, `rotate` and `finetune` have one
phase; `qd pretrain --module all` has one phase per module (each a single-module agent
on its own map), run back to back in the same seed so that seed k's pretrained weights
for every module land in one `seed=<k>/weights.npz` for `finetune --from`.
Tasks are plain frozen data (picklable), so any backend can ship them to a worker.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from qdcli.config import Config, MapConfig, Schedule


@dataclass(frozen=True)
class Phase:
    """One stretch of training of one agent."""

    name: str  # the module pretrained, else the method
    modules: tuple[str, ...]
    maps: tuple[str, ...]  # one map, or the rotation sequence
    episodes_per_map: int  # rotation period (0: single map)
    steps: int
    alpha: Schedule
    epsilon: Schedule
    bias: bool
    eval_map: str
    init_weights: Path | None = None  # start from these (finetune); None: init_weight
    # finetune_modules: modules that only play in evaluation, with their init_weights,
    # beside the trained ones (the combined agent), each laid out with `eval_bias`.
    frozen: tuple[str, ...] = ()
    eval_bias: bool | None = None  # None: the phase's bias


@dataclass(frozen=True)
class SeedTask:
    """Everything a worker needs to run one seed; picklable."""

    run_dir: Path
    run: str
    method: str
    seed: int
    config: Config
    phases: tuple[Phase, ...]
    eval_every: int
    eval_episodes: int
    eval_epsilon: float
    core: int | None = None
    eval_workers: int = 0  # spare worker processes for its evaluations (eval_pool.py)


@dataclass(frozen=True)
class EvalTask:
    """Frozen weights from a file, `episodes` episodes on one map (`qd evaluate`)."""

    run_dir: Path
    run: str
    seed: int
    config: Config
    weights: Path
    map: MapConfig
    episodes: int
    epsilon: float
    core: int | None = None
    record_dir: Path | None = None


Task = SeedTask | EvalTask


def total_steps(task: SeedTask) -> int:
    return sum(p.steps for p in task.phases)


def task_work(task: Task) -> int:
    """What a task's progress counts to: learning steps, or evaluation episodes."""
    return total_steps(task) if isinstance(task, SeedTask) else task.episodes


def eval_episodes_total(task: SeedTask) -> int:
    """Evaluation episodes a seed task plays, every phase's evaluations together."""
    every = task.eval_every
    return sum(evals_due(p.steps, p.steps, every) for p in task.phases) * task.eval_episodes


def evals_due(phase_steps: int, step: int, every: int) -> int:
    """How many evaluations of a phase of `phase_steps` steps should have run by `step`:
    one before training, one per `every` steps, and one at the end of the phase (unless
    one just ran there). every <= 0: only the first and the last."""
    if every <= 0:
        return 1 + (step >= phase_steps)
    n = 1 + step // every
    if step >= phase_steps and phase_steps % every:
        n += 1
    return n


def map_for_episode(phase: Phase, episode_in_phase: int) -> str:
    """Rotation: `episodes_per_map` episodes on each map in turn, cycling."""
    if phase.episodes_per_map <= 0 or len(phase.maps) == 1:
        return phase.maps[0]
    return phase.maps[(episode_in_phase // phase.episodes_per_map) % len(phase.maps)]


def with_core(task: SeedTask, core: int | None) -> SeedTask:
    return replace(task, core=core)
