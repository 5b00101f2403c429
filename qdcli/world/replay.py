"""Replaying a recorded demo headless: the engine's frames, one per tic.

docs/engine.md "Recording": `replay_episode` + `advance_action(1)` reproduces every state of a
demo, so videos are rendered after the fact from the demo alone.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import vizdoom

from qdcli.errors import QdError
from qdcli.world.engine import create_replay_game


def replay(
    demo: str | Path,
    wad: str | Path,
    lump: str = "MAP01",
    *,
    resolution: str = "RES_320X240",
    hud: bool = True,
) -> Iterator[tuple[int, np.ndarray]]:
    """Replay `demo` headless: yields (engine tic, RGB frame (H, W, 3) uint8), one per tic.

    Tics start at 1 (the replay includes the tics a recording skipped with
    episode_start_time). The engine is closed when the iterator ends or is closed.
    Raises QdError for a missing demo or WAD, and for a demo the engine refuses.
    """
    demo = Path(demo)
    if not demo.is_file():
        raise QdError(f"{demo}: demo not found")
    game = create_replay_game(wad, lump, resolution=resolution, hud=hud)
    try:
        try:
            game.replay_episode(str(demo.resolve()))
        except vizdoom.ViZDoomErrorException as err:
            raise QdError(f"{demo}: not a replayable demo ({_one_line(err)})") from None
        except Exception as err:  # the engine dies on e.g. an empty file
            raise QdError(f"{demo}: engine failed to replay the demo ({_one_line(err)})") from None
        while not game.is_episode_finished():
            state = game.get_state()
            yield game.get_episode_time(), state.screen_buffer
            game.advance_action(1)
    finally:
        with contextlib.suppress(Exception):
            game.close()


def replay_frames(
    demo: str | Path, wad: str | Path, lump: str = "MAP01", *, resolution: str = "RES_320X240"
) -> Iterator[np.ndarray]:
    """The RGB frames (H, W, 3) uint8 of a demo's replay, one per tic (see `replay`)."""
    for _, frame in replay(demo, wad, lump, resolution=resolution):
        yield frame


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__
