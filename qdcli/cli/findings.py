"""`qd findings RESULTS_DIR [--out DIR] [--readme README.md]`: parse, call
qdcli.analysis.findings, print."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def findings(
    results: Annotated[
        Path,
        typer.Argument(
            help="A grid's results folder (e.g. results/medium: its runs), or a findings "
            "folder written before (its data/ tables, e.g. results/example/findings).",
            show_default=False,
        ),
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Folder for findings.md, findings.csv and data/ (default: RESULTS/findings, "
            "or RESULTS itself for a findings folder).",
        ),
    ] = None,
    readme: Annotated[
        Path | None,
        typer.Option(
            "--readme",
            help="Also replace the table between <!-- findings:begin --> and "
            "<!-- findings:end --> in this file (README.md).",
        ),
    ] = None,
) -> None:
    """The thesis's findings F1-F9 from a grid's runs, each with a verdict by one rule.

    Reproduced when the 95% CI across seeds of the finding's statistic lies entirely on
    the thesis's side, contradicted when entirely on the other side, else inconclusive.
    """
    from qdcli.analysis import findings as fd

    if readme is not None:
        fd.check_readme(readme)  # a README without the markers is refused before any work
    data, stored = fd.load(results)
    found, notes = fd.compute(data)
    target = out if out is not None else (results if stored else results / "findings")
    files = fd.write_report(found, data, notes, target, with_data=not stored)
    typer.echo(f"qd findings: {results}")
    typer.echo(fd.render_text(found, notes), nl=False)
    typer.echo(f"wrote {', '.join(str(f) for f in files)}")
    if readme is not None:
        fd.update_readme(readme, found, data)
        typer.echo(f"updated the findings table in {readme}")


def register(app: typer.Typer) -> None:
    app.command("findings")(findings)
