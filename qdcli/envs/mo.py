"""The multi-objective variant (`qd/<Map>-mo-v0`): the module rewards as the reward.

MO-Gymnasium's contract is a plain Gymnasium env whose reward is a vector and which
declares `reward_space`; nothing here imports mo_gymnasium, so the env works with
gymnasium alone, and MO-Gymnasium's wrappers (LinearReward, MORecordEpisodeStatistics)
and morl-baselines read `reward_space` from it.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from qdcli.envs.doom_env import DoomEnv


class MODoomEnv(DoomEnv):
    """DoomEnv whose reward is float32 (modules,): every module's reward, in the config's
    module order (the thesis's five: ammo, health, armor, shooting, exploration;
    info["reward_vector"] has them in float64)."""

    def __init__(self, map_name: str, **kwargs) -> None:
        super().__init__(map_name, **kwargs)
        self.reward_names = self.config.module_names
        n = len(self.reward_names)
        self.reward_space = gym.spaces.Box(-np.inf, np.inf, (n,), np.float32)
        self.reward_dim = n

    def _reward(self, rewards: np.ndarray) -> np.ndarray:
        return rewards.astype(np.float32)
