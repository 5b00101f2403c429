"""A drawn figure and its data, and writing both: images plus `<stem>.parquet`/`.csv`.

Every figure function returns `Drawn` (stem, Figure, tidy DataFrame of exactly the numbers
drawn), so tests check numbers and artists without touching the disk.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure

from qdcli.analysis import plots
from qdcli.atomic import write_bytes
from qdcli.errors import QdError

FORMATS = ("png", "svg", "pdf")


@dataclass
class Drawn:
    """One figure and the tidy table of the numbers it shows."""

    stem: str
    figure: Figure
    data: pd.DataFrame


@dataclass
class PlotResult:
    files: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # things the user should know


def parse_formats(text: str) -> tuple[str, ...]:
    fmts = tuple(dict.fromkeys(f.strip().lower() for f in text.split(",") if f.strip()))
    bad = [f for f in fmts if f not in FORMATS]
    if not fmts or bad:
        raise QdError(
            f"--format: expected a comma-separated subset of {','.join(FORMATS)}, got {text!r}"
        )
    return fmts


def write_drawn(drawn: Sequence[Drawn], out: Path, formats: Sequence[str]) -> list[Path]:
    """Save every figure as <out>/<stem>.<fmt> and its data as <stem>.parquet and .csv."""
    out = Path(out)
    written: list[Path] = []
    for d in drawn:
        written += plots.save(d.figure, out / d.stem, formats)
        buf = io.BytesIO()
        d.data.to_parquet(buf, index=False)
        for suffix, payload in (
            (".parquet", buf.getvalue()),
            (".csv", d.data.to_csv(index=False).encode()),
        ):
            target = out / f"{d.stem}{suffix}"
            write_bytes(target, payload)
            target.chmod(0o644)
            written.append(target)
    return written
