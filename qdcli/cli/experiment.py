"""`qd experiment run | status FILE.toml` (a whole grid) and `qd bench [--workers 1,2]`.

Only parsing and printing: the grid logic is in qdcli.run.planning.grid, its runs go through
cli/launch.py like a single command's, figures and tables come from qdcli.analysis.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from qdcli.atomic import write_bytes
from qdcli.cli.options import Options, resume_command, shared_options
from qdcli.config import load_config
from qdcli.errors import QdError

if TYPE_CHECKING:  # the library is imported where a command runs: `qd -h` stays fast
    from qdcli.run.planning.grid import Grid
    from qdcli.run.planning.plan import RunPlan

experiment_app = typer.Typer(
    no_args_is_help=True, help="Run a whole experiment grid (the experiment section of a config)."
)

FileArg = Annotated[
    str,
    typer.Argument(
        help="Experiment config with an [experiment] section: a .toml path or a shipped name "
        "(thesis, quick)."
    ),
]
GridEpisodesOpt = Annotated[
    int | None, typer.Option("--episodes", help="Episodes per seed of the evaluate runs.")
]
GRID_OPTIONS = (
    "seeds", "steps", "eval_every", "eval_episodes", "checkpoint_every", "results", "sets",
)  # fmt: skip
"""The shared options that change a grid's runs (status takes them too, to find them)."""


def _grid(file: str, opts: Options, episodes: int | None) -> Grid:
    opts.check()
    if episodes is not None and episodes < 1:
        raise QdError(f"--episodes: must be >= 1, got {episodes}")
    load_config(file)  # a wrong file is said before the heavy imports (numba, pandas)
    from qdcli.run.planning.grid import Overrides, plan_grid

    return plan_grid(
        Path(file),
        opts.results,
        Overrides(
            opts.seeds,
            opts.steps,
            opts.eval_every,
            opts.eval_episodes,
            episodes,
            opts.checkpoint_every,
            opts.set_changes(),
        ),
    )


def _plan_rows(grid: Grid) -> list:
    from qdcli.cli.launch import PlanRow
    from qdcli.run.planning.grid import grid_status

    rows = []
    for st in grid_status(grid):
        state = st.state
        if state == "partial":
            state = f"partial {st.count('done')}/{len(st.seeds)}"
        rows.append(
            PlanRow(st.run.name, st.run.method, st.run.cost, st.run.depends_on or "", state)
        )
    return rows


@experiment_app.command("run")
@shared_options(*GRID_OPTIONS, "workers", "resume", "backend", "address", "dry_run", "measure")
def run(
    file: FileArg,
    episodes: GridEpisodesOpt = None,
    plot: Annotated[
        bool,
        typer.Option(
            "--plot/--no-plot",
            help="qd plot, qd summary and (if its runs test any) qd findings at the end.",
        ),
    ] = True,
    *,
    opts: Options,
) -> None:
    """Run a whole grid: the plan, every incomplete run in order, figures, summary.

    Pretrain runs come before the finetune and evaluate runs that start from them;
    complete runs are skipped.
    """
    grid = _grid(file, opts, episodes)
    from qdcli.cli.launch import print_plan, run_with_display, say_measuring
    from qdcli.run.bench.speed import training_speed
    from qdcli.run.planning.grid import run_grid
    from qdcli.run.workers.backends import check_backend

    check_backend(opts.backend, opts.address)
    workers = opts.worker_count()
    print_plan(
        f"experiment {grid.experiment.name}: {grid.source} -> {grid.root}",
        _plan_rows(grid),
        workers=workers,
        speed=training_speed(grid.runs[0].config, remeasure=opts.measure, say=say_measuring),
        eval_episode_steps=grid.experiment.eval_episode_steps,
        backend=opts.backend,
    )
    if opts.dry_run:
        typer.echo("dry run: nothing written")
        return
    hint = resume_command(["qd", *sys.argv[1:]], name=None, results=opts.results)

    def run_one(plan: RunPlan, resume_run: bool) -> None:
        run_with_display(
            plan,
            resume=resume_run,
            workers=workers,
            backend=opts.backend,
            address=opts.address,
            resume_hint=hint,
            title=f"{grid.experiment.name}/{plan.run_dir.name}",
            eval_cost=grid.experiment.eval_episode_steps,
        )

    run_grid(grid, run_one, resume=opts.resume, echo=typer.echo)
    typer.echo(f"experiment {grid.experiment.name}: every run complete in {grid.root}")
    if plot:
        try:
            _plot_and_summarize(grid)
        except QdError as err:
            raise QdError(
                f"every run is complete, but qd plot/summary/findings failed: {err}"
            ) from None
        except Exception as err:  # the runs are safe; say so in one line
            raise QdError(
                "every run is complete, but qd plot/summary/findings failed: "
                f"{type(err).__name__}: {err}".splitlines()[0]
            ) from None


def _plot_and_summarize(grid: Grid) -> None:
    from rich.console import Console

    from qdcli.analysis import curve_figures
    from qdcli.analysis import summary as sm
    from qdcli.run.planning.grid import grid_run_dirs

    dirs = grid_run_dirs(grid)
    out = grid.root / "figures"
    res = curve_figures.plot_runs(dirs, out, ("png", "svg"), curve_figures.Options())
    for note in res.notes:
        typer.echo(f"note: {note}", err=True)
    typer.echo(f"wrote {len(res.files)} figure files to {out}")
    rows, pairs = sm.summarize(dirs)
    write_bytes(grid.root / "summary.csv", sm.render_csv(rows, pairs).encode())
    write_bytes(grid.root / "summary.md", sm.render_markdown(rows, pairs).encode())
    console = Console(markup=False)
    for table in sm.render_tables(rows, pairs):
        console.print(table)
    typer.echo(f"summary in {grid.root / 'summary.csv'} and summary.md")
    _findings(dirs, grid.root / "findings")


def _findings(dirs: list[Path], out: Path) -> None:
    """The thesis's findings, for a grid whose runs test at least one of them."""
    from qdcli.analysis import findings as fd

    data = fd.collect(dirs, str(out.parent))
    found, notes = fd.compute(data)
    if not fd.declares_findings(found):
        return
    fd.write_report(found, data, notes, out, with_data=True)
    typer.echo(fd.render_text(found, notes), nl=False)
    typer.echo(f"findings in {out / 'findings.md'} and findings.csv")


@experiment_app.command("status")
@shared_options(*GRID_OPTIONS)
def status(file: FileArg, episodes: GridEpisodesOpt = None, *, opts: Options) -> None:
    """Per run of the grid: seeds done, running (a checkpoint, not finished), missing;
    steps done and the latest evaluation, from what the seeds have flushed.
    Give the same overrides as to `qd experiment run`."""
    from qdcli.cli.display import fitted_table
    from qdcli.cli.launch import console
    from qdcli.run.planning.grid import grid_status, latest_evaluation

    grid = _grid(file, opts, episodes)
    header = ["run", "method", "state", "done", "running", "missing", "steps", "eval"]
    cells = []
    for st in grid_status(grid):
        r = st.run
        steps_txt = (
            ""
            if r.method == "evaluate"
            else (f"{st.steps_done:,}/{r.steps_per_seed * len(r.seeds):,}")
        )
        latest = latest_evaluation(r.run_dir, list(r.seeds))
        cells.append([
            r.name,
            r.method,
            st.state + (f": {st.conflict}" if st.conflict else ""),
            str(st.count("done")),
            str(st.count("running")),
            str(st.count("missing")),
            steps_txt,
            "" if latest is None else f"{latest[0]:.1f}",
        ])  # fmt: skip
    title = f"experiment {grid.experiment.name} in {grid.root}"
    t = fitted_table(title, header, cells, text={"run", "method", "state"})
    console().print(t)
    typer.echo(
        "eval: the mean score of the seeds' latest evaluations, as flushed to their logs "
        "(live curves: tensorboard --logdir " + str(grid.root) + ")"
    )


def register(app: typer.Typer) -> None:
    app.add_typer(experiment_app, name="experiment")
