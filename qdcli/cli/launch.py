"""A plan on the command line: printed before anything starts (runs, seeds, steps,
evaluation episodes, and the time estimate from this machine's measured speed), then
executed with the live display; Ctrl-C says the command that resumes it."""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass

import typer
from rich.console import Console

from qdcli.cli.display import RunDisplay, fitted_table
from qdcli.run.bench.speed import Speed
from qdcli.run.folder.lock import hold_run_lock
from qdcli.run.planning.plan import PlanCost, RunPlan, check_plan
from qdcli.run.planning.run_dir import check_run_dir
from qdcli.run.workers.backends import available_cores
from qdcli.run.workers.execute import execute


@dataclass(frozen=True)
class PlanRow:
    run: str
    method: str
    cost: PlanCost
    after: str = ""  # the run it starts from or plays (experiment grids)
    state: str = "new"  # new | resume | done | partial k/n


def fmt_duration(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def console() -> Console:
    """Wide enough for a plan's table when printing to a file or pipe (rich: 80)."""
    out = Console(markup=False)
    return out if out.is_terminal else Console(markup=False, width=120)


def say_measuring(line: str) -> None:
    """What the plan says while the speed measurement (and the first compile) runs."""
    typer.echo(f"{line} ...", err=True)


def print_plan(
    title: str,
    rows: list[PlanRow],
    *,
    workers: int | None,
    speed: Speed,
    eval_episode_steps: int,
    backend: str = "local",
) -> float:
    """Print the plan's table and its estimate; returns the estimated seconds. Runs
    already done cost nothing; workers=None (ray): one wave of every seed."""
    with_after = any(r.after for r in rows)  # only grids have runs that start from others
    header = ["run", "method", *(["after"] if with_after else []), "seeds", "steps/seed",
              "eval eps/seed", "state", "est."]  # fmt: skip
    cells = []
    total = train_steps = eval_steps = 0.0
    for r in rows:
        c = r.cost
        est = (
            0.0 if r.state == "done" else c.seconds(workers, speed.steps_per_s, eval_episode_steps)
        )
        if r.state != "done":
            train_steps += c.seeds * c.steps_per_seed
            eval_steps += c.seeds * c.eval_episodes_per_seed * eval_episode_steps
        total += est
        cells.append([
            r.run,
            r.method,
            *((r.after,) if with_after else ()),
            str(c.seeds),
            f"{c.steps_per_seed:,}",
            f"{c.eval_episodes_per_seed:,}",
            r.state,
            fmt_duration(est) if est else "",
        ])  # fmt: skip
    table = fitted_table(title, header, cells, text={"run", "method", "after", "state"})
    console().print(table)
    most = max((r.cost.seeds for r in rows), default=1)
    parallel = "every seed at once" if workers is None else f"{min(workers, most)} parallel seeds"
    cores = len(available_cores())
    say(
        f"estimated {fmt_duration(total)}: backend {backend}, {parallel}, "
        f"{cores} cores available here; "
        f"{speed.steps_per_s:,.0f} steps/s per worker ({speed.basis}); "
        f"an evaluation episode counted as {eval_episode_steps} steps"
    )
    if train_steps and eval_steps > train_steps:
        say(
            f"note: evaluation (about {eval_steps:,.0f} steps) costs more than the training "
            f"itself ({train_steps:,.0f} steps); --eval-every and --eval-episodes set how much"
        )
    return total


def say(text: str) -> None:
    """A long plain line: on a terminal wrapped between words (a terminal would cut a
    word in two), to a file or pipe as one line."""
    out = console()
    out.print(text, soft_wrap=not out.is_terminal, highlight=False)


def check(plan: RunPlan, *, resume: bool, hold: bool) -> None:
    """Everything that would stop the plan in its first seconds, before anything is
    printed or written: missing WADs, starting weights, the run folder. hold: a run to
    resume is locked now (lock.py), so that a run another qd process holds is refused
    with its one line before the plan is printed (a --dry-run takes no lock)."""
    check_plan(plan)
    if resume and hold and plan.run_dir.is_dir():
        hold_run_lock(plan.run_dir, ["qd", *sys.argv[1:]])
    check_run_dir(plan, resume=resume)


class Stopped(KeyboardInterrupt):
    """SIGTERM or SIGHUP (a closed terminal, `kill`, a batch system's time limit) taken
    as Ctrl-C: the run stops the same way, at whatever it was doing (its checkpoints
    stay), and says how to resume."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def stop_signals_interrupt() -> Iterator[None]:
    """SIGTERM and SIGHUP raise `Stopped` in the main thread while the block runs."""

    def stop(signum, _frame):
        raise Stopped(signum)

    if threading.current_thread() is not threading.main_thread():
        yield  # only the main thread may set handlers (a library caller's thread)
        return
    before = {sig: signal.signal(sig, stop) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


def run_with_display(
    plan: RunPlan,
    *,
    resume: bool,
    workers: int | None,
    backend: str,
    address: str | None,
    resume_hint: str,
    title: str | None = None,
    eval_cost: int = 0,
) -> None:
    """`execute.execute` with the live display: makes (or checks, on resume) the plan's
    run folder and runs its tasks. On Ctrl-C: one line with `resume_hint`, exit 130.
    eval_cost: the steps an evaluation episode counts as in the live ETA (the plan's)."""
    check(plan, resume=resume, hold=True)
    unit = "episodes" if plan.method == "evaluate" else "steps"
    try:
        title = title or plan.run_dir.name
        with (
            stop_signals_interrupt(),
            RunDisplay(title, plan.seeds, plan.work, unit=unit, eval_cost=eval_cost) as display,
        ):
            execute(
                plan,
                display,
                resume=resume,
                argv=["qd", *sys.argv[1:]],
                workers=workers,
                backend=backend,
                address=address,
            )
    except KeyboardInterrupt as err:
        signum = err.signum if isinstance(err, Stopped) else signal.SIGINT
        how = (
            "interrupted"
            if signum == signal.SIGINT
            else f"stopped by {signal.Signals(signum).name}"
        )
        typer.echo(
            f"\n{how}: {plan.run_dir} keeps its finished seeds and checkpoints; "
            f"continue with: {resume_hint}",
            err=True,
        )
        raise typer.Exit(128 + signum) from None
    typer.echo(f"run {plan.run_dir} complete: {len(plan.seeds)} seeds")
