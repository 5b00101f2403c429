"""The resolved config as a TOML-shaped dict and as text (run.toml's [config])."""

from __future__ import annotations

from typing import Any

import tomli_w

from qdcli.config.schema import (
    SHAPING_KEYS,
    Config,
    DistanceGrid,
    ObjectGrid,
    Schedule,
    ScoreRule,
)


def _grid_dict(grid: ObjectGrid | DistanceGrid) -> dict[str, Any]:
    if isinstance(grid, ObjectGrid):
        d: dict[str, Any] = {
            "type": "object",
            "kinds": list(grid.kinds),
            "max_r": grid.max_r,
            "n_dist": grid.n_dist,
            "n_angle": grid.n_angle,
        }
        # The later options only when on, so a run.toml reads as it did before them.
        if grid.memory_steps:
            d.update(memory_steps=grid.memory_steps, memory_bins=grid.memory_bins)
        if grid.approach_radius:
            d["approach_radius"] = grid.approach_radius
    else:
        d = {
            "type": "distance",
            "rays": grid.rays,
            "row": grid.row,
            "bins": grid.bins,
            "max_dist": grid.max_dist,
        }
    if grid.split is not None:
        d["split"] = {"variable": grid.split.variable, "at": list(grid.split.at)}
    return d


def _schedule_dict(s: Schedule) -> dict[str, Any]:
    return {"start": s.start, "end": s.end, "steps": s.steps}


def _priorities(cfg: Config) -> dict[str, Any]:
    return {
        p.module: {"variable": p.variable, "at": [list(b) for b in p.at]}
        for p in cfg.agent.priorities
    }


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """The config as plain TOML-able data (every value explicit, no `base`, no `source`);
    `config_from_dict` of it gives back an equal Config."""
    g, e = cfg.game, cfg.evaluation
    return {
        "seeds": cfg.seeds,
        "checkpoint_every": cfg.checkpoint_every,
        "game": {
            "actions": list(g.actions),
            "frameskip": g.frameskip,
            "resolution": g.resolution,
            "episode_start_time": g.episode_start_time,
            "fov": g.fov,
        },
        "agent": {
            "gamma": cfg.agent.gamma,
            "init_weight": cfg.agent.init_weight,
            "normalize_alpha": cfg.agent.normalize_alpha,
            "arbitrator": cfg.agent.arbitrator,
            "bootstrap_on_timeout": cfg.agent.bootstrap_on_timeout,
            # only when set: a run.toml without priorities reads as every run's before
            **({"priorities": _priorities(cfg)} if cfg.agent.priorities else {}),
        },
        "modules": {
            name: {
                "grid": _grid_dict(m.grid),
                "ignore": [
                    {
                        "variable": r.variable,
                        "op": r.op,
                        "threshold": r.threshold,
                        "kinds": list(r.kinds),
                    }
                    for r in m.ignore
                ],
                "reward": {**m.reward.events, **{k: getattr(m.reward, k) for k in SHAPING_KEYS}},
            }
            for name, m in cfg.modules.items()
        },
        "maps": {
            name: {
                "wad": mp.wad,
                "lump": mp.lump,
                "timeout": mp.timeout,
                "ends_on": list(mp.ends_on),
                "score": {k: getattr(mp.score, k) for k in ScoreRule.__dataclass_fields__},
                "purpose": mp.purpose,
            }
            for name, mp in cfg.maps.items()
        },
        "pretrain_maps": dict(cfg.pretrain_maps),
        "methods": {
            name: {
                "maps": list(m.maps),
                "episodes_per_map": m.episodes_per_map,
                "steps": m.steps,
                "alpha": _schedule_dict(m.alpha),
                "epsilon": _schedule_dict(m.epsilon),
                "bias": m.bias,
            }
            for name, m in cfg.methods.items()
        },
        "evaluation": {
            "map": e.map,
            "every": e.every,
            "episodes": e.episodes,
            "epsilon": e.epsilon,
            "pretrained_only_episodes": e.pretrained_only_episodes,
        },
    }


def dump_config(cfg: Config, meta: dict[str, Any] | None = None) -> str:
    """TOML text of the resolved config (what run.toml holds); `load_config` reads it back.

    meta: optional provenance (package versions, git commit, command line) written as a
    top-level `[meta]` table, which the loader ignores. Values must be TOML-able.
    """
    data = config_to_dict(cfg)
    if meta:
        data["meta"] = meta
    header = f"# qd resolved configuration (from {cfg.source}); every hyperparameter of the run.\n"
    return header + tomli_w.dumps(data)


def _plain(value: object) -> object:
    """Tuples (as dataclasses hold them) as lists, so overrides look like parsed TOML."""
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value
