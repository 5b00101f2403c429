"""`qd baseline`: a deep-RL agent (stable-baselines3 PPO or DQN) on one of our maps,
written as a qd run folder (qdcli.baselines.sb3)."""

from __future__ import annotations

import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from typing import Annotated

import typer

from qdcli.cli.options import Options, shared_options
from qdcli.errors import QdError


@shared_options(
    "config", "seeds", "seed_list", "steps", "eval_every", "eval_episodes", "workers",
    "name", "results", "resume", "sets",
)  # fmt: skip
def baseline(
    algo: Annotated[str, typer.Option("--algo", help="ppo or dqn (stable-baselines3).")] = "ppo",
    obs: Annotated[
        str, typer.Option("--obs", help="features (the modules' binary features) or rgb.")
    ] = "features",
    map_name: Annotated[
        str | None, typer.Option("--map", help="Training map (default: methods.train's).")
    ] = None,
    *,
    opts: Options,
) -> None:
    """Train a PPO or DQN baseline with qd's budget (methods.train.steps) and evaluation."""
    from qdcli.baselines import sb3  # gymnasium and, inside, torch: only for this command
    from qdcli.run.planning.plan import default_run_name, seeds_from
    from qdcli.run.planning.run_dir import prepare_run_dir

    sb3.check_available()
    cfg = opts.config_for("train")
    if opts.resume and not opts.name:
        raise QdError("--resume needs --name of the run to continue")
    n_workers = opts.worker_count() or 1
    run_dir = opts.results / (opts.name or default_run_name(sb3.METHOD, sb3.agent_name(algo, obs)))
    plan = sb3.plan_baseline(
        cfg, algo, obs, map_name or cfg.methods["train"].maps[0], run_dir,
        seeds_from(opts.seeds, opts.seed_list, cfg.seeds),
    )  # fmt: skip
    prepare_run_dir(plan, resume=opts.resume, argv=["qd", *sys.argv[1:]])
    todo = [t for t in plan.tasks if not sb3.seed_done(t)]
    if n_workers == 1 or len(todo) <= 1:
        for task in todo:
            sb3.run_baseline_seed(task)
            typer.echo(f"seed {task.seed} done")
    else:
        # spawn: each worker imports torch and opens its engines itself.
        pool = ProcessPoolExecutor(min(n_workers, len(todo)), mp_context=get_context("spawn"))
        with pool:
            for task, _ in zip(todo, pool.map(sb3.run_baseline_seed, todo), strict=True):
                typer.echo(f"seed {task.seed} done")
    typer.echo(f"run {run_dir} complete: {len(plan.tasks)} seeds")


def register(app: typer.Typer) -> None:
    app.command("baseline")(baseline)
