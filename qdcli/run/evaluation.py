"""`qd evaluate`: frozen weights from a file, N episodes on one map, one seed's evals log."""

from __future__ import annotations

import numpy as np

from qdcli.agent.modules import Module, build_modules
from qdcli.agent.qdecomposition import QDecompositionAgent
from qdcli.agent.weights import load_init_weights, load_weights
from qdcli.config import MODULE_NAMES, Config, DistanceGrid
from qdcli.errors import QdError
from qdcli.run.episode import play_episode
from qdcli.run.logs import EVALS, log_path, write_log
from qdcli.run.progress import Progress, ProgressFn
from qdcli.run.tasks import EvalTask
from qdcli.world.session import GameSession, RaySpec, episode_seed


def run_evaluation(task: EvalTask, progress: ProgressFn | None = None) -> None:
    """Evaluate the combined agent of a weights file; writes seed=<k>/evals.parquet.

    A pretrain run's weights are converted exactly as `finetune` converts them (each
    module's bias column dropped when the finetune method has no bias), so the
    "pretrained only" line is the finetune runs' starting point.
    """
    progress = progress or (lambda p: None)
    cfg = task.config
    out = log_path(task.run_dir, task.seed, EVALS)
    if out.exists():
        progress(Progress(task.seed, "evaluate", task.episodes, task.episodes, 0, done=True))
        return
    bias = cfg.methods["finetune"].bias
    file_modules = tuple(m for m in MODULE_NAMES if m in load_weights(task.weights).modules)
    modules = build_modules(cfg.modules, file_modules, cfg.game.fov, bias)
    agent = frozen_agent(cfg, modules, load_init_weights(task.weights, cfg, modules), task.seed)
    rng = np.random.default_rng([task.seed, 0, 0, 0xE7A1])
    attack = cfg.game.actions.index("ATTACK")
    rays = cfg.modules["exploration"].grid
    rows = []
    with GameSession(
        task.map,
        cfg.game,
        core=task.core,
        rays=RaySpec.from_grid(rays) if isinstance(rays, DistanceGrid) else None,
    ) as session:
        for i in range(task.episodes):
            record = None
            if task.record_dir is not None:
                task.record_dir.mkdir(parents=True, exist_ok=True)
                record = task.record_dir / f"seed{task.seed}-ep{i}.lmp"
            result = play_episode(
                session,
                modules,
                agent,
                attack,
                seed=episode_seed(task.seed, "eval", i),
                epsilon=task.epsilon,
                rng=rng,
                record=record,
            )
            rows.append(
                {
                    "run": task.run,
                    "method": "evaluate",
                    "seed": task.seed,
                    "phase": "evaluate",
                    "eval_index": 0,
                    "train_step": 0,
                    "eval_episode": i,
                    **result,
                }
            )
            progress(
                Progress(
                    task.seed, "evaluate", i + 1, task.episodes, i + 1, last_score=result["score"]
                )
            )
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


def frozen_agent(
    cfg: Config, modules: list[Module], weights: list[np.ndarray], seed: int
) -> QDecompositionAgent:
    """An agent of `modules` holding `weights` (in the modules' layouts), for frozen play."""
    agent = QDecompositionAgent(
        [m.name for m in modules],
        [m.n_features for m in modules],
        len(cfg.game.actions),
        gamma=cfg.agent.gamma,
        init_weight=cfg.agent.init_weight,
        bias_index=[m.layout.bias_index for m in modules],
        rng=np.random.default_rng([seed, 0xE7A1]),
        arbitrator=cfg.agent.arbitrator,
    )
    for m, w in zip(modules, weights, strict=True):
        agent.set_weights(m.name, w)
    return agent


def check_eval_task(task: EvalTask) -> None:
    """Refuse a missing, corrupt or incompatible weights file before anything runs."""
    cfg = task.config
    file = load_weights(task.weights)
    if not file.modules:
        raise QdError(f"{task.weights}: holds no module weights")
    modules = build_modules(
        cfg.modules,
        tuple(m for m in MODULE_NAMES if m in file.modules),
        cfg.game.fov,
        cfg.methods["finetune"].bias,
    )
    load_init_weights(task.weights, cfg, modules)
