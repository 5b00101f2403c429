"""Live curves: one seed's TensorBoard scalars, written as its episodes and evaluations
end, so that `tensorboard --logdir results` shows a running grid (the Parquet logs are
rewritten only at checkpoints).

An event file is a sequence of TFRecords (length, its masked CRC-32C, a serialized
`Event` protobuf, its masked CRC-32C). The messages and the checksum are tensorboardX's
(a small, pure-Python package on protobuf); the file itself is written here, without
tensorboardX's writer thread, so that a write error can never surface as a thread's
traceback and a full disk only stops the curves (the run's own files say the rest).
Each seed folder is one TensorBoard run (`<run>/seed=K`); the x axis is the seed's
learning step over all its phases. Nothing here feeds back into the run: the curves are
a view, the Parquet logs the record.

Tags: `train/<column>` for each numeric column of an episodes row (score, reward, each
module's reward and obey rate, each step event's count, ε, α) and `train/steps_per_s`;
`eval/<column>` the means over an evaluation's episodes (score, the event counts).
"""

from __future__ import annotations

import itertools
import math
import numbers
import os
import socket
import struct
import time
from pathlib import Path

# episodes-row columns that are labels or positions, not curves
_NOT_CURVES = frozenset(
    {"run", "method", "seed", "phase", "episode", "map", "step_start", "step_end",
     "end_reason", "wall_s", "eval_index", "eval_episode", "train_step", "steps"}
)  # fmt: skip
FLUSH_SECONDS = 5.0  # how stale a running seed's curves may be
_FILES = itertools.count()  # a resume in the same second gets a file of its own


class LiveCurves:
    """The TensorBoard event file of one seed folder.

    phase_offsets: each phase's first learning step over all phases (x = offset + the
    phase's own step). resume_step: where a resumed seed continues; TensorBoard hides
    the events the interrupted run wrote from there on (they are played again).
    """

    def __init__(
        self, seed_dir: Path, phase_offsets: dict[str, int], *, resume_step: int = 0
    ) -> None:
        from tensorboardX.proto import event_pb2, summary_pb2
        from tensorboardX.record_writer import masked_crc32c

        self._event, self._summary, self._crc = event_pb2, summary_pb2, masked_crc32c
        self._offsets = phase_offsets
        self._pending: list[bytes] = []
        self._last_flush = time.monotonic()
        name = (
            f"events.out.tfevents.{int(time.time()):010d}.{socket.gethostname()}."
            f"{os.getpid()}.{next(_FILES)}"
        )
        try:  # never through a link, never over a file (an exclusive new file)
            flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
            self._fd: int | None = os.open(Path(seed_dir) / name, flags, 0o644)
        except OSError:
            self._fd = None  # no curves; the run goes on
        self._add(self._event.Event(wall_time=time.time(), file_version="brain.Event:2"))
        if resume_step > 0:
            start = self._event.SessionLog(status=self._event.SessionLog.START)
            self._add(self._event.Event(wall_time=time.time(), step=resume_step, session_log=start))
        self.flush()

    def episode(self, row: dict) -> None:
        step = self._offsets.get(row["phase"], 0) + int(row["step_end"])
        values = {f"train/{c}": v for c, v in row.items() if c not in _NOT_CURVES and _is_number(v)}
        if row.get("wall_s"):
            values["train/steps_per_s"] = row["steps"] / row["wall_s"]
        self._scalars(step, values)

    def evaluation(self, rows: list[dict]) -> None:
        """One evaluation's rows (one per episode): their means."""
        if not rows:
            return
        step = self._offsets.get(rows[0]["phase"], 0) + int(rows[0]["train_step"])
        values = {}
        for column in rows[0]:
            found = [r[column] for r in rows if _is_number(r.get(column))]
            if column not in _NOT_CURVES and len(found) == len(rows):
                values[f"eval/{column}"] = math.fsum(found) / len(rows)
        self._scalars(step, values)

    def _scalars(self, step: int, values: dict[str, float]) -> None:
        summary = self._summary.Summary(
            value=[
                self._summary.Summary.Value(tag=tag, simple_value=float(v))
                for tag, v in values.items()
                if math.isfinite(v)  # an obey rate of a module never asked is NaN: no point
            ]
        )
        self._add(self._event.Event(wall_time=time.time(), step=step, summary=summary))
        if time.monotonic() - self._last_flush >= FLUSH_SECONDS:
            self.flush()

    def _add(self, event) -> None:
        if self._fd is None:
            return
        data = event.SerializeToString()
        header = struct.pack("<Q", len(data))
        crc = self._crc
        self._pending.append(
            header + struct.pack("<I", crc(header)) + data + struct.pack("<I", crc(data))
        )

    def flush(self) -> None:
        """Write what is pending (TensorBoard reads a growing file as it grows)."""
        self._last_flush = time.monotonic()
        if self._fd is None or not self._pending:
            return
        data, self._pending = b"".join(self._pending), []
        try:
            while data:
                data = data[os.write(self._fd, data) :]
        except OSError:  # a full disk: the curves stop, the run's own writes say why
            self._stop()

    def close(self) -> None:
        self.flush()
        self._stop()

    def _stop(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
        self._fd, self._pending = None, []


def _is_number(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)
