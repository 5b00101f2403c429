"""`qd experiment run | status FILE.toml` (a whole grid) and `qd bench [--workers 1,2]`.

Only parsing and printing: grids are planned in qdcli.run.grid and each run executed
as every command's (cli.train._execute), figures and tables come from qdcli.analysis.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from qdcli.cli.train import AddressOpt, BackendOpt, ResultsOpt, ResumeOpt, WorkersOpt, _execute
from qdcli.config import DEFAULT_CONFIG, Config
from qdcli.errors import QdError
from qdcli.run.backends import available_cores, check_backend
from qdcli.run.grid import (
    Grid,
    Overrides,
    estimate_s,
    grid_run_dirs,
    grid_status,
    plan_grid,
    run_grid,
)
from qdcli.run.plan import RunPlan

experiment_app = typer.Typer(
    no_args_is_help=True, help="Run a whole experiment grid (the experiment section of a config)."
)

FileArg = Annotated[Path, typer.Argument(help="Experiment config with an experiment grid section.")]
GridSeedsOpt = Annotated[int | None, typer.Option("--seeds", help="Seeds per run (all runs).")]
GridStepsOpt = Annotated[
    int | None,
    typer.Option("--steps", help="Learning steps of every training run (per module: pretrain)."),
]
GridEvalEveryOpt = Annotated[
    int | None, typer.Option("--eval-every", help="Steps between evaluations.")
]
GridEvalEpisodesOpt = Annotated[
    int | None, typer.Option("--eval-episodes", help="Episodes per evaluation.")
]
GridEpisodesOpt = Annotated[
    int | None, typer.Option("--episodes", help="Episodes per seed of the evaluate runs.")
]
GridCkptOpt = Annotated[
    int | None, typer.Option("--checkpoint-every", help="Steps between checkpoints.")
]


def _grid(file, results, seeds, steps, eval_every, eval_episodes, episodes, ckpt) -> Grid:
    return plan_grid(
        file,
        results,
        Overrides(seeds, steps, eval_every, eval_episodes, episodes, ckpt),
    )


def _fmt_s(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _print_plan(grid: Grid, workers: int, steps_per_s: float, backend: str, measured: bool):
    exp = grid.experiment
    statuses = grid_status(grid)
    cores = len(available_cores())
    t = Table(title=f"experiment {exp.name}: {grid.source} -> {grid.root}")
    for col in ("run", "method", "after", "seeds", "steps/seed", "eval eps", "state", "est."):
        t.add_column(col, justify="left" if col in ("run", "method", "after", "state") else "right")
    total = 0.0
    for st in statuses:
        r = st.run
        est = estimate_s(r, workers, steps_per_s, exp.eval_episode_steps)
        if st.state == "done":
            est = 0.0
        total += est
        state = st.state
        if state == "partial":
            state = f"partial {st.count('done')}/{len(st.seeds)}"
        t.add_row(
            r.name,
            r.method,
            r.depends_on or "",
            str(len(r.seeds)),
            f"{r.steps_per_seed:,}",
            f"{r.eval_episodes_per_seed:,}",
            state,
            _fmt_s(est) if est else "",
        )
    _console().print(t)
    source = "measured now" if measured else "[experiment] steps_per_s"
    typer.echo(
        f"backend {backend}, {workers} parallel seeds, {cores} cores available here; "
        f"{steps_per_s:,.0f} steps/s per worker ({source}), "
        f"{exp.eval_episode_steps} steps per evaluation episode assumed: "
        f"estimated {_fmt_s(total)}"
    )


def _console() -> Console:
    """Wide enough for a grid's table when printing to a file or pipe (rich: 80)."""
    console = Console()
    return console if console.is_terminal else Console(width=120)


def _measure(cfg: Config) -> float:
    from qdcli.run.bench import bench_training

    return bench_training(cfg, "deathmatch_practice", 1000, available_cores()[0])


@experiment_app.command("run")
def run(
    file: FileArg,
    backend: BackendOpt = "local",
    address: AddressOpt = None,
    resume: ResumeOpt = False,
    workers: WorkersOpt = None,
    results: ResultsOpt = Path("results"),
    seeds: GridSeedsOpt = None,
    steps: GridStepsOpt = None,
    eval_every: GridEvalEveryOpt = None,
    eval_episodes: GridEvalEpisodesOpt = None,
    episodes: GridEpisodesOpt = None,
    checkpoint_every: GridCkptOpt = None,
    measure: Annotated[
        bool,
        typer.Option("--measure", help="Measure steps/s now (1000 steps) for the estimate."),
    ] = False,
    plot: Annotated[
        bool, typer.Option("--plot/--no-plot", help="qd plot and qd summary at the end.")
    ] = True,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print the plan and stop.")] = False,
) -> None:
    """Run a whole grid: the plan, every incomplete run in order, figures, summary.

    Pretrain runs come before the finetune and evaluate runs that start from them;
    complete runs are skipped.
    """
    check_backend(backend, address)
    if workers is not None and workers < 1:
        raise QdError(f"--workers: must be >= 1, got {workers}")
    grid = _grid(file, results, seeds, steps, eval_every, eval_episodes, episodes, checkpoint_every)
    cores = len(available_cores())
    n_workers = workers or cores
    steps_per_s = _measure(grid.runs[0].config) if measure else grid.experiment.steps_per_s
    _print_plan(grid, n_workers, steps_per_s, backend, measure)
    if dry_run:
        return

    def execute(plan: RunPlan, resume_run: bool) -> None:
        title = f"{grid.experiment.name}/{plan.run_dir.name}"
        _execute(plan, workers, resume_run, backend, address, title=title)

    run_grid(grid, execute, resume=resume, echo=typer.echo)
    typer.echo(f"experiment {grid.experiment.name}: every run complete in {grid.root}")
    if plot:
        try:
            _plot_and_summarize(grid)
        except QdError as err:
            raise QdError(f"every run is complete, but qd plot/summary failed: {err}") from None
        except Exception as err:  # the runs are safe; say so in one line
            raise QdError(
                "every run is complete, but qd plot/summary failed: "
                f"{type(err).__name__}: {err}".splitlines()[0]
            ) from None


def _plot_and_summarize(grid: Grid) -> None:
    from qdcli.analysis import curve_figures
    from qdcli.analysis import summary as sm

    dirs = grid_run_dirs(grid)
    out = grid.root / "figures"
    res = curve_figures.plot_runs(dirs, out, ("png", "svg"), curve_figures.Options())
    for note in res.notes:
        typer.echo(f"note: {note}", err=True)
    typer.echo(f"wrote {len(res.files)} figure files to {out}")
    rows, pairs = sm.summarize(dirs)
    (grid.root / "summary.csv").write_text(sm.render_csv(rows, pairs))
    (grid.root / "summary.md").write_text(sm.render_markdown(rows, pairs))
    console = Console()
    for table in sm.render_tables(rows, pairs):
        console.print(table)
    typer.echo(f"summary in {grid.root / 'summary.csv'} and summary.md")


@experiment_app.command("status")
def status(
    file: FileArg,
    results: ResultsOpt = Path("results"),
    seeds: GridSeedsOpt = None,
    steps: GridStepsOpt = None,
    eval_every: GridEvalEveryOpt = None,
    eval_episodes: GridEvalEpisodesOpt = None,
    episodes: GridEpisodesOpt = None,
    checkpoint_every: GridCkptOpt = None,
) -> None:
    """Per run of the grid: seeds done, running (a checkpoint, not finished), missing.
    Give the same overrides as to `qd experiment run`."""
    grid = _grid(file, results, seeds, steps, eval_every, eval_episodes, episodes, checkpoint_every)
    t = Table(title=f"experiment {grid.experiment.name} in {grid.root}")
    for col in ("run", "method", "state", "done", "running", "missing", "steps"):
        t.add_column(col, justify="left" if col in ("run", "method", "state") else "right")
    for st in grid_status(grid):
        r = st.run
        steps_txt = (
            ""
            if r.method == "evaluate"
            else (f"{st.steps_done:,}/{r.steps_per_seed * len(r.seeds):,}")
        )
        t.add_row(
            r.name,
            r.method,
            st.state + (f": {st.conflict}" if st.conflict else ""),
            str(st.count("done")),
            str(st.count("running")),
            str(st.count("missing")),
            steps_txt,
        )
    _console().print(t)


def bench(
    config: Annotated[
        str, typer.Option("--config", help="Experiment config: a path or a shipped name.")
    ] = DEFAULT_CONFIG,
    map_name: Annotated[str, typer.Option("--map", help="Map to measure on.")] = (
        "deathmatch_practice"
    ),
    steps: Annotated[int, typer.Option("--steps", help="Learning steps per measurement.")] = 3000,
    workers: Annotated[
        str | None,
        typer.Option(
            "--workers",
            help="Also measure scaling: aggregate training steps/s of 1,2,... pinned workers.",
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Measure engine vs. learning-loop speed, and scaling over pinned workers.

    Steps/s of a bare engine loop, the session with features and rewards, and the
    training loop on one pinned core; with --workers 1,2,... the training loop's
    aggregate steps/s and efficiency over that many pinned worker processes.
    """
    from qdcli.config import load_config
    from qdcli.run.bench import measure_eval_offload, parse_workers, run_bench, run_scaling

    cfg = load_config(config)
    if map_name not in cfg.maps:
        raise QdError(f"--map: unknown map {map_name!r} (known: {', '.join(cfg.maps)})")
    if steps < 100:
        raise QdError(f"--steps: must be >= 100, got {steps}")
    counts = parse_workers(workers) if workers is not None else None
    result = run_bench(cfg, map_name, steps)
    if counts is not None:
        result["scaling"] = run_scaling(cfg, map_name, steps, counts)
        if counts[-1] >= 2:  # an eval-heavy seed, evaluations inline vs one spare worker
            result["eval_offload"] = measure_eval_offload(cfg, steps, steps // 4, 5)
    if as_json:
        typer.echo(json.dumps(result))
        return
    t = Table(title=f"qd bench on {map_name}, {steps} steps, one pinned core")
    t.add_column("measurement")
    t.add_column("value", justify="right")
    for k, v in result.items():
        if k not in ("scaling", "eval_offload"):
            t.add_row(k, str(v))
    console = Console()
    console.print(t)
    if counts is not None:
        s = Table(title=f"training loop scaling, {steps} steps per worker, one core each")
        for col in ("workers", "steps/s (all)", "per worker", "efficiency"):
            s.add_column(col, justify="right")
        for row in result["scaling"]:
            s.add_row(
                str(row["workers"]),
                f"{row['steps_per_s']:,.0f}",
                f"{row['steps_per_s'] / row['workers']:,.0f}",
                f"{row['efficiency']:.3f}",
            )
        console.print(s)
    if "eval_offload" in result:
        e = result["eval_offload"]
        console.print(
            f"eval-heavy seed ({e['steps']} steps, {e['eval_episodes']} evaluation episodes "
            f"every {e['eval_every']}): inline {e['inline_s']} s, evaluations on a spare "
            f"worker {e['spare_workers_s']} s (x{e['speedup']})"
        )


def register(app: typer.Typer) -> None:
    app.add_typer(experiment_app, name="experiment")
    app.command("bench")(bench)
