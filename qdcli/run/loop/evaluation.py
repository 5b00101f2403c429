"""Frozen-weights evaluation: the episodes of one evaluation point and their log rows.

Training's periodic evaluations (seed_loop) and `qd evaluate` (`run_evaluation`: the
combined agent of a weights file, N episodes on one map) both play through
`evaluate_agent`, so both write the same evals rows from the same episode seeds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from qdcli.agent.build import weights_file_agent
from qdcli.agent.modular_agent import ModularAgent
from qdcli.agent.modules import FeatureEncoder, Module
from qdcli.run.folder.logs import EVALS, log_path, make_seed_dir, write_log
from qdcli.run.loop.compiled_steps import CompiledSteps
from qdcli.run.loop.episode import play_episode
from qdcli.run.loop.progress import Progress, ProgressFn
from qdcli.run.loop.tasks import EvalTask
from qdcli.world.session import GameSession, episode_seed

SessionFactory = Callable[..., GameSession]  # GameSession.from_config's signature


@dataclass(frozen=True)
class EvalPoint:
    """Which evaluation the rows belong to: the key columns of an evals row."""

    run: str
    method: str
    seed: int
    phase: str
    eval_index: int
    train_step: int


def eval_rng(seed: int, phase_index: int, eval_index: int) -> np.random.Generator:
    """The generator of one evaluation point (ε draws, ties): a pure function of where
    it is, so a resumed run evaluates exactly as an uninterrupted one."""
    return np.random.default_rng([seed, phase_index, eval_index, 0xE7A1])


def evaluate_agent(
    session: Callable[[], GameSession],
    modules: list[Module],
    agent: ModularAgent,
    point: EvalPoint,
    *,
    episodes: int,
    epsilon: float,
    rng: np.random.Generator,
    record_dir: Path | None = None,
    on_episode: Callable[[int, dict], None] | None = None,
) -> list[dict]:
    """Play `episodes` frozen-weights episodes; returns their evals rows.

    The engine seeds depend only on (seed, episode index): every evaluation point plays
    the same episodes, so curves compare like with like. session: opens (or returns the
    open) session of the evaluation map, called only when there is an episode to play.
    record_dir: each episode's demo and trace land there (`qd evaluate --record`).
    """
    rows = []
    encoder = FeatureEncoder(modules)
    steps: CompiledSteps | None = None  # frozen, drawing from rng: one per session
    for i in range(episodes):
        game = session()
        if steps is None or steps.session is not game:
            steps = CompiledSteps(game, modules, agent, encoder, learn=False, rng=rng)
        record = None
        if record_dir is not None:
            record_dir.mkdir(parents=True, exist_ok=True)
            record = record_dir / f"seed{point.seed}-ep{i}.lmp"
        result = play_episode(
            game,
            modules,
            agent,
            seed=episode_seed(point.seed, "eval", i),
            epsilon=epsilon,
            rng=rng,
            record=record,
            steps=steps,
        )
        rows.append(
            {
                "run": point.run,
                "method": point.method,
                "seed": point.seed,
                "phase": point.phase,
                "eval_index": point.eval_index,
                "train_step": point.train_step,
                "eval_episode": i,
                **result,
            }
        )
        if on_episode is not None:
            on_episode(i, result)
    return rows


def run_evaluation(
    task: EvalTask,
    progress: ProgressFn | None = None,
    *,
    session_factory: SessionFactory = GameSession.from_config,
) -> None:
    """Evaluate the combined agent of a weights file; writes seed=<k>/evals.parquet."""
    progress = progress or (lambda p: None)
    cfg = task.config
    out = log_path(task.run_dir, task.seed, EVALS)
    if out.exists():
        progress(Progress(task.seed, "evaluate", task.episodes, task.episodes, 0, done=True))
        return
    modules, agent = weights_file_agent(cfg, task.weights, task.seed)
    point = EvalPoint(task.run, "evaluate", task.seed, "evaluate", 0, 0)

    def report(i: int, result: dict) -> None:
        progress(
            Progress(task.seed, "evaluate", i + 1, task.episodes, i + 1, last_score=result["score"])
        )

    with session_factory(cfg, task.map, core=task.core) as session:
        progress(Progress(task.seed, "evaluate", 0, task.episodes, 0))
        rows = evaluate_agent(
            lambda: session,
            modules,
            agent,
            point,
            episodes=task.episodes,
            epsilon=task.epsilon,
            rng=eval_rng(task.seed, 0, 0),
            record_dir=task.record_dir,
            on_episode=report,
        )
    make_seed_dir(task.run_dir, task.seed)
    write_log(out, rows, EVALS)
    progress(
        Progress(
            task.seed,
            "evaluate",
            task.episodes,
            task.episodes,
            task.episodes,
            last_eval=float(np.mean([r["score"] for r in rows])),
            done=True,
        )
    )


def check_eval_task(task: EvalTask) -> None:
    """Refuse a missing, corrupt or incompatible weights file before anything runs."""
    weights_file_agent(task.config, task.weights, task.seed)
