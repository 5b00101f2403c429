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

PHASE_WIDTH = 17  # the longest method name, finetune_modules (a longer name: an ellipsis)


class _Row:
    def __init__(self, p: Progress, eval_cost: int) -> None:
        self.eval_cost = eval_cost
        self.t0 = time.monotonic()
        self.step0 = p.step
        self.work0 = self.work(p)
        self.last_score: float | None = None
        self.last_eval: float | None = None
        self.update(p)

    def update(self, p: Progress) -> None:
        self.p = p
        if p.last_score is not None:
            self.last_score = p.last_score
        if p.last_eval is not None:
            self.last_eval = p.last_eval

    def work(self, p: Progress) -> int:
        """What the ETA counts: learning steps and evaluation episodes, an episode
        costing `eval_cost` steps (the plan's assumption)."""
        return p.step + p.eval_done * self.eval_cost

    def total_work(self) -> int:
        return self.p.total + self.p.eval_total * self.eval_cost

    def rate(self) -> float:
        """Steps (episodes) per second since this seed's first report; 0.0: not known yet."""
        dt = time.monotonic() - self.t0
        return (self.p.step - self.step0) / dt if dt > 0 and not self.p.done else 0.0

    def work_rate(self) -> float:
        dt = time.monotonic() - self.t0
        return (self.work(self.p) - self.work0) / dt if dt > 0 and not self.p.done else 0.0

    def eta_s(self) -> float | None:
        """Seconds left (training and evaluation), None while the rate is not known."""
        rate = self.work_rate()
        return (self.total_work() - self.work(self.p)) / rate if rate > 0 else None

    def phase(self) -> str:
        return "done" if self.p.done else self.p.phase

    def progress(self) -> str:
        """Steps done of the total, or what the seed does in between (an evaluation's
        episodes, starting): the phase column keeps its width."""
        p = self.p
        if p.done:
            return _count(p.total)
        return p.note or f"{_count(p.step)}/{_count(p.total)}"


class RunDisplay:
    """Feed it Progress records; use as a context manager around the run. The live
    table fits 80 columns and keeps its width while phases change."""

    def __init__(
        self,
        title: str,
        seeds: list[int],
        totals: int,
        *,
        plain: bool | None = None,
        interval_s: float = 10.0,
        unit: str = "steps",
        eval_cost: int = 0,
    ) -> None:
        self.title = title
        self.unit = unit  # what Progress.step counts: "steps", or "episodes" (evaluate)
        self.eval_cost = eval_cost  # steps an evaluation episode counts as in the ETA
        self.rows: dict[int, _Row] = {}
        self.seeds = seeds
        self.totals = totals
        self.console = Console(stderr=False, markup=False)
        self.plain = (not self.console.is_terminal) if plain is None else plain
        self.interval_s = interval_s
        self._last_print = 0.0
        self._live: Live | None = None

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
            self.rows[p.seed] = _Row(p, self.eval_cost)
        else:
            row.update(p)
        if self._live is not None:
            self._live.update(self._table())
        else:
            self._print_line()

    def _table(self) -> Table:
        t = Table(title=self.title, box=None, expand=False, pad_edge=False)  # 79 columns
        rate_head = "steps/s" if self.unit == "steps" else "ep/s"
        for head, width in zip(
            ("seed", "phase", self.unit, rate_head, "ETA", "score", "eval"),
            (4, PHASE_WIDTH, 12, 7, 8, 7, 7),
            strict=True,
        ):
            left = head == "phase"
            t.add_column(
                head, justify="left" if left else "right", min_width=width, max_width=width,
                no_wrap=True, overflow="ellipsis",
            )  # fmt: skip
        for seed in self.seeds:
            r = self.rows.get(seed)
            if r is None:
                t.add_row(str(seed), "waiting", "", "", "", "", "")
                continue
            p, rate, eta = r.p, r.rate(), r.eta_s()
            t.add_row(
                str(seed),
                r.phase(),
                r.progress(),
                f"{rate:,.0f}" if rate > 0 else "",
                _fmt_eta(eta) if eta is not None and not p.done else "",
                _fmt(r.last_score),
                _fmt(r.last_eval),
            )
        t.add_section()
        done = f"{_count(self._done())}/{_count(self.totals)}"
        t.add_row("all", "", done, *self._all_rate_eta(), "", "")
        return t

    def _done(self) -> int:
        return sum(r.p.step for r in self.rows.values())

    def _all_rate_eta(self) -> tuple[str, str]:
        """The run's rate (the sum of its running seeds') and ETA: the work left over
        the work rate of the seeds running now (seeds wait for a free worker)."""
        running = [r for r in self.rows.values() if not r.p.done]
        rate = sum(r.rate() for r in running)
        work_rate = sum(r.work_rate() for r in running)
        left = sum(r.total_work() - r.work(r.p) for r in running)
        waiting = [s for s in self.seeds if s not in self.rows]
        if waiting and running:  # a waiting seed plays all of a running seed's work
            left += len(waiting) * max(r.total_work() for r in running)
        shown = f"{rate:,.0f}" if rate > 0 else ""
        eta = _fmt_eta(left / work_rate) if work_rate > 0 and left > 0 else ""
        return shown, eta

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
        eta = self._all_rate_eta()[1]
        eta = f", ETA {eta}" if eta else ""
        print(
            f"[{self.title}] {done:,}/{self.totals:,} {self.unit}, {finished}/{len(self.seeds)} "
            f"seeds done{eta}{mean_eval}{now}",
            file=sys.stdout,
            flush=True,
        )


def _count(n: int) -> str:
    """A step count in at most 6 characters: 9,999, 12.3k, 1.50M."""
    if n < 10_000:
        return f"{n:,}"
    if n < 1_000_000:
        return f"{n / 1000:.1f}k" if n < 100_000 else f"{n / 1000:.0f}k"
    return f"{n / 1e6:.2f}M" if n < 10_000_000 else f"{n / 1e6:.1f}M"


def _fmt(x: float | None) -> str:
    return "" if x is None else f"{x:.1f}"


def _fmt_eta(s: float) -> str:
    s = int(s)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def fitted_table(title: str, header: list[str], rows: list[list[str]], text: set[str]) -> Table:
    """A table that fits a terminal down to 80 columns without cutting a number: the
    columns not in `text` keep their width on one line; text folds onto more lines."""
    table = Table(title=title)
    for j, head in enumerate(header):
        widest = max((len(row[j]) for row in rows), default=0)
        is_text = head in text
        table.add_column(
            head, justify="left" if is_text else "right", no_wrap=not is_text,
            overflow="fold", min_width=min(widest, 10) if is_text else max(widest, 1),
        )  # fmt: skip
    for row in rows:
        table.add_row(*row)
    return table
