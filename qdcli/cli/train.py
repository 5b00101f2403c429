"""`qd pretrain | train | rotate | finetune | evaluate`: parse options, plan, print the
plan, run (cli/launch.py). The shared options are declared once, in cli/options.py."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from qdcli.cli.options import TRAINING, Options, resume_command, shared_options
from qdcli.errors import QdError

if TYPE_CHECKING:  # the library is imported where a command runs: `qd -h` stays fast
    from qdcli.config import Config
    from qdcli.run.planning.plan import RunPlan


def _eval_episode_steps(cfg: Config) -> int:
    """The evaluation episode length the estimate assumes (the config's [experiment])."""
    return cfg.experiment.eval_episode_steps if cfg.experiment else 500


def _plan_and_run(plan: RunPlan, opts: Options) -> bool:
    """Print the plan; unless --dry-run, run it. Returns whether it ran."""
    from qdcli.cli.launch import PlanRow, check, print_plan, run_with_display, say_measuring
    from qdcli.run.bench.speed import training_speed
    from qdcli.run.planning.plan import plan_cost
    from qdcli.run.planning.run_dir import resume_state
    from qdcli.run.workers.backends import check_backend

    cfg = plan.config
    check_backend(opts.backend, opts.address)
    check(plan, resume=opts.resume, hold=not opts.dry_run)
    workers = opts.worker_count()
    state = resume_state(plan) if opts.resume else "new"
    print_plan(
        f"{plan.method}: {plan.run_dir}",
        [PlanRow(plan.run_dir.name, plan.method, plan_cost(plan), state=state)],
        workers=workers,
        speed=training_speed(cfg, remeasure=opts.measure, say=say_measuring),
        eval_episode_steps=_eval_episode_steps(cfg),
        backend=opts.backend,
    )
    if opts.dry_run:
        typer.echo("dry run: nothing written")
        return False
    if state == "done":
        typer.echo(f"run {plan.run_dir} is complete: every seed is done, nothing to resume")
        return True
    hint = resume_command(["qd", *sys.argv[1:]], name=plan.run_dir.name, results=opts.results)
    run_with_display(
        plan,
        resume=opts.resume,
        workers=workers,
        backend=opts.backend,
        address=opts.address,
        resume_hint=hint,
        eval_cost=_eval_episode_steps(cfg),
    )
    return True


def _train(
    method: str,
    opts: Options,
    *,
    modules: tuple[str, ...] | None = None,
    from_run: Path | None = None,
    name_suffix: str = "",
) -> None:
    cfg = opts.config_for(method)  # a wrong config is said before the heavy imports
    from qdcli.run.planning.plan import default_run_name, plan_training, seeds_from

    if opts.resume and not opts.name:
        raise QdError("--resume needs --name of the run to continue")
    run_dir = opts.results / (opts.name or default_run_name(method, name_suffix))
    seeds = seeds_from(opts.seeds, opts.seed_list, cfg.seeds)
    plan = plan_training(cfg, method, run_dir, seeds, modules=modules, from_run=from_run)
    _plan_and_run(plan, opts)


@shared_options(*TRAINING)
def pretrain(
    module: Annotated[
        str,
        typer.Option(
            "--module",
            help="A module of the config (thesis: ammo, health, armor, shooting, "
            "exploration), or all.",
        ),
    ] = "all",
    *,
    opts: Options,
) -> None:
    """Pretrain single-module agents, each on its own map (bias feature on)."""
    names = opts.config_for("pretrain").module_names
    if module != "all" and module not in names:
        raise QdError(f"--module: unknown module {module!r} (known: {', '.join(names)}, all)")
    _train("pretrain", opts, modules=None if module == "all" else (module,), name_suffix=module)


@shared_options(*TRAINING)
def train(*, opts: Options) -> None:
    """Train the config's modules together from scratch on deathmatch_practice."""
    _train("train", opts)


@shared_options(*TRAINING)
def rotate(*, opts: Options) -> None:
    """Train the config's modules with task rotation (10 episodes per map, cycling)."""
    _train("rotate", opts)


@shared_options(*TRAINING)
def finetune(
    from_run: Annotated[
        Path, typer.Option("--from", help="A pretrain run folder; seed k starts from its seed k.")
    ],
    rotation: Annotated[
        bool, typer.Option("--rotate", help="Finetune with task rotation.")
    ] = False,
    *,
    opts: Options,
) -> None:
    """Finetune pretrained modules together on the full task (or with rotation)."""
    _check_pretrain_run(from_run)
    method = "finetune_rotate" if rotation else "finetune"
    _train(method, opts, from_run=from_run)


def _check_pretrain_run(run_dir: Path) -> None:
    from qdcli.run.folder.run_toml import read_run_toml

    method = read_run_toml(run_dir).method
    if method != "pretrain":
        raise QdError(f"--from {run_dir}: not a pretrain run (method {method!r})")


@shared_options(
    "config", "seeds", "seed_list", "workers", "name", "results", "resume", "backend",
    "address", "sets", "dry_run", "measure",
)  # fmt: skip
def evaluate(
    weights: Annotated[
        Path | None,
        typer.Option(
            "--weights",
            help="A run folder (each seed's weights) or one weights.npz file (default: the "
            "newest complete pretrain run under --results: the pretrained-only agent).",
            show_default=False,
        ),
    ] = None,
    map_name: Annotated[
        str, typer.Option("--map", help="Map name or a WAD file path.")
    ] = "validation",
    lump: Annotated[str, typer.Option("--lump", help="Map lump inside a WAD file.")] = "MAP01",
    score: Annotated[
        str | None,
        typer.Option(
            "--score",
            help="The episode score, as TERM=WEIGHT pairs of items, kills, shots, "
            "exploration and survival (points per second alive), e.g. kills=100,survival=1 "
            "(default: the map's rule; 100 per kill on a WAD file).",
        ),
    ] = None,
    episodes: Annotated[
        int | None,
        typer.Option(
            "--episodes",
            help="Episodes per seed (default: the config's pretrained-only episodes, "
            "in total across the seeds).",
        ),
    ] = None,
    epsilon: Annotated[
        float | None,
        typer.Option("--epsilon", help="Exploration during evaluation (default: the config's)."),
    ] = None,
    record: Annotated[
        Path | None,
        typer.Option(
            "--record",
            help="Save each episode in this folder as an engine demo (.lmp) with its step "
            "trace, and as an MP4 with an overlay when the video extra is installed.",
        ),
    ] = None,
    *,
    opts: Options,
) -> None:
    """Evaluate frozen weights (e.g. `--weights results/<pretrain run>` = pretrained only)."""
    from qdcli.run.folder.logs import read_run
    from qdcli.run.planning.evaluate_plan import EvaluateRequest, plan_evaluate

    cfg = opts.config_for(None)
    if opts.resume and not opts.name:
        raise QdError("--resume needs --name of the run to continue")
    request = EvaluateRequest(
        weights=weights, map_name=map_name, lump=lump, score=score, episodes=episodes,
        epsilon=epsilon, seeds=opts.seeds, seed_list=opts.seed_list, name=opts.name,
        record=record,
    )  # fmt: skip
    plan, found = plan_evaluate(cfg, opts.results, request)
    if found:
        typer.echo(found)
    map_cfg, run_dir = plan.tasks[0].map, plan.run_dir
    n, files = plan.tasks[0].episodes, plan.tasks
    if not _plan_and_run(plan, opts):
        return
    df = read_run(run_dir, "evals", columns=["seed", "score"])
    per_seed = df.groupby("seed")["score"].mean()
    typer.echo(
        f"{run_dir}: {map_cfg.name}, {n} episodes x {len(files)} seeds: "
        f"mean score {per_seed.mean():.1f} (per-seed means {per_seed.min():.1f}.."
        f"{per_seed.max():.1f})"
    )
    if record is not None:
        _render_recordings(record)


def _render_recordings(folder: Path) -> None:
    """Each recorded demo as an MP4 beside it (qd replay does the same one at a time)."""
    from qdcli.analysis import video
    from qdcli.run.loop.trace import default_trace_path

    demos = sorted(folder.glob("*.lmp"))
    try:
        video.require_video_extra(folder / "x.mp4")
    except QdError:
        typer.echo(
            f"{len(demos)} demos in {folder}; MP4s need the video extra "
            "(pip install 'qdcli[video]'), then: qd replay DEMO"
        )
        return
    for demo in demos:
        video.render_video(demo, demo.with_suffix(".mp4"), trace=default_trace_path(demo))
    typer.echo(f"{len(demos)} demos with traces and MP4s in {folder}")


def register(app: typer.Typer) -> None:
    for fn in (pretrain, train, rotate, finetune, evaluate):
        app.command(fn.__name__)(fn)
