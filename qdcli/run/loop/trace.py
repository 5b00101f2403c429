"""Step traces of recorded episodes: what the agent did at each learning step.

`qd evaluate --record DIR` writes, beside each demo `seed<k>-ep<i>.lmp`, a trace
`seed<k>-ep<i>.trace.csv`: a `# key=value ...` header naming the map (map, wad, lump,
frameskip, seed), then one CSV row per learning step with TRACE_COLUMNS. `qd replay`
reads it to draw its overlay.
"""

from __future__ import annotations

import csv
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from qdcli.atomic import write_bytes
from qdcli.errors import QdError

TRACE_COLUMNS = ("step", "tic", "action", "action_name", "top_module", "score")
"""Columns of a trace file, in this order (extra columns are ignored on reading)."""


@dataclass(frozen=True)
class TraceRow:
    """One learning step of an evaluation episode."""

    step: int  # 0-based learning step
    tic: int  # engine episode tic after the step
    action: int  # action index
    action_name: str  # e.g. "MOVE_FORWARD"
    top_module: str  # module that wanted the chosen action most ("" if none)
    score: float  # episode score so far


# `key=value` pairs separated by blanks; a value may itself hold blanks (a wad path).
_META_KEY = re.compile(r"(?:^|\s)([A-Za-z_][A-Za-z0-9_]*)=")


def parse_meta(line: str) -> dict[str, str]:
    """The `# map=... wad=... lump=... frameskip=... seed=...` header as a dict of str."""
    text = line.lstrip("#").strip()
    keys = list(_META_KEY.finditer(text))
    return {
        m.group(1): text[m.end() : keys[i + 1].start() if i + 1 < len(keys) else len(text)].strip()
        for i, m in enumerate(keys)
    }


def format_meta(meta: dict[str, object]) -> str:
    """The header line for `meta` (inverse of parse_meta), without the newline."""
    return "# " + " ".join(f"{k}={v}" for k, v in meta.items())


def read_trace(path: str | Path) -> tuple[dict[str, str], list[TraceRow]]:
    """Read a trace file: (header meta, rows in file order).

    Raises QdError naming the file (and line) if it is missing or malformed.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise QdError(f"{path}: trace not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise QdError(f"{path}: cannot read trace ({err})") from None
    lines = text.splitlines()
    meta: dict[str, str] = {}
    start = 0
    while start < len(lines) and lines[start].startswith("#"):
        meta.update(parse_meta(lines[start]))
        start += 1
    reader = csv.DictReader(lines[start:])
    missing = [c for c in TRACE_COLUMNS if c not in (reader.fieldnames or [])]
    if missing:
        raise QdError(f"{path}: trace lacks columns {', '.join(missing)}")
    rows = []
    for lineno, rec in enumerate(reader, start=start + 2):
        try:
            rows.append(
                TraceRow(
                    step=int(rec["step"]),
                    tic=int(rec["tic"]),
                    action=int(rec["action"]),
                    action_name=rec["action_name"] or "",
                    top_module=rec["top_module"] or "",
                    score=float(rec["score"]),
                )
            )
        except (TypeError, ValueError) as err:
            raise QdError(f"{path}:{lineno}: bad trace row ({err})") from None
    return meta, rows


def write_trace(path: str | Path, meta: dict[str, object], rows: Sequence[TraceRow]) -> None:
    """Write a trace file (header line, TRACE_COLUMNS, one row per step) atomically."""
    lines = [format_meta(meta), ",".join(TRACE_COLUMNS)]
    lines += [
        f"{r.step},{r.tic},{r.action},{r.action_name},{r.top_module},{r.score:g}" for r in rows
    ]
    write_bytes(path, ("\n".join(lines) + "\n").encode())


def default_trace_path(demo: str | Path) -> Path:
    """`DIR/seed0-ep3.lmp` -> `DIR/seed0-ep3.trace.csv`."""
    demo = Path(demo)
    stem = demo.name[: -len(".lmp")] if demo.name.endswith(".lmp") else demo.name
    return demo.with_name(stem + ".trace.csv")
