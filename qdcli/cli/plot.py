"""`qd plot` and `qd summary`: parse options, call qdcli.analysis, print."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from qdcli.errors import QdError

RunsArg = Annotated[
    list[Path] | None, typer.Argument(help="Run directories (results/<run>).", show_default=False)
]


def plot(
    runs: RunsArg = None,
    out: Annotated[Path, typer.Option("--out", help="Folder for figures and data.")] = Path(
        "figures"
    ),
    formats: Annotated[
        str, typer.Option("--format", help="Image formats, comma-separated: png,svg,pdf.")
    ] = "png,svg",
    points: Annotated[
        int, typer.Option("--points", help="Points of a training curve's common step grid.")
    ] = 100,
    ci: Annotated[
        str,
        typer.Option(
            "--ci", help="Confidence interval across seeds: t (Student) or bootstrap (percentile)."
        ),
    ] = "t",
    seed: Annotated[int, typer.Option("--seed", help="Random state of the bootstrap.")] = 0,
    maximum: Annotated[
        str,
        typer.Option(
            "--max",
            help="Figure 16's maximum: episode (the best episode across seeds, the "
            "thesis's) or seed (the best seed's mean).",
        ),
    ] = "episode",
    spread: Annotated[
        str,
        typer.Option(
            "--spread",
            help="Figures 8/10/12/14's min/max lines: episode (the lowest and highest "
            "episode across seeds, the thesis's) or seed (the min/max of the seeds' means).",
        ),
    ] = "episode",
    weights: Annotated[
        Path | None,
        typer.Option("--weights", help="Draw a weights file's module weights (Figure 18)."),
    ] = None,
    module: Annotated[
        str | None, typer.Option("--module", help="With --weights: only this module.")
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config", help="With --weights: grid shapes from this config, not the run's."
        ),
    ] = None,
) -> None:
    """Draw the thesis's figures from runs, or a weights file's module grids.

    Training curves, rotation and pretrain panels, the validation comparison; each
    figure's data is written beside it as Parquet and CSV.
    """
    from qdcli.analysis import curve_figures, drawn, weight_figures

    fmts = drawn.parse_formats(formats)
    if weights is None and (module is not None or config is not None):
        raise QdError("--module and --config only apply with --weights FILE")
    results = []
    if weights is not None:
        results.append(
            weight_figures.plot_weights(weights, out, fmts, module=module, config=config)
        )
    if runs or weights is None:
        options = curve_figures.Options(
            points=points, ci=ci, seed=seed, maximum=maximum, spread=spread
        )
        results.append(curve_figures.plot_runs(runs or [], out, fmts, options))
    for res in results:
        for note in res.notes:
            typer.echo(f"note: {note}", err=True)
    files = [f for res in results for f in res.files]
    typer.echo(f"wrote {len(files)} files:")
    for f in files:
        typer.echo(f"  {f}")


def summary(
    runs: RunsArg = None,
    fmt: Annotated[
        str, typer.Option("--format", help="table (rich), csv or markdown (to stdout).")
    ] = "table",
    ci: Annotated[
        str,
        typer.Option(
            "--ci", help="CI of the final mean across seeds: t (Student) or bootstrap (percentile)."
        ),
    ] = "t",
    seed: Annotated[int, typer.Option("--seed", help="Random state of the bootstrap.")] = 0,
    versus: Annotated[
        str | None,
        typer.Option(
            "--against",
            help="Only each run's final mean and its P(> this run), e.g. --against thesis "
            "(markdown or csv; a run's name as the tables label it).",
        ),
    ] = None,
    figure: Annotated[
        Path | None,
        typer.Option(
            "--plot",
            help="With --against: also draw it into this folder (against-<run>.png and "
            ".svg, its numbers as .csv and .parquet).",
        ),
    ] = None,
) -> None:
    """Final evaluation per run (mean, IQM, CIs), and P(improvement) between runs.

    Also the best seed and each module's obey rate late in training.
    """
    from qdcli.analysis import summary as sm

    if fmt not in sm.FORMATS:
        raise QdError(f"--format: expected one of {', '.join(sm.FORMATS)}, got {fmt!r}")
    rows, pairs = sm.summarize(runs or [], ci=ci, seed=seed)
    if figure is not None and versus is None:
        raise QdError("--plot: draws the --against table; give --against RUN too")
    if versus is not None:
        table = sm.against(rows, pairs, versus)
        typer.echo(sm.render_against(table, versus, fmt="csv" if fmt == "csv" else "markdown"),
                   nl=False)  # fmt: skip
        if figure is not None:
            from qdcli.analysis.drawn import write_drawn

            where = rows.loc[rows["label"] == versus, "eval_map"]
            eval_map = where.iloc[0] if len(where) else "its map"
            drawn = sm.against_figure(table, versus, eval_map)
            files = write_drawn([drawn], figure, ("png", "svg"))
            typer.echo(f"wrote {len(files)} files: {', '.join(str(f) for f in files)}")
        return
    if fmt == "csv":
        typer.echo(sm.render_csv(rows, pairs), nl=False)
    elif fmt == "markdown":
        typer.echo(sm.render_markdown(rows, pairs), nl=False)
    else:
        from rich.console import Console

        console = Console(markup=False)
        for table in sm.render_tables(rows, pairs):
            console.print(table)


def register(app: typer.Typer) -> None:
    app.command("plot")(plot)
    app.command("summary")(summary)
