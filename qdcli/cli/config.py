"""`qd config ...` commands: show the resolved experiment configuration."""

from __future__ import annotations

import sys
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

from qdcli.config import (
    DEFAULT_CONFIG,
    Config,
    DistanceGrid,
    MethodConfig,
    ModuleConfig,
    Schedule,
    ScoreRule,
    dump_config,
    load_config,
)
from qdcli.errors import QdError

config_app = typer.Typer(no_args_is_help=True, help="Inspect experiment configurations.")

TICS_PER_SECOND = 35


def _num(value: float | int) -> str:
    """Integers with thousands separators, floats in their shortest form."""
    if isinstance(value, int):
        return f"{value:,}"
    return f"{value:g}"


def _schedule(s: Schedule) -> str:
    return f"{_num(s.start)} → {_num(s.end)} over {_num(s.steps)}"


def _grid(module: ModuleConfig, fov: float) -> tuple[str, str, int]:
    """(what it sees, grid shape, number of grid features) for one module."""
    g = module.grid
    if isinstance(g, DistanceGrid):
        shape = f"{g.rays} rays × {g.bins} bins to {_num(g.max_dist)}, row {_num(g.row)}"
        return "depth rays", shape, g.rays * g.bins
    shape = f"{g.n_dist} dist × {g.n_angle} angle to {_num(g.max_r)}, ±{_num(fov / 2)}°"
    return ", ".join(g.kinds), shape, g.n_dist * g.n_angle


def _ignore(module: ModuleConfig) -> str:
    rules = [
        f"{r.variable} {r.op} {_num(r.threshold)}: {', '.join(r.kinds) or 'all'}"
        for r in module.ignore
    ]
    return "; ".join(rules) or "—"


def _reward(module: ModuleConfig) -> str:
    r = module.reward
    parts = []
    for event, weight in r.events.items():  # a weight per step event (qdcli/step_events.py)
        parts.append(f"{'+' if weight >= 0 else '−'}{_num(abs(weight))}/{event}")
    if r.circle_radius:
        parts.append(f"Δdist/{_num(r.circle_scale)} (circle r={_num(r.circle_radius)})")
    if r.bump_penalty:
        parts.append(f"−{_num(r.bump_penalty)}/step if a ray < {_num(r.bump_threshold)}")
    if r.living:
        parts.append(f"−{_num(r.living)}/step")
    return ", ".join(parts) or "—"


def _score(score: ScoreRule) -> str:
    terms = [
        f"{_num(weight)}×{name}"
        for name, weight in vars(score).items()
        if weight  # zero weights add nothing
    ]
    return " + ".join(terms).replace("+ -", "− ") or "0"


def _kv_table(title: str, rows: dict[str, str]) -> Table:
    table = Table(title=title, title_justify="left", show_header=False)
    table.add_column("key", style="bold")
    table.add_column("value")
    for key, value in rows.items():
        table.add_row(key, value)
    return table


def _modules_table(cfg: Config, names: tuple[str, ...]) -> Table:
    table = Table(title="modules", title_justify="left")
    for column in ("module", "sees", "grid", "features", "ignore", "reward", "pretrain map"):
        table.add_column(column)
    for name in names:
        module = cfg.modules[name]
        sees, shape, n_features = _grid(module, cfg.game.fov)
        table.add_row(
            name,
            sees,
            shape,
            str(n_features),
            _ignore(module),
            _reward(module),
            cfg.pretrain_maps[name],
        )
    return table


def _maps_table(cfg: Config, names: list[str]) -> Table:
    table = Table(title="maps", title_justify="left")
    for column in ("map", "wad", "timeout", "ends on", "score"):
        table.add_column(column, no_wrap=True)
    table.add_column("purpose")  # the one column that wraps
    for name in names:
        m = cfg.maps[name]
        seconds = m.timeout / TICS_PER_SECOND
        table.add_row(
            name,
            f"{m.wad}:{m.lump}",
            f"{_num(m.timeout)} tics ({seconds:.0f} s)",
            ", ".join(m.ends_on),
            _score(m.score),
            m.purpose,
        )
    return table


def _methods_table(cfg: Config, methods: list[MethodConfig]) -> Table:
    table = Table(title="methods", title_justify="left")
    for column in ("method", "maps", "episodes/map", "steps", "alpha", "epsilon", "bias"):
        table.add_column(column)
    for m in methods:
        maps = ", ".join(m.maps) if m.maps else "each module's pretrain map"
        table.add_row(
            m.name,
            maps,
            str(m.episodes_per_map),
            _num(m.steps),
            _schedule(m.alpha),
            _schedule(m.epsilon),
            "on" if m.bias else "off",
        )
    return table


def _maps_used(cfg: Config, method: MethodConfig) -> list[str]:
    """The maps a method plays: its own (or the pretrain maps) plus the evaluation map."""
    used = list(method.maps) if method.maps else list(cfg.pretrain_maps.values())
    used.append(cfg.evaluation.map)
    return [name for name in cfg.maps if name in used]  # config order, no duplicates


def render(cfg: Config, console: Console, method: str | None = None) -> None:
    """Print the config as tables: everything, or one method and what it uses."""
    if method is not None and method not in cfg.methods:
        raise QdError(f"unknown method {method!r} (known: {', '.join(cfg.methods)})")
    g, e = cfg.game, cfg.evaluation
    console.print(Text(str(cfg.source), style="bold"))
    console.print(
        _kv_table(
            "run",
            {"seeds": str(cfg.seeds), "checkpoint every": f"{_num(cfg.checkpoint_every)} steps"},
        )
    )
    console.print(
        _kv_table(
            "game",
            {
                "actions": ", ".join(g.actions),
                "frameskip": f"{g.frameskip} tics/step",
                "resolution": g.resolution,
                "episode start time": f"{g.episode_start_time} tics",
                "fov": f"{_num(g.fov)}°",
            },
        )
    )
    console.print(
        _kv_table(
            "agent",
            {"gamma": _num(cfg.agent.gamma), "initial weight": _num(cfg.agent.init_weight)},
        )
    )
    if method is None:
        methods = list(cfg.methods.values())
        map_names = list(cfg.maps)
    else:
        methods = [cfg.methods[method]]
        map_names = _maps_used(cfg, methods[0])
    console.print(_methods_table(cfg, methods))
    console.print(_modules_table(cfg, tuple(cfg.modules)))
    console.print(_maps_table(cfg, map_names))
    console.print(
        _kv_table(
            "evaluation",
            {
                "map": e.map,
                "every": f"{_num(e.every)} steps (and before training)",
                "episodes": _num(e.episodes),
                "epsilon": _num(e.epsilon) + (" (greedy)" if e.epsilon == 0 else ""),
                "pretrained-only episodes": _num(e.pretrained_only_episodes),
            },
        )
    )


@config_app.command("show")
def show(
    config: Annotated[
        str, typer.Option("--config", "-c", help="Experiment config file (TOML).")
    ] = DEFAULT_CONFIG,
    method: Annotated[
        str | None,
        typer.Option("--method", "-m", help="Show only this method and the maps it uses."),
    ] = None,
    as_toml: Annotated[
        bool, typer.Option("--toml", help="Print the resolved config as TOML instead.")
    ] = False,
) -> None:
    """Print the resolved configuration (base files merged, every default filled in)."""
    cfg = load_config(config)
    if as_toml:
        typer.echo(dump_config(cfg), nl=False)
        return
    # Wide enough for the tables when piped or captured (rich falls back to 80 columns).
    console = Console(markup=False, width=None if sys.stdout.isatty() else 160)
    render(cfg, console, method)
