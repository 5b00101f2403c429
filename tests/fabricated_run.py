"""A finished tiny pretrain run fabricated without the engine, through the formats' own
writers: run.toml (as a grid run, so `qd experiment status` calls it done), each seed's
logs, weights.npz and final checkpoint, exactly as the seed loop leaves them.

The values are made up (weights from a seeded generator, scores 0..n); the layout, the
counters and the cross-file invariants are the real ones, which resume_check.py and
`experiment status` verify. The engine suite's fuzz part mutates a real run instead.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from qdcli.agent.build import write_final_weights
from qdcli.agent.modules import build_modules
from qdcli.run.folder.checkpoint import Checkpoint, checkpoint_path, save_checkpoint
from qdcli.run.folder.lock import release_run_lock
from qdcli.run.folder.logs import EPISODES, EVALS, log_path, make_seed_dir, write_log
from qdcli.run.loop.tasks import evals_due
from qdcli.run.planning.grid import Overrides, plan_grid, run_plan
from qdcli.run.planning.run_dir import prepare_run_dir

REPO = Path(__file__).resolve().parent.parent
QUICK = REPO / "experiments" / "quick.toml"
BUDGET = ("--seeds", "2", "--steps", "100", "--eval-every", "0", "--eval-episodes", "1")
OVERRIDES = Overrides(seeds=2, steps=100, eval_every=0, eval_episodes=1, episodes=1)
EPISODES_PER_PHASE = 2


def write_grid(folder: Path) -> Path:
    """grid.toml: a pretrain run "pre", a finetune run "ft" from it, an evaluate run "ev"
    of its weights (quick.toml's config)."""
    grid = folder / "grid.toml"
    grid.write_text(
        f'base = "{QUICK}"\n[experiment]\nname = "g"\n'
        '[[experiment.runs]]\nname = "pre"\nmethod = "pretrain"\n'
        '[[experiment.runs]]\nname = "ft"\nmethod = "finetune"\nfrom = "pre"\n'
        '[[experiment.runs]]\nname = "ev"\nmethod = "evaluate"\nweights = "pre"\n'
        'map = "validation"\nepisodes = 1\n'
    )
    return grid


def fabricate(folder: Path) -> tuple[Path, Path, Path]:
    """(grid.toml, results folder, the finished pretrain run's folder) under `folder`."""
    grid_file = write_grid(folder)
    results = folder / "results"
    grid = plan_grid(grid_file, results, OVERRIDES)
    pre = next(r for r in grid.runs if r.name == "pre")
    plan = run_plan(grid, pre)
    prepare_run_dir(plan, resume=False, argv=["qd", "experiment", "run", str(grid_file)])
    release_run_lock(plan.run_dir)
    cfg = plan.config
    n_actions = len(cfg.game.actions)
    for task in plan.tasks:
        rng = np.random.default_rng(task.seed)
        finished, bias, episodes, evals = {}, {}, [], []
        for phase in task.phases:
            for m in build_modules(cfg.modules, phase.modules, cfg.game.fov, phase.bias):
                finished[m.name] = rng.normal(size=(n_actions, m.n_features))
                bias[m.name] = phase.bias
            per = phase.steps // EPISODES_PER_PHASE
            for i in range(EPISODES_PER_PHASE):
                episodes.append(dict(
                    run=task.run, method=task.method, seed=task.seed, phase=phase.name,
                    episode=len(episodes), map=phase.maps[0], step_start=i * per,
                    step_end=(i + 1) * per, steps=per, score=float(i), reward=0.5,
                    epsilon=0.1, alpha=0.01, end_reason="death", wall_s=0.1,
                    **{f"reward_{m}": 0.5 for m in phase.modules},
                    **{f"obey_{m}": 1.0 for m in phase.modules},
                ))  # fmt: skip
            for k in range(evals_due(phase.steps, phase.steps, task.eval_every)):
                evals.append(dict(
                    run=task.run, method=task.method, seed=task.seed, phase=phase.name,
                    eval_index=k, train_step=k * phase.steps, eval_episode=0,
                    map=phase.eval_map, score=float(k + task.seed), kills=0, steps=per,
                    end_reason="death", wall_s=0.1,
                ))  # fmt: skip
        folder_k = make_seed_dir(task.run_dir, task.seed)
        modules = list(finished)
        write_log(log_path(task.run_dir, task.seed, EPISODES), episodes, EPISODES, modules)
        write_log(log_path(task.run_dir, task.seed, EVALS), evals, EVALS)
        write_final_weights(folder_k / "weights.npz", cfg, finished, bias, {}, joint_run=False)
        save_checkpoint(
            checkpoint_path(folder_k),
            Checkpoint(
                phase_index=len(task.phases), phase_step=0,
                total_step=sum(p.steps for p in task.phases), episode=len(episodes),
                eval_index=0, agent=None, finished=finished, done=True,
                n_episode_rows=len(episodes), n_eval_rows=len(evals),
            ),
        )  # fmt: skip
        (folder_k / "events.log").write_text("2026-01-01 00:00:00 started on host\n")
    return grid_file, results, plan.run_dir
