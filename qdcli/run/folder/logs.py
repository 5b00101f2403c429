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
        raise QdError(f"{folder}: a symbolic link, not a seed folder; qd writes only into its own")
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


def read_log(path: Path) -> list[dict]:
    """One seed's table back as rows (used when resuming)."""
    try:
        return pq.read_table(path).to_pylist()
    except (OSError, pa.ArrowException) as err:
        raise QdError(f"{path}: not a readable Parquet log ({_first_line(err)})") from None


def run_files(run_dir: Path, table: str) -> list[Path]:
    return sorted(Path(run_dir).glob(f"seed=*/{table}.parquet"), key=_seed_of)


def read_run(
    run_dirs: Path | Iterable[Path], table: str = EPISODES, columns: Sequence[str] | None = None
):
    """All seeds of one or more runs as a pandas DataFrame (columns pruned on read).

    Raises QdError when a run has no logs or a file is not valid Parquet.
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
        schema = pa.unify_schemas([pq.read_schema(f) for f in files])
        dataset = ds.dataset([str(f) for f in files], format="parquet", schema=schema)
        wanted = None if columns is None else [c for c in columns if c in schema.names]
        return dataset.to_table(columns=wanted).to_pandas()
    except (OSError, pa.ArrowException) as err:
        raise QdError(f"{dirs[0]}: corrupt Parquet log ({_first_line(err)})") from None


def _seed_of(path: Path) -> int:
    return int(path.parent.name.split("=", 1)[1])


def _first_line(err: Exception) -> str:
    return str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
