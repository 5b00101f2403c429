"""Progress of a run: a live rich table on a terminal, plain lines otherwise.

Counts learning steps for a training run and episodes for an evaluate run (`unit`).
A row shows its seed's first report at once (the evaluation before training too);
while a seed's rate is unknown its ETA is blank, never 0:00:00.
"""

from __future__ import annotations

import sys
import time

from rich.console import Console
from rich.live import Live
from rich.table import Table

from qdcli.errors import QdError
from qdcli.run.loop.progress import Progress


class _Row:
    def __init__(self, p: Progress) -> None:
        self.t0 = time.monotonic()
        self.step0 = p.step
        self.last_score: float | None = None
        self.last_eval: float | None = None
        self.update(p)

    def update(self, p: Progress) -> None:
        self.p = p
        if p.last_score is not None:
            self.last_score = p.last_score
        if p.last_eval is not None:
            self.last_eval = p.last_eval

    def rate(self) -> float:
        """Steps (episodes) per second since this seed's first report; 0.0: not known yet."""
        dt = time.monotonic() - self.t0
        return (self.p.step - self.step0) / dt if dt > 0 else 0.0

    def phase(self) -> str:
        """What the seed does now: its phase, or the evaluation in progress."""
        if self.p.done:
            return "done"
        return f"{self.p.phase}: {self.p.note}" if self.p.note else self.p.phase


class RunDisplay:
    """Feed it Progress records; use as a context manager around the run."""

    def __init__(
        self,
        title: str,
        seeds: list[int],
        totals: int,
        *,
        plain: bool | None = None,
        interval_s: float = 10.0,
        unit: str = "steps",
    ) -> None:
        self.title = title
        self.unit = unit  # what Progress.step counts: "steps", or "episodes" (evaluate)
        self.rows: dict[int, _Row] = {}
        self.seeds = seeds
        self.totals = totals
        self.console = Console(stderr=False, markup=False)
        self.plain = (not self.console.is_terminal) if plain is None else plain
        self.interval_s = interval_s
        self._last_print = 0.0
        self._live: Live | None = None
        self._t0 = time.monotonic()

    def __enter__(self) -> RunDisplay:
        if not self.plain:
            self._live = Live(self._table(), console=self.console, refresh_per_second=4)
            self._live.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self._live is not None:
            self._live.update(self._table())
            self._live.__exit__(*exc)
        elif not isinstance(exc[1], QdError):  # a refused run says only its one line
            self._print_line(force=True)

    def __call__(self, p: Progress) -> None:
        row = self.rows.get(p.seed)
        if row is None:
            self.rows[p.seed] = _Row(p)
        else:
            row.update(p)
        if self._live is not None:
            self._live.update(self._table())
        else:
            self._print_line()

    def _table(self) -> Table:
        t = Table(title=self.title, expand=False)
        for col in (
            "seed",
            "phase",
            self.unit,
            f"{self.unit}/s",
            "ETA",
            "episodes",
            "last score",
            "last eval",
        ):
            t.add_column(col, justify="right")
        done = 0
        for seed in self.seeds:
            r = self.rows.get(seed)
            if r is None:
                t.add_row(str(seed), "waiting", "", "", "", "", "", "")
                continue
            p = r.p
            done += p.step - r.step0
            rate = r.rate()
            eta = _fmt_eta((p.total - p.step) / rate) if rate > 0 and not p.done else ""
            t.add_row(
                str(seed),
                r.phase(),
                f"{p.step:,}/{p.total:,}",
                f"{rate:,.0f}" if rate > 0 else "",
                eta,
                str(p.episodes),
                _fmt(r.last_score),
                _fmt(r.last_eval),
            )
        t.add_section()
        elapsed = time.monotonic() - self._t0
        rate = done / elapsed if elapsed > 0 else 0.0
        finished = sum(r.p.step for r in self.rows.values())
        left = self.totals - finished
        eta = _fmt_eta(left / rate) if rate > 0 and left > 0 else ""
        shown = f"{rate:,.0f}" if rate > 0 else ""
        t.add_row("all", "", f"{finished:,}/{self.totals:,}", shown, eta, "", "", "")
        return t

    def _print_line(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_print < self.interval_s:
            return
        self._last_print = now
        done = sum(r.p.step for r in self.rows.values())
        finished = sum(r.p.done for r in self.rows.values())
        evals = [r.last_eval for r in self.rows.values() if r.last_eval is not None]
        mean_eval = f" mean last eval {sum(evals) / len(evals):.1f}" if evals else ""
        busy = sorted({r.p.note for r in self.rows.values() if r.p.note and not r.p.done})
        now = f" ({', '.join(busy)})" if busy else ""
        print(
            f"[{self.title}] {done:,}/{self.totals:,} {self.unit}, {finished}/{len(self.seeds)} "
            f"seeds done{mean_eval}{now}",
            file=sys.stdout,
            flush=True,
        )


def _fmt(x: float | None) -> str:
    return "" if x is None else f"{x:.1f}"


def _fmt_eta(s: float) -> str:
    s = int(s)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"
