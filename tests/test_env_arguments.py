"""The Gymnasium env's argument checks (qdcli/envs/arguments.py), engine-free."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qdcli.envs.arguments import discrete_action, flag, reset_episode, reset_seed
from qdcli.errors import QdError


@pytest.mark.parametrize("action", [0, 5, np.int64(3), np.array(2), np.uint8(1)])
def test_integer_actions_pass(action):
    assert discrete_action(action, 6) == int(action)


@pytest.mark.parametrize(
    "action",
    [None, math.nan, 2.5, 2.0, "1", True, np.bool_(False), np.array([1, 2]), np.array(1.0), [1]],
)
def test_non_integer_actions_are_one_line(action):
    with pytest.raises(QdError, match=r"action must be an integer in 0\.\.5, got") as err:
        discrete_action(action, 6)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("action", [-1, 6, np.int64(10**12)])
def test_out_of_range_actions_are_refused(action):
    with pytest.raises(QdError, match=r"action must be in 0\.\.5"):
        discrete_action(action, 6)


def test_seeds():
    assert reset_seed(None) is None and reset_seed(np.int32(7)) == 7
    for bad in (True, -1, 1.5, "3"):
        with pytest.raises(QdError, match="seed"):
            reset_seed(bad)


def test_reset_options():
    assert reset_episode(None) is None and reset_episode({}) is None
    assert reset_episode({"episode": 3}) == ("train", 3)
    assert reset_episode({"stream": "eval", "episode": np.int64(2)}) == ("eval", 2)
    for bad in ({"episod": 1}, {"stream": "eval"}, {"episode": -1}, {"episode": "1"},
                {"episode": True}, {"stream": 3, "episode": 1}, [("episode", 1)]):  # fmt: skip
        with pytest.raises(QdError, match="options"):
            reset_episode(bad)


def test_flags():
    assert flag(True, "bias") is True
    with pytest.raises(QdError, match="bias must be True or False, got 'yes'"):
        flag("yes", "bias")
