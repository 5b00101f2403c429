"""`qd bench`: the engine against the learning loop, and scaling across cores."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from qdcli.cli.options import set_option
from qdcli.config import DEFAULT_CONFIG
from qdcli.errors import QdError

_BenchSets = set_option("Change one config value, as `qd train --set` does. Repeatable.")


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
    modules: Annotated[
        str | None,
        typer.Option(
            "--modules",
            help="The agent's modules, comma-separated (default: every module of the config).",
        ),
    ] = None,
    sets: _BenchSets = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Measure engine vs. learning-loop speed, and scaling over pinned workers.

    Steps/s of a bare engine loop, the session with features and rewards, and the
    training loop on one pinned core; with --workers 1,2,... the training loop's
    aggregate steps/s and efficiency over that many pinned worker processes.
    """
    from qdcli.config import load_config, override, parse_set
    from qdcli.run.planning.grid import only_modules

    cfg = load_config(config)
    if sets:
        cfg = override(cfg, parse_set(sets), origin="--set")
    if modules is not None:
        names = tuple(n.strip() for n in modules.split(",") if n.strip())
        unknown = [n for n in names if n not in cfg.modules]
        if unknown or not names:
            known = ", ".join(cfg.module_names)
            raise QdError(f"--modules: unknown module {unknown[0]!r} (known: {known})"
                          if unknown else "--modules: name at least one module")  # fmt: skip
        cfg = only_modules(cfg, names)
    from qdcli.run.bench.bench import measure_eval_offload, parse_workers, run_bench, run_scaling

    if map_name not in cfg.maps:
        raise QdError(f"--map: unknown map {map_name!r} (known: {', '.join(cfg.maps)})")
    if steps < 100:
        raise QdError(f"--steps: must be >= 100, got {steps}")
    counts = parse_workers(workers) if workers is not None else None
    result = run_bench(cfg, map_name, steps)
    if counts is not None:
        result["scaling"] = run_scaling(cfg, map_name, steps, counts)
        if counts[-1] >= 2:  # an eval-heavy seed, evaluations inline vs one spare worker
            # twice the steps, 10 episodes every half: enough evaluation that a spare
            # worker has something to take off the critical path, past its start-up
            result["eval_offload"] = measure_eval_offload(cfg, 2 * steps, steps // 2, 10)
    if as_json:
        typer.echo(json.dumps(result))
        return
    t = Table(title=f"qd bench on {map_name}, {steps} steps, one pinned core")
    t.add_column("measurement")
    t.add_column("value", justify="right")
    for k, v in result.items():
        if k not in ("scaling", "eval_offload"):
            t.add_row(k, str(v))
    console = Console(markup=False)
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
    app.command("bench")(bench)
