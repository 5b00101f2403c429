"""What the Gymnasium env accepts as an action, a seed and reset options: exactly the
values its declared spaces mean, each refused otherwise with one QdError line.

A Discrete(n) action is an integer 0..n-1: a Python int or a NumPy integer (what
`action_space.sample()` returns), or a 0-d integer array. A float (2.5, even 2.0), a
bool, a string or an array of several values is refused, not truncated or cast: an
agent sending one has a bug that a silent `int(action)` would hide.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from qdcli.errors import QdError


def discrete_action(action: Any, n: int) -> int:
    """`action` as an int in 0..n-1, or one QdError line naming what was given."""
    value = action
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]  # a 0-d array holds one scalar
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise QdError(f"action must be an integer in 0..{n - 1}, got {_show(action)}")
    if not 0 <= int(value) < n:
        raise QdError(f"action must be in 0..{n - 1}, got {int(value)}")
    return int(value)


def reset_seed(seed: Any) -> int | None:
    """A reset seed: None or a non-negative integer (not a bool)."""
    if seed is None:
        return None
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, int | np.integer) or seed < 0:
        raise QdError(f"reset(seed=...) must be None or an integer >= 0, got {_show(seed)}")
    return int(seed)


def reset_episode(options: Any) -> tuple[str, int] | None:
    """(stream, index) of reset options {"stream": ..., "episode": i}; None without
    "episode". Unknown keys are refused (a typo would play a different episode)."""
    if options is None:
        return None
    if not isinstance(options, dict):
        raise QdError(f"reset(options=...) must be a dict, got {_show(options)}")
    unknown = sorted(str(k) for k in options if k not in ("stream", "episode"))
    if unknown:
        raise QdError(f"reset(options=...): unknown keys {unknown} (known: stream, episode)")
    if "episode" not in options:
        if "stream" in options:
            raise QdError('reset(options=...): "stream" needs "episode"')
        return None
    stream, index = options.get("stream", "train"), options["episode"]
    if not isinstance(stream, str) or not stream:
        raise QdError(f'reset(options=...): "stream" must be a name, got {_show(stream)}')
    if isinstance(index, bool) or not isinstance(index, int | np.integer) or index < 0:
        raise QdError(f'reset(options=...): "episode" must be an integer >= 0, got {_show(index)}')
    return stream, int(index)


def flag(value: Any, name: str) -> bool:
    """A constructor flag (bias=...): True or False only."""
    if not isinstance(value, bool):
        raise QdError(f"{name} must be True or False, got {_show(value)}")
    return value


def _show(value: Any) -> str:
    text = repr(value)
    text = text if len(text) <= 40 else text[:37] + "..."
    return f"{text} ({type(value).__name__})"
