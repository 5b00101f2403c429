"""Building agents: the one place a config and modules become a ModularAgent.

Training (each phase), evaluation (frozen weights) and `qd bench` all build their agent
here, so the hyperparameters an agent is made with cannot drift between them.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from qdcli.agent.modular_agent import ModularAgent
from qdcli.agent.modules import Module, build_modules
from qdcli.agent.weights import (
    ModuleWeights,
    load_arbitration_weights,
    load_init_weights,
    load_weights,
    module_fingerprint,
    save_weights,
    transfer_weights,
)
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
    weight is `agent.init_weight`. A file's arbitration weights (w_learning, arbi_q)
    come along where they fit the agent (weights.load_arbitration_weights); otherwise,
    and from matrices, the arbitration starts afresh.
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
        rows = agent.arbitration_rows
        extra = load_arbitration_weights(init_weights, cfg, modules, rows) if rows else None
        for m, x in zip(modules, extra or (), strict=False):
            agent.set_arbitration_weights(m.name, x)
        init_weights = load_init_weights(init_weights, cfg, modules)
    if init_weights is not None:
        for m, w in zip(modules, init_weights, strict=True):
            agent.set_weights(m.name, w)
    return agent


def weights_file_modules(cfg: Config, path: Path, bias: bool) -> list[Module]:
    """The config's modules that a weights file holds (in the config's module order),
    built from the config's grids with or without the bias feature; modules of the file
    that the config does not name do not play (a grid row of some of a pretraining's
    modules). Refuses a file without any of the config's modules."""
    stored = load_weights(path).modules
    if not stored:
        raise QdError(f"{path}: holds no module weights")
    names = tuple(m for m in cfg.module_names if m in stored)
    if not names:
        known = ", ".join(cfg.module_names)
        raise QdError(
            f"{path}: holds modules {', '.join(stored)}, none of which the config has ({known})"
        )
    return build_modules(cfg.modules, names, cfg.game.fov, bias)


def frozen_agent(
    cfg: Config, modules: list[Module], weights: Path | list[np.ndarray], seed: int
) -> ModularAgent:
    """An agent of `modules` holding `weights` (a weights file, or one matrix per module
    in the modules' layouts), for frozen play."""
    return build_agent(cfg, modules, np.random.default_rng([seed, 0xE7A1]), weights)


def weights_file_agent(cfg: Config, weights: Path, seed: int) -> tuple[list[Module], ModularAgent]:
    """The combined agent of a weights file, converted exactly as `finetune` converts it
    (each module's bias column dropped when the finetune method has no bias), so the
    "pretrained only" line is the finetune runs' starting point. Refuses a missing,
    corrupt or incompatible file with one line, and a file of learned arbitration
    (w_learning, arbi_q) with a config of another arbitrator: that agent would play
    its modules by another rule than the one it learned."""
    stored = load_weights(weights).arbitrator
    if stored is not None and stored != cfg.agent.arbitrator:
        raise QdError(
            f"{weights}: weights of a {stored} agent, which acts by its learned arbitration; "
            f"play them with agent.arbitrator = {stored!r} (e.g. --set agent.arbitrator="
            f'"{stored}"), the config has {cfg.agent.arbitrator!r}'
        )
    modules = weights_file_modules(cfg, weights, cfg.methods["finetune"].bias)
    return modules, frozen_agent(cfg, modules, weights, seed)


def combined_agent(
    cfg: Config,
    trained_agent: ModularAgent,
    trained: tuple[str, ...],
    trained_bias: bool,
    frozen: tuple[str, ...],
    frozen_weights: Path,
    bias: bool,
    seed: int,
) -> tuple[list[Module], ModularAgent]:
    """The agent of finetune_modules' evaluation (thesis 8.2, Figure 17): the `trained`
    modules' current weights (laid out with `trained_bias`) and the `frozen` modules'
    weights from their file, every module laid out with `bias`, in the config's order."""
    fov = cfg.game.fov
    names = tuple(m for m in cfg.module_names if m in trained or m in frozen)
    modules = build_modules(cfg.modules, names, fov, bias)
    held = [m for m in modules if m.name in frozen]
    weights = dict(zip(frozen, load_init_weights(frozen_weights, cfg, held), strict=True))
    learners = build_modules(cfg.modules, trained, fov, trained_bias)
    for t, m in zip(learners, [m for m in modules if m.name in trained], strict=True):
        weights[m.name] = transfer_weights(
            trained_agent.weights[t.name], t.layout.bias_index, m.n_features, m.layout.bias_index
        )
    return modules, frozen_agent(cfg, modules, [weights[m.name] for m in modules], seed)


def write_final_weights(
    path: Path,
    cfg: Config,
    finished: dict[str, np.ndarray],
    bias: dict[str, bool],
    frozen_from: dict[str, Path | None],
    *,
    joint_run: bool,
    arbitration: dict[str, np.ndarray] | None = None,
) -> None:
    """A seed's weights.npz: each finished module's weights (with its phase's `bias`),
    and each frozen module's exactly as its init file holds them, in the config's
    order. joint_run: a phase trained several modules together, so that a monolithic
    agent's blocks are one joint Q (weights.py). arbitration: the arbitration weights of
    the last phase that learned any, written only if that phase's agent held every
    module of the file (weights.py)."""
    actions = cfg.game.actions
    entries = []
    for name in cfg.module_names:
        if name in finished:
            fingerprint = module_fingerprint(actions, cfg.modules[name])
            entries.append(ModuleWeights(name, finished[name], bias[name], fingerprint))
        elif frozen_from.get(name) is not None:
            entries.append(replace(load_weights(frozen_from[name]).modules[name], arbitration=None))
    joint = cfg.agent.arbitrator == "monolithic" and joint_run
    arbitrator = None
    if arbitration and set(arbitration) == {e.name for e in entries}:
        entries = [replace(e, arbitration=arbitration[e.name]) for e in entries]
        arbitrator = cfg.agent.arbitrator
    save_weights(path, actions, entries, joint=joint, arbitrator=arbitrator)
