"""`qd config ...` commands: show the resolved experiment configuration."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer
from rich import box
from rich.console import Console
from rich.table import Table
from rich.text import Text

from qdcli.cli.options import set_option
from qdcli.config import (
    DEFAULT_CONFIG,
    Config,
    DistanceGrid,
    MethodConfig,
    ModuleConfig,
    Schedule,
    ScoreRule,
    config_to_dict,
    dump_config,
    load_config,
    override,
    parse_set,
)
from qdcli.data import maps_dir
from qdcli.errors import QdError

_PreviewSets = set_option(
    "Preview a change as a run would take it, e.g. --set agent.gamma=0.95. Repeatable."
)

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


TABLES = ("modules", "maps", "pretrain_maps", "methods")  # shown as tables of their own


def settings(cfg: Config) -> dict[str, str]:
    """Every other key of the resolved config by its dotted name (the `--set` key), in
    the file's order: derived from the config's TOML form, so no key can be left out."""
    rows: dict[str, str] = {}

    def walk(prefix: str, node: object) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                walk(f"{prefix}.{key}" if prefix else key, value)
        elif isinstance(node, list) and node and all(isinstance(v, dict) for v in node):
            rows[prefix] = f"{len(node)} tables (qd config show --toml)"
        else:
            rows[prefix] = _value(node)

    walk("", {k: v for k, v in config_to_dict(cfg).items() if k not in TABLES})
    return rows


def _value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return _num(value)
    if isinstance(value, list):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    return str(value)


def _table(title: str, columns: tuple[str, str]) -> Table:
    """Two columns that fit any terminal: a name, and text that wraps between words
    (a number is one word: it is never cut)."""
    table = Table(title=title, title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
    table.add_column(columns[0], style="bold", no_wrap=True)
    table.add_column(columns[1], overflow="fold")
    return table


def _kv_table(title: str, rows: dict[str, str]) -> Table:
    table = _table(title, ("key", "value"))
    for key, value in rows.items():
        table.add_row(key, value)
    return table


def _keyed(parts: list[tuple[str, str]]) -> Text:
    """`key value; key value`, each key (its name in the TOML and in --set) in bold."""
    text = Text()
    for i, (key, value) in enumerate(parts):
        if i:
            text.append("; ")
        text.append(key, style="bold")
        text.append(f" {value}")
    return text


def short_path(path: str, cfg: Config) -> str:
    """A WAD path as short as it can be said: a shipped map by its file name, a path
    under the config's folder or the current one relative to it."""
    roots = [maps_dir(), Path(str(cfg.source)).parent, Path.cwd()]
    for root in roots:
        if Path(path).is_relative_to(root):
            return str(Path(path).relative_to(root))
    return path


def _modules_table(cfg: Config, names: tuple[str, ...]) -> Table:
    table = _table("modules (keys modules.<name>.<key>)", ("module", "grid, ignore, reward"))
    for name in names:
        module = cfg.modules[name]
        sees, shape, n_features = _grid(module, cfg.game.fov)
        parts = [
            ("grid", f"{sees}: {shape} ({n_features} features)"),
            ("ignore", _ignore(module)),
            ("reward", _reward(module)),
            ("pretrain map", cfg.pretrain_maps[name]),
        ]
        table.add_row(name, _keyed(parts))
    return table


def _maps_table(cfg: Config, names: list[str]) -> Table:
    table = _table("maps (keys maps.<name>.<key>)", ("map", "wad, timeout, ends_on, score"))
    for name in names:
        m = cfg.maps[name]
        seconds = m.timeout / TICS_PER_SECOND
        parts = [
            ("wad", f"{short_path(m.wad, cfg)}:{m.lump}"),
            ("timeout", f"{_num(m.timeout)} tics ({seconds:.0f} s)"),
            ("ends_on", ", ".join(m.ends_on)),
            ("score", _score(m.score)),
            ("purpose", m.purpose),
        ]
        table.add_row(name, _keyed(parts))
    return table


def _methods_table(cfg: Config, methods: list[MethodConfig]) -> Table:
    table = _table("methods (keys methods.<name>.<key>)", ("method", "steps, schedules, maps"))
    for m in methods:
        parts = [
            ("steps", _num(m.steps)),
            ("alpha", _schedule(m.alpha)),
            ("epsilon", _schedule(m.epsilon)),
            ("bias", "on" if m.bias else "off"),
            ("maps", ", ".join(m.maps) if m.maps else "each module's pretrain map"),
        ]
        if m.episodes_per_map:
            parts.append(("episodes_per_map", str(m.episodes_per_map)))
        table.add_row(m.name, _keyed(parts))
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
    console.print(Text(str(cfg.source), style="bold"))
    console.print(_kv_table("settings (the --set keys)", settings(cfg)))
    if method is None:
        methods = list(cfg.methods.values())
        map_names = list(cfg.maps)
    else:
        methods = [cfg.methods[method]]
        map_names = _maps_used(cfg, methods[0])
    console.print(_methods_table(cfg, methods))
    console.print(_modules_table(cfg, tuple(cfg.modules)))
    console.print(_maps_table(cfg, map_names))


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
    sets: _PreviewSets = None,
) -> None:
    """Print the resolved configuration (base files merged, every default filled in),
    every setting by its dotted `--set` key."""
    cfg = load_config(config)
    if sets:
        cfg = override(cfg, parse_set(sets), origin="--set")
    if as_toml:
        typer.echo(dump_config(cfg), nl=False)
        return
    # Wide enough for the tables when piped or captured (rich falls back to 80 columns).
    console = Console(markup=False, width=None if sys.stdout.isatty() else 120)
    render(cfg, console, method)
