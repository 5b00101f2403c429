"""Run directories and their tidy Parquet logs: one row per episode or evaluation episode.

Layout of one run (docs/runs.md):

    results/<run>/run.toml                    resolved config, versions, commit, command
    results/<run>/run.lock                    who writes the run now (see lock.py)
    results/<run>/seed=<k>/episodes.parquet   training episodes of seed k
    results/<run>/seed=<k>/evals.parquet      evaluation episodes of seed k
    results/<run>/seed=<k>/weights.npz        final weights (see weights.py)
    results/<run>/seed=<k>/checkpoint.npz     resume point (see checkpoint.py)

Every file carries its own `seed` column, so a file read alone is self-describing; a
run is read whole with `read_run()` (a pyarrow dataset over the seed files, columns
pruned) or in DuckDB with `read_parquet('results/<run>/*/episodes.parquet')`.
Files are always written whole to a temporary name and renamed, so a crash never
leaves a half-written log.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from qdcli.atomic import write_bytes
from qdcli.errors import QdError
from qdcli.step_events import EVENTS

EPISODES = "episodes"
EVALS = "evals"

_ID_FIELDS = [
    pa.field("run", pa.string()),
    pa.field("method", pa.string()),
    pa.field("seed", pa.int64()),
    pa.field("phase", pa.string()),  # the module being pretrained, else the method
]


def episode_schema(modules: Sequence[str]) -> pa.Schema:
    """The episodes table of a run whose agent has `modules` (in its order): a reward and
    an obey column per module, a column per step event (step_events.EVENTS)."""
    return pa.schema(
        _ID_FIELDS
        + [
            pa.field("episode", pa.int64()),  # index within the seed, across phases
            pa.field("map", pa.string()),
            pa.field("step_start", pa.int64()),  # learning steps done before this episode
            pa.field("step_end", pa.int64()),
            pa.field("steps", pa.int64()),
            pa.field("score", pa.float64()),  # the map's score rule
            pa.field("reward", pa.float64()),  # sum over modules
        ]
        + [pa.field(f"reward_{m}", pa.float64()) for m in modules]  # NaN: module absent
        # Step events: whole counts, except those a float variable's fall counts.
        + [pa.field(e.name, pa.float64() if e.rule == "fall" else pa.int64()) for e in EVENTS]
        + [
            pa.field("epsilon", pa.float64()),  # at the episode's first step
            pa.field("alpha", pa.float64()),
        ]
        + [pa.field(f"obey_{m}", pa.float64()) for m in modules]  # NaN: never had signal
        + [
            pa.field("end_reason", pa.string()),
            pa.field("wall_s", pa.float64()),
        ]
    )


EVAL_SCHEMA = pa.schema(
    _ID_FIELDS
    + [
        pa.field("eval_index", pa.int64()),  # 0 = before training
        pa.field("train_step", pa.int64()),  # learning steps of the phase when evaluated
        pa.field("eval_episode", pa.int64()),
        pa.field("map", pa.string()),
        pa.field("score", pa.float64()),
        pa.field("kills", pa.int64()),
        pa.field("steps", pa.int64()),
        pa.field("end_reason", pa.string()),
        pa.field("wall_s", pa.float64()),
    ]
)


# Columns that legitimately differ between two identical runs.
WALL_CLOCK_COLUMNS = ("wall_s",)


def seed_dir(run_dir: Path, seed: int) -> Path:
    return Path(run_dir) / f"seed={seed}"


def make_seed_dir(run_dir: Path, seed: int) -> Path:
    """Seed k's folder, created if missing; a symbolic link planted in its place is
    refused, since every file of the seed would be written into the link's target."""
    folder = seed_dir(run_dir, seed)
    if folder.is_symlink():
        raise QdError(f"{folder}: a symbolic link, not a seed folder; qd writes only in its own")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def log_path(run_dir: Path, seed: int, table: str) -> Path:
    return seed_dir(run_dir, seed) / f"{table}.parquet"


def modules_of(rows: Sequence[dict]) -> list[str]:
    """The modules whose reward or obey columns the rows carry, in first-seen order."""
    found: dict[str, None] = {}
    for row in rows:
        for key in row:
            for prefix in ("reward_", "obey_"):
                if key.startswith(prefix):
                    found[key.removeprefix(prefix)] = None
    return list(found)


def schema_of(table: str, modules: Sequence[str]) -> pa.Schema:
    return episode_schema(modules) if table == EPISODES else EVAL_SCHEMA


def rows_to_table(rows: Sequence[dict], table: str, modules: Sequence[str] | None = None):
    """Tidy rows (dicts keyed by column) -> a pyarrow Table with the run's schema.

    modules: the agent's modules (default: those the rows have reward columns for).
    Missing per-module columns become NaN; unknown keys are an error (a typo in the
    runner would otherwise vanish silently).
    """
    schema = schema_of(table, modules_of(rows) if modules is None else modules)
    names = set(schema.names)
    columns: dict[str, list] = {name: [] for name in schema.names}
    for row in rows:
        extra = set(row) - names
        if extra:
            raise ValueError(f"unknown {table} columns: {sorted(extra)}")
        for field in schema:
            value = row.get(field.name)
            if value is None and pa.types.is_floating(field.type):
                value = math.nan
            columns[field.name].append(value)
    return pa.table(columns, schema=schema)


def write_log(
    path: Path, rows: Sequence[dict], table: str, modules: Sequence[str] | None = None
) -> None:
    """Write all rows of one seed's table at once (atomically)."""
    sink = pa.BufferOutputStream()
    pq.write_table(rows_to_table(rows, table, modules), sink, compression="zstd")
    write_bytes(path, sink.getvalue().to_pybytes())


# The columns every log of a table has had since the format began: a file without one of
# them, or with another type, is not a qd log. Newer columns (step events, end_reason)
# may be absent in older runs' files; a present one must have its type too.
_CORE = {
    EPISODES: ("run", "method", "seed", "phase", "episode", "map", "step_start", "step_end",
               "steps", "score"),
    EVALS: ("run", "method", "seed", "phase", "eval_index", "train_step", "eval_episode",
            "map", "score"),
}  # fmt: skip
_COUNTERS = ("seed", "episode", "step_start", "step_end", "steps", "eval_index", "train_step",
             "eval_episode")  # fmt: skip
"""Columns that count something: whole numbers >= 0 in every row."""


def check_schema(schema: pa.Schema, table: str, where: Path) -> None:
    """Refuse a Parquet schema that is not a qd `table` log's (one line naming `where`)."""
    expected = schema_of(table, [])
    for name in _CORE[table]:
        if name not in schema.names:
            raise QdError(f"{where}: not a qd {table} log (no {name!r} column)")
    for f in schema:
        if f.name in expected.names:
            want = expected.field(f.name).type
        elif table == EPISODES and f.name.startswith(("reward_", "obey_")):
            want = pa.float64()
        else:
            continue  # a column qd does not read
        if f.type != want and not pa.types.is_null(f.type):
            raise QdError(f"{where}: not a qd {table} log (column {f.name!r} is {f.type}, "
                          f"expected {want})")  # fmt: skip


def check_values(frame, table: str, where: Path) -> None:
    """Refuse values no qd run writes: a negative or missing count, a score that is not a
    finite number (NaN would be averaged into a mean silently)."""
    for name in _COUNTERS:
        if name in frame and (frame[name].isna().any() or (frame[name] < 0).any()):
            raise QdError(f"{where}: {table} column {name!r} holds negative or missing counts")
    if "score" in frame:
        bad = int((~np.isfinite(frame["score"].to_numpy(dtype=float))).sum())
        if bad:
            raise QdError(
                f"{where}: {table} column 'score' holds {bad} values that are not finite numbers"
            )


def read_log(path: Path, table: str) -> list[dict]:
    """One seed's table back as rows (used when resuming), checked like `verify_log`."""
    return verify_log(path, table).to_pylist()


def verify_log(path: Path, table: str) -> pa.Table:
    """One seed's `table` log read whole and checked (schema and values): one QdError
    line naming the file otherwise. What says a seed is done checks its logs this way."""
    try:
        data = pq.read_table(path)
    except (OSError, pa.ArrowException) as err:
        raise QdError(f"{path}: not a readable Parquet log ({_first_line(err)})") from None
    check_schema(data.schema, table, path)
    check_values(data.select([c for c in data.column_names if c in _CORE[table]]).to_pandas(),
                 table, path)  # fmt: skip
    return data


def run_files(run_dir: Path, table: str) -> list[Path]:
    """The seeds' `table` logs in seed order (folders named seed=<k>, k a whole number)."""
    found = [p for p in Path(run_dir).glob(f"seed=*/{table}.parquet") if _seed_of(p) is not None]
    return sorted(found, key=_seed_of)


def read_run(
    run_dirs: Path | Iterable[Path], table: str = EPISODES, columns: Sequence[str] | None = None
):
    """All seeds of one or more runs as a pandas DataFrame (columns pruned on read).

    Raises QdError when a run has no logs, a file is not valid Parquet or not a qd log
    (`check_schema`), or the rows hold values no run writes (`check_values`).
    """
    dirs = [Path(run_dirs)] if isinstance(run_dirs, str | Path) else [Path(d) for d in run_dirs]
    files: list[Path] = []
    for d in dirs:
        found = run_files(d, table)
        if not found:
            raise QdError(f"{d}: no {table} logs (expected {d}/seed=<k>/{table}.parquet)")
        files += found
    try:
        # Runs differ in their module columns (and older runs lack newer event columns):
        # one schema of them all, each file's missing columns null.
        schemas = []
        for f in files:
            schemas.append(pq.read_schema(f))
            check_schema(schemas[-1], table, f)
        schema = pa.unify_schemas(schemas)
        dataset = ds.dataset([str(f) for f in files], format="parquet", schema=schema)
        wanted = None if columns is None else [c for c in columns if c in schema.names]
        frame = dataset.to_table(columns=wanted).to_pandas()
    except (OSError, pa.ArrowException) as err:
        raise QdError(f"{dirs[0]}: corrupt Parquet log ({_first_line(err)})") from None
    check_values(frame, table, dirs[0] if len(dirs) == 1 else Path(", ".join(map(str, dirs))))
    return frame


def _seed_of(path: Path) -> int | None:
    index = path.parent.name.split("=", 1)[1]
    return int(index) if index.isdigit() and index.isascii() else None


def _first_line(err: Exception) -> str:
    return str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
