"""Gymnasium environments of the shipped maps: `import qdcli.envs` registers them.

`qd/<Map>-v0` (doom_env.DoomEnv: scalar reward) and `qd/<Map>-mo-v0` (mo.MODoomEnv: the
module rewards as a vector), one of each per map, e.g. `qd/Validation-v0`.
Gymnasium 1.x has no plugin entry points any more; in an environment where qd is installed,
qdcli-gymnasium.pth's hook (qdcli/gym_hook.py) imports this package right after any
`import gymnasium`, so `gymnasium.make("qd/Validation-v0")` needs no import of ours (off
with QD_NO_GYM_REGISTER=1). Without the hook, `gymnasium.make("qdcli.envs:qd/Validation-v0")`
imports it through the id. Registering imports no env module: entry points are strings.
Keyword arguments of `gymnasium.make` go to the env: config=, obs_type=, bias=.
"""

from __future__ import annotations

import gymnasium as gym

NAMESPACE = "qd"


def env_name(map_name: str) -> str:
    """ "health_gathering" -> "HealthGathering"."""
    return "".join(part.capitalize() for part in map_name.split("_"))


# The shipped maps (tests/test_envs.py checks this against the package data's sources):
# registered when gymnasium is imported, before any package data is read.
MAP_NAMES = (
    "health_gathering", "ammo_gathering", "armor_gathering", "shooting_practice",
    "navigation_practice", "deathmatch_practice", "validation", "dodge_practice",
)  # fmt: skip
# Maps beyond the thesis config, with the shipped config that declares them (its modules
# make the env's features and rewards); the others play the default (thesis) config.
MAP_CONFIGS: dict[str, str] = {"dodge_practice": "projectile"}
ENV_IDS: dict[str, str] = {m: f"{NAMESPACE}/{env_name(m)}-v0" for m in MAP_NAMES}
MO_ENV_IDS: dict[str, str] = {m: f"{NAMESPACE}/{env_name(m)}-mo-v0" for m in MAP_NAMES}


def register_envs() -> None:
    """Register every id (again after `gym.registry` was cleared; idempotent)."""
    for map_name in MAP_NAMES:
        kwargs = {"map_name": map_name}
        if map_name in MAP_CONFIGS:
            kwargs["config"] = MAP_CONFIGS[map_name]
        if ENV_IDS[map_name] not in gym.registry:
            gym.register(
                ENV_IDS[map_name],
                entry_point="qdcli.envs.doom_env:DoomEnv",
                kwargs=dict(kwargs),
            )
        if MO_ENV_IDS[map_name] not in gym.registry:
            # Gymnasium's passive checker expects a scalar reward: off for the vector one.
            gym.register(
                MO_ENV_IDS[map_name],
                entry_point="qdcli.envs.mo:MODoomEnv",
                kwargs=dict(kwargs),
                disable_env_checker=True,
            )


register_envs()
