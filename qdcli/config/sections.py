"""Building each section of a config (game, agent, modules, maps, methods,
evaluation) from its checked table."""

from __future__ import annotations

import difflib
import math

from qdcli.config.checking import _LUMP_NAME, RESOLUTIONS, _show, _Table
from qdcli.config.schema import (
    BINARY_BUTTONS,
    GRID_TYPES,
    IGNORE_OPS,
    SHAPING_KEYS,
    AgentConfig,
    DistanceGrid,
    EvalConfig,
    GameConfig,
    GridSplit,
    IgnoreRule,
    MapConfig,
    MethodConfig,
    ModuleConfig,
    ObjectGrid,
    Priority,
    RewardConfig,
    Schedule,
    ScoreRule,
)
from qdcli.errors import QdError
from qdcli.observation import END_REASONS, KIND_BY_CONFIG_NAME, PICKUP_EVENT_BY_KIND, VARIABLES
from qdcli.step_events import EVENT_NAMES


def _game(t: _Table) -> GameConfig:
    t.only("actions", "frameskip", "resolution", "episode_start_time", "fov")
    return GameConfig(
        actions=t.strings("actions", choices=BINARY_BUTTONS, what="action", nonempty=True),
        frameskip=t.integer("frameskip", lo=1),
        resolution=t.string("resolution", choices=RESOLUTIONS, what="resolution"),
        episode_start_time=t.integer("episode_start_time", lo=0),
        fov=t.number("fov", above=0, below=180),
    )


def _agent(t: _Table) -> AgentConfig:
    t.only(
        "gamma", "init_weight", "normalize_alpha", "arbitrator", "bootstrap_on_timeout",
        "priorities",
    )  # fmt: skip
    return AgentConfig(
        gamma=t.number("gamma", lo=0, hi=1),
        init_weight=t.number("init_weight"),
        normalize_alpha=t.boolean("normalize_alpha"),
        arbitrator=t.name("arbitrator"),  # checked against the registry (agent/arbitrators.py)
        # a key added after runs were made: missing means the old behaviour (terminal)
        bootstrap_on_timeout=t.boolean("bootstrap_on_timeout", default=False),
        # keys added later still: missing means none (every module counts once)
        priorities=_priorities(t.table("priorities", {})),
    )


# A module's features: at most this many (its weights are n_actions x features).
MAX_FEATURES = 1 << 16


def _priorities(t: _Table) -> tuple[Priority, ...]:
    """agent.priorities: per module name, {variable, at = [[value, factor], ...]}. The
    names are checked against the config's modules once those are read
    (`check_priority_modules`)."""
    out = []
    for name in t.data:
        t.name_key(name)
        row = t.table(name)
        row.only("variable", "at")
        variable = row.string("variable", choices=VARIABLES, what="game variable")
        raw = row.raw("at")
        if not isinstance(raw, list | tuple) or not raw:
            row.fail("at", f"must be a non-empty array of [value, factor] pairs, got {_show(raw)}")
        at = []
        for i, pair in enumerate(raw):
            key = f"at[{i}]"
            if not isinstance(pair, list | tuple) or len(pair) != 2:
                row.fail(key, f"must be a [value, factor] pair, got {_show(pair)}")
            point = _Table(row.origin, row.key(key), {"value": pair[0], "factor": pair[1]})
            value, factor = point.number("value"), point.number("factor", lo=0)
            if at and value <= at[-1][0]:
                row.fail(
                    key,
                    f"breakpoint values must increase: {_show(value)} after {_show(at[-1][0])}",
                )
            at.append((value, factor))
        out.append(Priority(module=name, variable=variable, at=tuple(at)))
    return tuple(out)


def check_priority_modules(t: _Table, agent: AgentConfig, module_names: tuple[str, ...]) -> None:
    """agent.priorities may name only the config's modules (t: the agent table)."""
    for p in agent.priorities:
        if p.module not in module_names:
            hint = difflib.get_close_matches(p.module, module_names, n=1)
            t.fail(
                f"priorities.{p.module}",
                f"unknown module {p.module!r} (known: {', '.join(module_names)})"
                + (f"; did you mean {hint[0]!r}?" if hint else ""),
            )


def _grid(t: _Table) -> ObjectGrid | DistanceGrid:
    grid_type = t.string("type", choices=GRID_TYPES, what="grid type")
    split = _split(t.table("split")) if "split" in t.data else None
    if grid_type == "object":
        t.only("type", "kinds", "max_r", "n_dist", "n_angle", "memory_steps", "memory_bins",
               "approach_radius", "split")  # fmt: skip
        memory_steps = t.integer("memory_steps", lo=0, hi=100_000, default=0)
        grid = ObjectGrid(
            kinds=t.strings(
                "kinds", choices=tuple(KIND_BY_CONFIG_NAME), what="kind", nonempty=True
            ),
            max_r=t.number("max_r", above=0),
            n_dist=t.integer("n_dist", lo=1, hi=1024),
            n_angle=t.integer("n_angle", lo=1, hi=1024),
            memory_steps=memory_steps,
            # remembered objects need somewhere to go: 3 sectors (left, behind, right)
            memory_bins=t.integer("memory_bins", lo=0, hi=1024, default=3 if memory_steps else 0),
            approach_radius=t.number("approach_radius", lo=0, default=0.0),
            split=split,
        )
        if grid.memory_bins and not grid.memory_steps:
            t.fail("memory_bins", "needs memory_steps > 0 (nothing is remembered)")
        if grid.memory_steps and not grid.memory_bins:
            t.fail("memory_bins", "must be >= 1 with memory_steps > 0 (remembered objects "
                   "sit outside the field of view)")  # fmt: skip
        layers = (2 if grid.approach_radius else 1) * (1 + len(split.at) if split else 1)
        cells = grid.n_dist * (grid.n_angle + grid.memory_bins) * layers
    else:
        t.only("type", "rays", "row", "bins", "max_dist", "split")
        grid = DistanceGrid(
            rays=t.integer("rays", lo=1, hi=4096),
            row=t.number("row", lo=0, hi=1),
            bins=t.integer("bins", lo=1, hi=1024),
            max_dist=t.number("max_dist", above=0),
            split=split,
        )
        cells = grid.rays * grid.bins * (1 + len(split.at) if split else 1)
    if cells > MAX_FEATURES:
        t.fail(None, f"{cells} features; at most {MAX_FEATURES}")
    return grid


def _split(t: _Table) -> GridSplit:
    t.only("variable", "at")
    at = t.raw("at")
    if (
        not isinstance(at, list)
        or not 1 <= len(at) <= 64
        or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in at)
        or not all(math.isfinite(x) for x in at)
    ):
        t.fail("at", f"must be a list of 1 to 64 numbers, got {_show(at)}")
    if any(b <= a for a, b in zip(at, at[1:], strict=False)):
        t.fail("at", f"breakpoints must be strictly ascending, got {_show(at)}")
    return GridSplit(
        variable=t.string("variable", choices=VARIABLES, what="game variable"),
        at=tuple(float(x) for x in at),
    )


def _ignore_rule(t: _Table, module_kinds: tuple[str, ...]) -> IgnoreRule:
    t.only("variable", "op", "threshold", "kinds")
    return IgnoreRule(
        variable=t.string("variable", choices=VARIABLES, what="game variable"),
        op=t.string("op", choices=IGNORE_OPS, what="op"),
        threshold=t.number("threshold"),
        # Only kinds the module sees can be hidden from it; [] = all of them.
        kinds=t.strings("kinds", choices=module_kinds, what="kind for this module"),
    )


# The thesis-era reward keys (before step_events.py), read into event weights so that
# older configs and run.toml files still load: `pickup` weighs the pickup events of the
# module's kinds, `kill` kills, `shot` (a positive penalty) shots.
_LEGACY_REWARD_KEYS = ("pickup", "kill", "shot")


def _reward(t: _Table, kinds: tuple[str, ...]) -> RewardConfig:
    t.only(*EVENT_NAMES, *SHAPING_KEYS, *_LEGACY_REWARD_KEYS)
    d = RewardConfig()
    events = {e: t.number(e) for e in EVENT_NAMES if e in t.data}
    legacy: dict[str, float] = {}
    if "pickup" in t.data:
        pickup = t.number("pickup")
        for kind in kinds:
            event = KIND_BY_CONFIG_NAME[kind]
            if event in PICKUP_EVENT_BY_KIND:
                legacy[PICKUP_EVENT_BY_KIND[event]] = pickup
    if "kill" in t.data:
        legacy["kills"] = t.number("kill")
    if "shot" in t.data:
        legacy["shots"] = -t.number("shot", lo=0)
    for event, weight in legacy.items():
        if event in events:
            t.fail(event, "given twice (also by an older key: pickup, kill or shot)")
        events[event] = weight
    # A zero weight is no term: dropped, so that `kills = 0` and no kills are one config.
    order = sorted(events.items(), key=lambda i: EVENT_NAMES.index(i[0]))
    # Penalties are positive numbers that get subtracted: a negative one is a sign slip.
    return RewardConfig(
        events={e: w for e, w in order if w != 0.0},
        living=t.number("living", lo=0, default=d.living),
        circle_radius=t.number("circle_radius", lo=0, default=d.circle_radius),
        circle_scale=t.number("circle_scale", above=0, default=d.circle_scale),
        bump_threshold=t.number("bump_threshold", lo=0, default=d.bump_threshold),
        bump_penalty=t.number("bump_penalty", lo=0, default=d.bump_penalty),
    )


def _module(t: _Table, name: str) -> ModuleConfig:
    t.only("grid", "ignore", "reward")
    grid = _grid(t.table("grid"))
    kinds = grid.kinds if isinstance(grid, ObjectGrid) else ()
    ignore = tuple(_ignore_rule(rule, kinds) for rule in t.tables("ignore"))
    if ignore and isinstance(grid, DistanceGrid):
        t.fail("ignore", "a distance-grid module sees no objects, so it takes no ignore rules")
    reward = _reward(t.table("reward", {}), kinds)
    return ModuleConfig(name=name, grid=grid, ignore=ignore, reward=reward)


def _score(t: _Table) -> ScoreRule:
    t.only(*ScoreRule.__dataclass_fields__)
    return ScoreRule(**{k: t.number(k, default=0.0) for k in ScoreRule.__dataclass_fields__})


def parse_score_rule(text: str) -> ScoreRule:
    """`--score kills=100,items=10,shots=-10,survival=1`: a ScoreRule from `term=weight`
    pairs (terms not named weigh 0). Raises QdError naming the bad part."""
    weights: dict[str, float] = {}
    for part in (p.strip() for p in text.split(",")):
        name, sep, value = part.partition("=")
        name = name.strip()
        if not sep or name not in ScoreRule.__dataclass_fields__:
            terms = ", ".join(ScoreRule.__dataclass_fields__)
            raise QdError(f"--score: {part!r} is not TERM=WEIGHT with TERM one of {terms}")
        try:
            weight = float(value)
        except ValueError:
            raise QdError(f"--score: {name}: {value.strip()!r} is not a number") from None
        if not math.isfinite(weight):
            raise QdError(f"--score: {name}: must be finite, got {value.strip()}")
        if name in weights:
            raise QdError(f"--score: {name} given twice")
        weights[name] = weight
    return ScoreRule(**weights)


def _map(t: _Table, name: str) -> MapConfig:
    t.only("wad", "lump", "timeout", "ends_on", "score", "purpose")
    wad = t.string("wad")
    if not wad:
        t.fail("wad", "must be a path to a .wad file, got ''")
    lump = t.string("lump")
    if not _LUMP_NAME.fullmatch(lump):
        t.fail("lump", f"must be a WAD lump name (1-8 letters, digits or _), got {lump!r}")
    return MapConfig(
        name=name,
        wad=wad,
        lump=lump,
        timeout=t.integer("timeout", lo=1),
        ends_on=t.strings("ends_on", choices=END_REASONS, what="end reason", nonempty=True),
        score=_score(t.table("score", {})),
        purpose=t.string("purpose", default=""),
    )


def _schedule(t: _Table, method_steps: int) -> Schedule:
    t.only("start", "end", "steps")
    start = t.number("start", lo=0, hi=1)
    end = t.number("end", lo=0, hi=1)
    if end > start:
        t.fail("end", f"must be <= start ({_show(start)}): schedules only anneal, got {_show(end)}")
    # Omitted = anneal over the whole method (the thesis's alpha schedules).
    steps = t.integer("steps", lo=0, default=method_steps)
    if steps > method_steps:
        t.fail("steps", f"must be <= the method's steps ({method_steps}), got {steps}")
    return Schedule(start=start, end=end, steps=steps)


def _method(t: _Table, name: str, map_names: tuple[str, ...]) -> MethodConfig:
    t.only("maps", "episodes_per_map", "steps", "alpha", "epsilon", "bias")
    maps = t.strings("maps", choices=map_names, what="map")
    if not maps and name != "pretrain":
        t.fail("maps", "must name at least one map (only pretrain may leave it empty)")
    episodes_per_map = t.integer("episodes_per_map", lo=0, default=0)
    if len(maps) > 1 and episodes_per_map < 1:
        t.fail("episodes_per_map", f"must be >= 1 to rotate through {len(maps)} maps, got 0")
    steps = t.integer("steps", lo=0)
    return MethodConfig(
        name=name,
        maps=maps,
        episodes_per_map=episodes_per_map,
        steps=steps,
        alpha=_schedule(t.table("alpha"), steps),
        epsilon=_schedule(t.table("epsilon"), steps),
        bias=t.boolean("bias"),
    )


def _evaluation(t: _Table, map_names: tuple[str, ...]) -> EvalConfig:
    t.only("map", "every", "episodes", "epsilon", "pretrained_only_episodes")
    return EvalConfig(
        map=t.string("map", choices=map_names, what="map"),
        every=t.integer("every", lo=0),  # 0: only before and after training
        episodes=t.integer("episodes", lo=0),
        epsilon=t.number("epsilon", lo=0, hi=1),
        pretrained_only_episodes=t.integer("pretrained_only_episodes", lo=0),
    )
