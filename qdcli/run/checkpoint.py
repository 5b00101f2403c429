"""Checkpoints: everything one seed needs to continue exactly where it stopped.

A checkpoint is a pickled dict written atomically (temp file + rename) next to the
seed's logs. It is only ever written at an episode boundary, together with the logs,
so resuming replays nothing twice and loses nothing.
"""

from __future__ import annotations

import pickle
from pathlib import Path

from qdcli.atomic import write_bytes
from qdcli.errors import QdError

FORMAT = "qd-checkpoint/1"


def save_checkpoint(path: Path, state: dict) -> None:
    write_bytes(path, pickle.dumps({"format": FORMAT, **state}, protocol=5))


def load_checkpoint(path: Path) -> dict | None:
    """The saved state, or None when there is none yet."""
    path = Path(path)
    if not path.exists():
        return None
    try:
        state = pickle.loads(path.read_bytes())
    except Exception as err:  # any unpickling failure means the file is unusable
        raise QdError(f"{path}: corrupt checkpoint ({type(err).__name__})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise QdError(f"{path}: not a qd checkpoint")
    return state
