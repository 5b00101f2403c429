"""Checkpoints: everything one seed needs to continue exactly where it stopped.

A checkpoint (`seed=<k>/checkpoint.npz`) is a `Checkpoint`: the seed's counters, the
agent's state (weights, rng state, the step in progress), the weights of the modules
whose phase is finished, and how many log rows belong to it. On disk it is one `.npz`
of plain arrays plus a JSON entry for everything else (`archive_bytes`), written
atomically, only ever at an episode boundary together with the logs, so resuming
replays nothing twice and loses nothing.

Nothing here unpickles: results folders are shared, and a pickle runs code when
loaded. A `checkpoint.pkl` (an older qd's format, or a planted file) is refused with
one line, unopened.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from qdcli.agent.weights import archive_bytes, read_archive
from qdcli.atomic import write_bytes
from qdcli.errors import QdError

FORMAT = "qd-checkpoint/2"
FILE_NAME = "checkpoint.npz"
PICKLE_NAME = "checkpoint.pkl"
_ARRAY = "$array"  # a JSON object {"$array": key} stands for the array stored as `key`


@dataclass(frozen=True)
class Checkpoint:
    phase_index: int
    phase_step: int
    total_step: int
    episode: int  # training episodes done, all phases
    eval_index: int  # evaluations done in the current phase
    agent: dict | None  # ModularAgent.state_dict() of the current phase, if any
    finished: dict[str, np.ndarray]  # module -> weights, of the phases finished
    done: bool
    n_episode_rows: int  # rows of episodes.parquet / evals.parquet that belong to it
    n_eval_rows: int
    # module -> arbitration weights (w_learning, arbi_q) of the last phase that learned
    # any; stored only when there are some, so that every other checkpoint is as before
    arbitration: dict[str, np.ndarray] = field(default_factory=dict)


_INTS = ("phase_index", "phase_step", "total_step", "episode", "eval_index")


def checkpoint_path(seed_folder: Path) -> Path:
    return Path(seed_folder) / FILE_NAME


def save_checkpoint(path: Path, ckpt: Checkpoint) -> None:
    arrays: dict[str, np.ndarray] = {}
    fields = asdict(ckpt)
    if not fields["arbitration"]:
        del fields["arbitration"]
    tree = _encode(fields, arrays)
    write_bytes(path, archive_bytes({"format": FORMAT, "checkpoint": tree}, arrays))


def load_checkpoint(path: Path) -> Checkpoint | None:
    """The checkpoint at `path`, or None when there is none yet. A pickled checkpoint
    beside it, or a file that is not a qd checkpoint, is refused with one line."""
    path = Path(path)
    old = path.with_name(PICKLE_NAME)
    if old.exists():
        raise QdError(
            f"{old}: a pickled checkpoint (an older qd's, or not qd's); qd never opens "
            "pickles, since loading one can run code: delete the seed folder to rerun it"
        )
    if not path.exists():
        return None
    header, arrays = read_archive(path, FORMAT)
    try:
        ckpt = Checkpoint(**_decode(header["checkpoint"], arrays))
        _check(ckpt)
    except (KeyError, TypeError, ValueError) as err:
        raise QdError(f"{path}: corrupt checkpoint file ({err})") from None
    return ckpt


def _check(ckpt: Checkpoint) -> None:
    for name in (*_INTS, "n_episode_rows", "n_eval_rows"):
        value = getattr(ckpt, name)
        if type(value) is not int or value < 0:
            raise ValueError(f"{name} = {value!r}")
    if type(ckpt.done) is not bool:
        raise ValueError(f"done = {ckpt.done!r}")
    if ckpt.agent is not None and not isinstance(ckpt.agent, dict):
        raise ValueError("agent state is not a table")
    for kind, table in (("finished", ckpt.finished), ("arbitration", ckpt.arbitration)):
        if not isinstance(table, dict):
            raise ValueError(f"{kind} weights are not a table")
        for name, w in table.items():
            if not isinstance(w, np.ndarray) or w.dtype != np.float64 or w.ndim != 2:
                raise ValueError(f"{kind} weights of {name!r}")


def _encode(value, arrays: dict[str, np.ndarray]):
    """`value` as JSON types; arrays go to `arrays` and are referenced by key."""
    if isinstance(value, np.ndarray):
        key = f"a{len(arrays)}"
        arrays[key] = value
        return {_ARRAY: key}
    if isinstance(value, dict):
        if not all(isinstance(k, str) for k in value):
            raise TypeError("checkpoint tables need string keys")
        return {k: _encode(v, arrays) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_encode(v, arrays) for v in value]
    if isinstance(value, np.bool_ | np.integer | np.floating):
        return value.item()
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise TypeError(f"cannot store a {type(value).__name__} in a checkpoint")


def _decode(value, arrays: dict[str, np.ndarray]):
    if isinstance(value, dict):
        if set(value) == {_ARRAY}:
            return arrays[value[_ARRAY]]
        return {k: _decode(v, arrays) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v, arrays) for v in value]
    return value
