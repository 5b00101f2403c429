"""Building agents: the one place a config and modules become a ModularAgent.

Training (each phase), evaluation (frozen weights) and `qd bench` all build their agent
here, so the hyperparameters an agent is made with cannot drift between them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from qdcli.agent.modular_agent import ModularAgent
from qdcli.agent.modules import Module, build_modules
from qdcli.agent.weights import load_init_weights, load_weights
from qdcli.config import Config
from qdcli.errors import QdError


def build_agent(
    cfg: Config,
    modules: list[Module],
    rng: np.random.Generator,
    init_weights: Path | list[np.ndarray] | None = None,
) -> ModularAgent:
    """The agent over `modules` (in that order), with the config's agent settings.

    init_weights: a weights file to start from (finetune, evaluation), converted to the
    modules' layouts, or one matrix per module already in their layouts; None: every
    weight is `agent.init_weight`.
    """
    agent = ModularAgent.from_config(
        cfg.agent,
        [m.name for m in modules],
        [m.n_features for m in modules],
        len(cfg.game.actions),
        bias_index=[m.layout.bias_index for m in modules],
        rng=rng,
    )
    if isinstance(init_weights, Path):
        init_weights = load_init_weights(init_weights, cfg, modules)
    if init_weights is not None:
        for m, w in zip(modules, init_weights, strict=True):
            agent.set_weights(m.name, w)
    return agent


def weights_file_modules(cfg: Config, path: Path, bias: bool) -> list[Module]:
    """The modules a weights file holds (in the config's module order), built from the
    config's grids with or without the bias feature. Refuses a file without modules, or
    with a module the config does not define."""
    stored = load_weights(path).modules
    if not stored:
        raise QdError(f"{path}: holds no module weights")
    unknown = [m for m in stored if m not in cfg.modules]
    if unknown:
        known = ", ".join(cfg.module_names)
        raise QdError(f"{path}: holds module {unknown[0]!r}, which the config lacks ({known})")
    names = tuple(m for m in cfg.module_names if m in stored)
    return build_modules(cfg.modules, names, cfg.game.fov, bias)
