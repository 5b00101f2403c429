"""Hostile use of the Gymnasium env on the real engine (issue 22): the engine guard's
mark never stays in the user's environment, and misuse is one QdError line."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from qdcli.envs.doom_env import DoomEnv
from qdcli.errors import QdError
from qdcli.world.engine_guard import OWNER_ENV, engines_of

pytestmark = pytest.mark.engine


def test_the_engine_carries_the_owner_mark_and_the_user_environment_does_not():
    env = DoomEnv("validation")
    try:
        env.reset(seed=1)
        assert OWNER_ENV not in os.environ
        assert engines_of(os.getpid()), "the engine must carry its owner's mark"
        # A child the user starts now must not inherit the mark (the watchdog would kill it).
        child = subprocess.run(
            [sys.executable, "-c", f"import os; print(os.environ.get({OWNER_ENV!r}))"],
            capture_output=True, text=True, check=True, start_new_session=True,
        )  # fmt: skip
        assert child.stdout.strip() == "None"
        env.step(0)
    finally:
        env.close()
    assert OWNER_ENV not in os.environ


@pytest.mark.parametrize("action", [None, np.nan, np.array([1, 2]), 2.5, "1", True])
def test_bad_actions_are_one_line(action):
    env = DoomEnv("validation")
    try:
        env.reset(seed=0)
        with pytest.raises(QdError, match="action must be an integer"):
            env.step(action)
        env.step(np.int64(0))  # the env is still usable
    finally:
        env.close()


def test_calls_after_close_are_one_line():
    env = DoomEnv("validation")
    env.reset(seed=0)
    env.close()
    env.close()  # twice is allowed
    with pytest.raises(QdError, match=r"step\(\) called after close\(\)"):
        env.step(0)
    with pytest.raises(QdError, match=r"reset\(\) called after close\(\)"):
        env.reset()


def test_a_bias_that_is_not_a_bool_is_refused():
    with pytest.raises(QdError, match="bias must be True or False"):
        DoomEnv("validation", bias="yes")
