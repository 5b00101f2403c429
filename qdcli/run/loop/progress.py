"""What a seed reports while it runs: cheap progress records for the display."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class Progress:
    """What a seed reports to the display: called often, must stay cheap."""

    seed: int
    phase: str
    step: int  # learning steps done, all phases (an evaluate task: episodes)
    total: int  # learning steps planned, all phases (an evaluate task: episodes)
    episodes: int
    last_score: float | None = None
    last_eval: float | None = None
    done: bool = False
    note: str = ""
    # Evaluation episodes played and planned (a training seed; the ETA counts them too).
    eval_done: int = 0
    eval_total: int = 0


ProgressFn = Callable[[Progress], None]
