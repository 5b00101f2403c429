"""One of our maps as a Gymnasium environment (`qd/<Map>-v0`), for other libraries' agents.

The same world and the same reward as `qd train`: the game session (world/session.py)
plays the map, and the modules of the config (agent/modules.py) turn each step
into features and rewards, exactly as the runner does.

- action: Discrete(len(game.actions)), one button per step held for `game.frameskip`
  tics, in the config's order (thesis: ATTACK, TURN_LEFT, TURN_RIGHT, MOVE_RIGHT,
  MOVE_LEFT, MOVE_FORWARD).
- observation, obs_type="features" (default): MultiBinary(n), the modules' binary
  features (thesis 5.1) concatenated in the config's module order (n = 330 with the thesis
  config: 72 + 72 + 72 + 60 + 54; 335 with bias=True); `feature_slices` and
  info["module_features"] split it per module.
  obs_type="rgb": the screen, Box(0, 255, (H, W, 3), uint8) (120 x 160 x 3 at the
  config's RES_160X120). The terminal observation has no state: no features (but the
  bias ones) and a black screen.
- reward: the sum of the module rewards (Table 1); info["reward_vector"] holds them,
  float64, in the config's module order.
- terminated: the map ended by its own rule (death, all items, all enemies, no ammo);
  truncated: its timeout (`maps.<map>.timeout` tics). info["end_reason"] says which.
- reset(seed=s): episode k after it (k = 0, 1, ... until the next seeded reset) is
  played with engine seed `episode_seed(s, "train", k)`, the engine seeds of qd's own
  training episodes of seed s; options {"stream": "eval", "episode": i} picks one
  episode of another stream (e.g. the i-th validation episode of qd's evaluations).
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from qdcli.agent.modules import build_modules, step_events
from qdcli.config import DEFAULT_CONFIG, Config, load_config
from qdcli.envs.arguments import discrete_action, flag, reset_episode, reset_seed
from qdcli.errors import QdError
from qdcli.observation import Observation
from qdcli.world.session import GameSession, episode_seed, memory_steps, ray_spec

OBS_TYPES = ("features", "rgb")
TICS_PER_SECOND = 35


def resolve_config(config: str | Path | Config | None) -> Config:
    """A Config as given, else loaded from a path or a shipped name, else the shipped
    thesis config."""
    if isinstance(config, Config):
        return config
    return load_config(DEFAULT_CONFIG if config is None else config)


class DoomEnv(gym.Env):
    """`map_name` of `config` (path, Config, or None = the thesis config). See the
    module docstring for the spaces, reward and episode ends."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": TICS_PER_SECOND}

    def __init__(
        self,
        map_name: str,
        *,
        config: str | Path | Config | None = None,
        obs_type: str = "features",
        bias: bool = False,
        render_mode: str | None = None,
    ) -> None:
        self._closed = False
        cfg = resolve_config(config)
        bias = flag(bias, "bias")
        if not isinstance(map_name, str) or map_name not in cfg.maps:
            raise QdError(f"unknown map {map_name!r} (configured: {', '.join(cfg.maps)})")
        if obs_type not in OBS_TYPES:
            raise QdError(f"obs_type must be one of {OBS_TYPES}, got {obs_type!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise QdError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = cfg
        self.map_name = map_name
        self.obs_type = obs_type
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": TICS_PER_SECOND / cfg.game.frameskip}

        self.modules = build_modules(cfg.modules, cfg.module_names, cfg.game.fov, bias)
        offsets = np.cumsum([0] + [m.n_features for m in self.modules])
        self.feature_slices: dict[str, slice] = {
            m.name: slice(int(a), int(b))
            for m, a, b in zip(self.modules, offsets[:-1], offsets[1:], strict=True)
        }
        self._offsets = [int(a) for a in offsets[:-1]]
        self._n_features = int(offsets[-1])

        self.action_space = gym.spaces.Discrete(len(cfg.game.actions))
        self._screen = obs_type == "rgb" or render_mode == "rgb_array"
        self.session = GameSession(
            cfg.maps[map_name], cfg.game, rays=ray_spec(cfg), screen=self._screen,
            memory=memory_steps(cfg),
        )  # fmt: skip
        if obs_type == "features":
            self.observation_space = gym.spaces.MultiBinary(self._n_features)
        else:
            h, w = self._screen_shape()
            self.observation_space = gym.spaces.Box(0, 255, (h, w, 3), np.uint8)

        self._run_seed: int | None = None
        self._episode = 0
        self._obs: Observation | None = None
        self._frame: np.ndarray | None = None

    # -- the Gymnasium API ------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        self._check_open("reset")
        seed = reset_seed(seed)
        chosen = reset_episode(options)
        super().reset(seed=seed)
        if seed is not None or self._run_seed is None:
            # Unseeded first reset: a run seed from Gymnasium's own (entropy-seeded) RNG.
            self._run_seed = seed if seed is not None else int(self.np_random.integers(2**31))
            self._episode = 0
        if chosen is not None:
            stream, index = chosen
        else:
            stream, index = "train", self._episode
            self._episode += 1
        engine_seed = episode_seed(self._run_seed, stream, index)
        obs = self.session.new_episode(engine_seed)
        for m in self.modules:
            m.reset(obs)
        self._obs = obs
        flat = self._features(obs)
        info = self._info(obs, flat)
        info["engine_seed"] = engine_seed
        return self._observation(flat), info

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self._check_open("step")
        if self._obs is None or self._obs.done:
            raise QdError("step() called before reset() or after the episode ended")
        a = discrete_action(action, int(self.action_space.n))
        prev = self._obs
        obs = self.session.step(a)
        ev = step_events(prev, obs)
        rewards = np.array([m.reward(prev, obs, ev) for m in self.modules], np.float64)
        self._obs = obs
        flat = self._features(obs)
        info = self._info(obs, flat)
        info["reward_vector"] = rewards
        info["events"] = asdict(ev)  # pickups, kills, shots: what map scores count
        truncated = obs.done and obs.end_reason == "timeout"
        terminated = obs.done and not truncated
        return self._observation(flat), self._reward(rewards), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return self._frame.copy() if self._frame is not None else self._blank()

    def close(self) -> None:
        session = getattr(self, "session", None)  # None: __init__ refused its arguments
        if not self._closed and session is not None:  # Gymnasium allows close() twice
            session.close()
        self._closed = True

    def _check_open(self, call: str) -> None:
        if self._closed:
            raise QdError(f"{call}() called after close(); make a new env")

    # -- helpers ----------------------------------------------------------------------

    def _reward(self, rewards: np.ndarray) -> Any:
        return float(rewards.sum())

    def _features(self, obs: Observation) -> np.ndarray:
        flat = np.zeros(self._n_features, np.int8)
        for m, offset in zip(self.modules, self._offsets, strict=True):
            flat[offset + m.features(obs)] = 1
        return flat

    def _observation(self, flat: np.ndarray) -> np.ndarray:
        self._frame = None
        if self._screen and not self._obs.done:
            self._frame = self.session.screen()
        if self.obs_type == "features":
            return flat
        return self._frame.copy() if self._frame is not None else self._blank()

    def _info(self, obs: Observation, flat: np.ndarray) -> dict[str, Any]:
        info: dict[str, Any] = {
            "module_features": {n: flat[s] for n, s in self.feature_slices.items()},
            "health": obs.health,
            "armor": obs.armor,
            "shells": obs.shells,
            "kills": obs.kills,
        }
        if obs.done:
            info["end_reason"] = obs.end_reason
        return info

    def _screen_shape(self) -> tuple[int, int]:
        w, h = (int(v) for v in self.config.game.resolution.removeprefix("RES_").split("X"))
        return h, w

    def _blank(self) -> np.ndarray:
        return np.zeros((*self._screen_shape(), 3), np.uint8)
