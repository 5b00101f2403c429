"""`qd pretrain | train | rotate | finetune | evaluate`: parse options, plan, run, print."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated

import typer

from qdcli.cli.display import RunDisplay
from qdcli.config import DEFAULT_CONFIG as CONFIG_NAME
from qdcli.config import (
    MAP_NAMES,
    MODULE_NAMES,
    Config,
    load_config,
    override,
    parse_score_rule,
)
from qdcli.errors import QdError
from qdcli.run.backends import check_backend
from qdcli.run.execute import execute
from qdcli.run.logs import read_run
from qdcli.run.plan import (
    RunPlan,
    budget_overrides,
    custom_map,
    default_run_name,
    episodes_per_seed,
    finished_seeds,
    plan_evaluation,
    plan_training,
    seeds_from,
)
from qdcli.run.run_toml import read_run_toml

ConfigOpt = Annotated[Path, typer.Option("--config", help="Experiment config (TOML).")]
SeedsOpt = Annotated[
    int | None, typer.Option("--seeds", help="Run seeds 0..N-1 (default: the config's seeds).")
]
SeedListOpt = Annotated[str | None, typer.Option("--seed-list", help="Exact seeds, e.g. 3,7.")]
StepsOpt = Annotated[
    int | None,
    typer.Option("--steps", help="Learning steps per seed (per module when pretraining)."),
]
EvalEveryOpt = Annotated[
    int | None, typer.Option("--eval-every", help="Steps between evaluations.")
]
EvalEpisodesOpt = Annotated[
    int | None, typer.Option("--eval-episodes", help="Episodes per evaluation.")
]
WorkersOpt = Annotated[
    int | None, typer.Option("--workers", help="Parallel seeds (default: the number of cores).")
]
NameOpt = Annotated[str | None, typer.Option("--name", help="Run name (default: method and time).")]
ResultsOpt = Annotated[Path, typer.Option("--results", help="Folder holding run folders.")]
CkptOpt = Annotated[
    int | None,
    typer.Option("--checkpoint-every", help="Steps between checkpoints (default: the config's)."),
]
BackendOpt = Annotated[
    str,
    typer.Option(
        "--backend", help="Where seeds run: local (worker processes) or ray (a Ray cluster)."
    ),
]
AddressOpt = Annotated[
    str | None,
    typer.Option(
        "--address",
        help="With --backend ray: an existing cluster (e.g. ray://head:10001 or auto); "
        "default: a local Ray instance sized to this machine.",
    ),
]
ResumeOpt = Annotated[
    bool,
    typer.Option(
        "--resume", help="Continue an interrupted run: unfinished seeds from their checkpoints."
    ),
]

DEFAULT_CONFIG = Path(CONFIG_NAME)


@dataclass(frozen=True)
class _Common:
    """The options every training command shares (built from the command's locals())."""

    config: Path
    seeds: int | None
    seed_list: str | None
    steps: int | None
    eval_every: int | None
    eval_episodes: int | None
    workers: int | None
    name: str | None
    results: Path
    resume: bool
    checkpoint_every: int | None
    backend: str = "local"
    address: str | None = None


def _config(path: Path, method: str | None, opts: _Common | None = None) -> Config:
    cfg = load_config(path)
    if opts is None:
        return cfg
    changes = budget_overrides(
        method,
        steps=opts.steps,
        eval_every=opts.eval_every,
        eval_episodes=opts.eval_episodes,
        checkpoint_every=opts.checkpoint_every,
    )
    return override(cfg, changes) if changes else cfg


def _workers(n: int | None) -> int:
    if n is not None and n < 1:
        raise QdError(f"--workers: must be >= 1, got {n}")
    return n or len(os.sched_getaffinity(0))


def _parallel(workers: int | None, backend: str, address: str | None) -> int | None:
    """Checks --workers, --backend and --address (before anything is written); the
    worker count to use (ray without --workers: as many as the cluster schedules)."""
    check_backend(backend, address)
    if backend == "ray" and workers is None:
        return None
    return _workers(workers)


def _execute(
    plan: RunPlan,
    workers: int | None,
    resume: bool,
    backend: str = "local",
    address: str | None = None,
    title: str | None = None,
) -> None:
    """Every command's run: `execute.execute` with a live display."""
    n_workers = _parallel(workers, backend, address)
    argv = ["qd", *sys.argv[1:]]
    with RunDisplay(title or plan.run_dir.name, plan.seeds, plan.work) as display:
        execute(
            plan,
            display,
            resume=resume,
            argv=argv,
            workers=n_workers,
            backend=backend,
            address=address,
        )
    typer.echo(f"run {plan.run_dir} complete: {len(plan.seeds)} seeds")


def _train(
    method: str,
    opts: _Common,
    *,
    modules: tuple[str, ...] = MODULE_NAMES,
    from_run: Path | None = None,
    name_suffix: str = "",
) -> None:
    cfg = _config(opts.config, method, opts)
    if opts.resume and not opts.name:
        raise QdError("--resume needs --name of the run to continue")
    run_dir = opts.results / (opts.name or default_run_name(method, name_suffix))
    seeds = seeds_from(opts.seeds, opts.seed_list, cfg.seeds)
    plan = plan_training(cfg, method, run_dir, seeds, modules=modules, from_run=from_run)
    _execute(plan, opts.workers, opts.resume, opts.backend, opts.address)


def pretrain(
    module: Annotated[
        str, typer.Option("--module", help="ammo, health, armor, shooting, exploration, or all.")
    ] = "all",
    config: ConfigOpt = DEFAULT_CONFIG,
    seeds: SeedsOpt = None,
    seed_list: SeedListOpt = None,
    steps: StepsOpt = None,
    eval_every: EvalEveryOpt = None,
    eval_episodes: EvalEpisodesOpt = None,
    workers: WorkersOpt = None,
    name: NameOpt = None,
    results: ResultsOpt = Path("results"),
    resume: ResumeOpt = False,
    checkpoint_every: CkptOpt = None,
    backend: BackendOpt = "local",
    address: AddressOpt = None,
) -> None:
    """Pretrain single-module agents, each on its own map (bias feature on)."""
    if module != "all" and module not in MODULE_NAMES:
        raise QdError(
            f"--module: unknown module {module!r} (known: {', '.join(MODULE_NAMES)}, all)"
        )
    opts = {k: v for k, v in locals().items() if k != "module"}
    modules = MODULE_NAMES if module == "all" else (module,)
    _train("pretrain", _Common(**opts), modules=modules, name_suffix=module)


def train(
    config: ConfigOpt = DEFAULT_CONFIG,
    seeds: SeedsOpt = None,
    seed_list: SeedListOpt = None,
    steps: StepsOpt = None,
    eval_every: EvalEveryOpt = None,
    eval_episodes: EvalEpisodesOpt = None,
    workers: WorkersOpt = None,
    name: NameOpt = None,
    results: ResultsOpt = Path("results"),
    resume: ResumeOpt = False,
    checkpoint_every: CkptOpt = None,
    backend: BackendOpt = "local",
    address: AddressOpt = None,
) -> None:
    """Train the five-module agent from scratch on deathmatch_practice."""
    _train("train", _Common(**locals()))


def rotate(
    config: ConfigOpt = DEFAULT_CONFIG,
    seeds: SeedsOpt = None,
    seed_list: SeedListOpt = None,
    steps: StepsOpt = None,
    eval_every: EvalEveryOpt = None,
    eval_episodes: EvalEpisodesOpt = None,
    workers: WorkersOpt = None,
    name: NameOpt = None,
    results: ResultsOpt = Path("results"),
    resume: ResumeOpt = False,
    checkpoint_every: CkptOpt = None,
    backend: BackendOpt = "local",
    address: AddressOpt = None,
) -> None:
    """Train the five-module agent with task rotation (10 episodes per map, cycling)."""
    _train("rotate", _Common(**locals()))


def finetune(
    from_run: Annotated[
        Path, typer.Option("--from", help="A pretrain run folder; seed k starts from its seed k.")
    ],
    rotation: Annotated[
        bool, typer.Option("--rotate", help="Finetune with task rotation.")
    ] = False,
    config: ConfigOpt = DEFAULT_CONFIG,
    seeds: SeedsOpt = None,
    seed_list: SeedListOpt = None,
    steps: StepsOpt = None,
    eval_every: EvalEveryOpt = None,
    eval_episodes: EvalEpisodesOpt = None,
    workers: WorkersOpt = None,
    name: NameOpt = None,
    results: ResultsOpt = Path("results"),
    resume: ResumeOpt = False,
    checkpoint_every: CkptOpt = None,
    backend: BackendOpt = "local",
    address: AddressOpt = None,
) -> None:
    """Finetune pretrained modules together on the full task (or with rotation)."""
    _check_pretrain_run(from_run)
    opts = {k: v for k, v in locals().items() if k not in ("from_run", "rotation")}
    method = "finetune_rotate" if rotation else "finetune"
    _train(method, _Common(**opts), from_run=from_run)


def _check_pretrain_run(run_dir: Path) -> None:
    method = read_run_toml(run_dir).method
    if method != "pretrain":
        raise QdError(f"--from {run_dir}: not a pretrain run (method {method!r})")


def evaluate(
    weights: Annotated[
        Path,
        typer.Option(
            "--weights", help="A run folder (each seed's weights) or one weights.npz file."
        ),
    ],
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
    config: ConfigOpt = DEFAULT_CONFIG,
    seeds: SeedsOpt = None,
    seed_list: SeedListOpt = None,
    workers: WorkersOpt = None,
    name: NameOpt = None,
    results: ResultsOpt = Path("results"),
    record: Annotated[
        Path | None,
        typer.Option(
            "--record",
            help="Save each episode in this folder as an engine demo (.lmp) with its step "
            "trace, and as an MP4 with an overlay when the video extra is installed.",
        ),
    ] = None,
    backend: BackendOpt = "local",
    address: AddressOpt = None,
) -> None:
    """Evaluate frozen weights (e.g. `--weights results/<pretrain run>` = pretrained only)."""
    cfg = load_config(config)
    if map_name in cfg.maps:
        map_cfg = cfg.maps[map_name]
    elif map_name.endswith((".wad", ".WAD")) or Path(map_name).exists():
        map_cfg = custom_map(Path(map_name), lump, cfg.maps[cfg.evaluation.map])
    else:
        raise QdError(
            f"--map: unknown map {map_name!r} (known: {', '.join(MAP_NAMES)}, or a .wad path)"
        )
    if score is not None:  # the rule is kept in run.toml's [run] table (plan meta)
        map_cfg = replace(map_cfg, score=parse_score_rule(score))
    if episodes is not None and episodes < 1:
        raise QdError(f"--episodes: must be >= 1, got {episodes}")
    eps = cfg.evaluation.epsilon if epsilon is None else epsilon
    if not 0.0 <= eps <= 1.0:
        raise QdError(f"--epsilon: must be in [0, 1], got {eps}")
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
        files = {s: weights / f"seed={s}" / "weights.npz" for s in chosen}
    elif weights.is_file():
        files = {s: weights for s in seeds_from(seeds, seed_list, 1)}
    else:
        raise QdError(f"--weights {weights}: no such run folder or weights file")
    # Default: the config's pretrained-only episodes in total, split over the seeds.
    total = cfg.evaluation.pretrained_only_episodes
    n = episodes_per_seed(total, len(files)) if episodes is None else episodes
    run_dir = results / (name or default_run_name("evaluate", map_cfg.name))
    # Checks every weights file and option before creating anything on disk.
    plan = plan_evaluation(cfg, run_dir, files, map_cfg, n, eps, source=weights, record_dir=record)
    _execute(plan, workers, False, backend, address)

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
    from qdcli.run.trace import default_trace_path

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
