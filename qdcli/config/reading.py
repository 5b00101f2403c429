"""A Config from a TOML-shaped dict or a config file (by path or shipped name,
with `base` files merged), and dotted-key overrides of one, each validated."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

from qdcli.bounded import loads_toml, read_text_bounded
from qdcli.config.checking import MAX_COUNT, MAX_SEEDS, _show, _Table
from qdcli.config.experiment_grid import (
    _experiment,
    _settings_origin,
)
from qdcli.config.schema import (
    DEFAULT_CONFIG,
    METHOD_NAMES,
    Config,
)
from qdcli.config.sections import (
    _agent,
    _evaluation,
    _game,
    _map,
    _method,
    _module,
    check_priority_modules,
)
from qdcli.config.writing import _plain, config_to_dict
from qdcli.data import config_names, shipped_config
from qdcli.errors import QdError

_TOP_KEYS = (
    "seeds", "checkpoint_every", "game", "agent", "modules", "maps", "pretrain_maps",
    "methods", "evaluation", "meta", "experiment",
)  # fmt: skip


def config_from_dict(data: dict[str, Any], origin: str, source: str | None = None) -> Config:
    """Validate a TOML-shaped dict (as `tomllib` returns it) into a `Config`.

    origin: what every error line starts with (a file name); source: `Config.source`
    (default: origin). A top-level `meta` table (provenance in run.toml) is ignored.
    Raises QdError naming `origin`, the dotted key and the problem.
    """
    top = _Table(origin, "", data)
    top.only(*_TOP_KEYS)
    if "meta" in data:
        top.table("meta")  # must be a table; its contents are not configuration

    # Read in the files' order (scalars, game, agent, modules, ...) so that the first
    # error reported is the first one a reader of the file meets.
    seeds = top.integer("seeds", lo=1, hi=MAX_SEEDS)
    checkpoint_every = top.integer("checkpoint_every", lo=1)
    game = _game(top.table("game"))
    agent = _agent(top.table("agent"))

    # Modules and maps are open sets: whatever the file's tables name, in its order.
    modules_t = top.table("modules")
    for name in modules_t.data:
        modules_t.name_key(name)
    modules = {name: _module(modules_t.table(name), name) for name in modules_t.data}
    if not modules:
        top.fail("modules", "must define at least one module")
    module_names = tuple(modules)
    check_priority_modules(top.table("agent"), agent, module_names)

    maps_t = top.table("maps")
    for name in maps_t.data:
        maps_t.name_key(name)
    maps = {name: _map(maps_t.table(name), name) for name in maps_t.data}
    map_names = tuple(maps)
    if not maps:
        top.fail("maps", "must define at least one map")

    pretrain_t = top.table("pretrain_maps")
    pretrain_t.only(*module_names)
    pretrain_maps = {m: pretrain_t.string(m, choices=map_names, what="map") for m in module_names}

    methods_t = top.table("methods")
    methods_t.only(*METHOD_NAMES)
    methods = {m: _method(methods_t.table(m), m, map_names) for m in METHOD_NAMES}

    cfg = Config(
        source=origin if source is None else source,
        seeds=seeds,
        checkpoint_every=checkpoint_every,
        game=game,
        agent=agent,
        modules=modules,
        maps=maps,
        pretrain_maps=pretrain_maps,
        methods=methods,
        evaluation=_evaluation(top.table("evaluation"), map_names),
    )
    if "experiment" not in data:
        return cfg
    experiment = _experiment(top.table("experiment"), seeds, map_names, module_names)
    for i, run in enumerate(experiment.runs):
        if run.settings:  # each run's changes, validated like the file itself
            where = _settings_origin(_Table(origin, f"experiment.runs[{i}]", {}), run.name)
            override(cfg, run.settings, origin=where)
    return replace(cfg, experiment=experiment)


def override(cfg: Config, changes: dict[str, object], *, origin: str = "overrides") -> Config:
    """A new, validated Config with dotted keys replaced, e.g. {"methods.train.steps": 1000}.

    Changing `methods.<m>.steps` rescales that method's alpha and epsilon windows by the
    same factor (unless the same call sets them), so a `--steps` run at a tiny scale
    anneals like the full one. Errors read `<origin>: <dotted.key>: <problem>`.
    """
    data = config_to_dict(cfg)
    for key, value in changes.items():
        parts = key.split(".")
        if not all(parts):
            raise QdError(f"{origin}: {key!r}: not a dotted key such as methods.train.steps")
        node = data
        for depth, part in enumerate(parts[:-1]):
            node = node.setdefault(part, {})  # a new table for a typo: reported as unknown
            if not isinstance(node, dict):
                raise QdError(f"{origin}: {'.'.join(parts[: depth + 1])}: is a value, not a table")
        node[parts[-1]] = _plain(value)

    for name, method in cfg.methods.items():
        new_steps = changes.get(f"methods.{name}.steps")
        if isinstance(new_steps, bool) or not isinstance(new_steps, int | float):
            continue  # not changed, or a bad value that validation will name
        if not math.isfinite(new_steps) or abs(new_steps) > MAX_COUNT:
            continue  # nor rescaled: validation names it
        for sched in ("alpha", "epsilon"):
            if f"methods.{name}.{sched}" in changes or f"methods.{name}.{sched}.steps" in changes:
                continue
            old = getattr(method, sched).steps
            table = data["methods"][name][sched]
            table["steps"] = round(old * new_steps / method.steps) if method.steps else new_steps
    new = config_from_dict(data, origin=origin, source=cfg.source)
    if new.experiment is None and cfg.experiment is not None:
        new = replace(new, experiment=cfg.experiment)  # the grid is not in config_to_dict
    return new


def _read_toml(path: Path, shown: str) -> dict[str, Any]:
    try:
        text = read_text_bounded(path)
    except FileNotFoundError:
        raise QdError(
            f"{shown}: no such config file (shipped, by name: {', '.join(config_names())})"
        ) from None
    except IsADirectoryError:
        raise QdError(f"{shown}: is a directory, not a config file") from None
    except OSError as err:
        raise QdError(f"{shown}: cannot read ({err.strerror})") from None
    except ValueError as err:  # a device, a huge file, not UTF-8
        raise QdError(f"{shown}: {err}, not a config file") from None
    try:
        return loads_toml(text)
    except ValueError as err:  # tomllib.TOMLDecodeError too
        raise QdError(f"{shown}: invalid TOML: {err}") from None


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """`over` on top of `base`: tables merge key by key, anything else (arrays too) replaces."""
    merged = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def is_config_name(text: str | Path) -> bool:
    """Whether `--config` text names a shipped config (`thesis`) rather than a file: no
    folder in it and no .toml suffix."""
    s = str(text)
    return bool(s) and "/" not in s and "\\" not in s and not s.endswith(".toml")


def config_file(text: str | Path) -> Path:
    """The file `--config` means: a path as given, or a shipped config's file."""
    return shipped_config(str(text)) if is_config_name(text) else Path(text)


def _anchor_wads(data: dict[str, Any], folder: Path) -> None:
    """Relative `maps.<name>.wad` paths of one file made absolute against its folder,
    before merging, so each path stays relative to the file that wrote it."""
    maps = data.get("maps")
    if not isinstance(maps, dict):
        return  # validation names the problem
    for table in maps.values():
        wad = table.get("wad") if isinstance(table, dict) else None
        if isinstance(wad, str) and wad and not Path(wad).is_absolute():
            table["wad"] = str((folder / wad).resolve())


def _resolve_file(path: Path, shown: str, chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """The file's table with its `base` chain merged underneath it."""
    data = _read_toml(path, shown)
    _anchor_wads(data, path.parent)
    if "base" not in data:
        return data
    base = data.pop("base")
    if not isinstance(base, str) or not base:
        raise QdError(f"{shown}: base: must be a config file name, got {_show(base)}")
    if is_config_name(base):  # a shipped config, e.g. base = "thesis"
        if base not in config_names():
            raise QdError(
                f"{shown}: base: no shipped config {base!r} "
                f"(shipped: {', '.join(config_names())}; or a path to a .toml file)"
            )
        base_path, base_shown = shipped_config(base), base
    else:
        base_path = path.parent / base  # relative to this file, so the pair moves together
        base_shown = str(Path(shown).parent / base)
    here = path.resolve()
    if base_path.resolve() in (*chain, here):
        raise QdError(f"{shown}: base: {base!r} leads back to itself")
    if not base_path.is_file():
        raise QdError(f"{shown}: base: no such config file {base_shown}")
    return _deep_merge(_resolve_file(base_path, base_shown, (*chain, here)), data)


def load_config(path: str | Path = DEFAULT_CONFIG) -> Config:
    """Read, merge (`base = "other.toml"`, relative to the file) and validate a config.

    path: a file (relative to the current directory) or a shipped config's name
    (`thesis`, `quick`; see `is_config_name`). Every problem (missing file,
    TOML syntax, unknown key, wrong type, value out of range, unknown name) raises one
    QdError line `<file>: <dotted.key>: <problem>`. Errors in a merged base file are
    reported against `path`, the file the user asked for.
    """
    shown = str(path)
    file = config_file(path)
    return config_from_dict(_resolve_file(file, shown), origin=shown, source=str(file))
