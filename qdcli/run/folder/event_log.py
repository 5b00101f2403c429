"""`seed=<k>/events.log`: the one writer and reader of a seed's event lines.

One line per event a reader of a run should know about but that is not a log row: an
engine crash and restart, a resume from a checkpoint (where, on which host and core), a
dead worker, a task running unpinned. Lines are "<local time> <text>", appended (never
through a link planted as events.log: atomic.append_line).
"""

from __future__ import annotations

import time
from pathlib import Path

from qdcli.atomic import append_line
from qdcli.errors import QdError

EVENTS_FILE = "events.log"


def append_event(seed_folder: Path, text: str) -> None:
    """Append one timestamped line (creating the seed folder if needed); never through a
    link, neither as events.log nor as the seed folder."""
    if seed_folder.is_symlink():
        raise QdError(
            f"{seed_folder}: a symbolic link, not a seed folder; qd writes only into its own"
        )
    seed_folder.mkdir(parents=True, exist_ok=True)
    append_line(seed_folder / EVENTS_FILE, f"{time.strftime('%Y-%m-%d %H:%M:%S')} {text}")


def read_events(seed_folder: Path) -> list[str]:
    """The event texts in order, without their timestamps ([] when there are none)."""
    path = seed_folder / EVENTS_FILE
    if not path.is_file():
        return []
    return [line[20:] for line in path.read_text().splitlines() if line]
