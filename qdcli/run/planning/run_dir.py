"""A plan's run folder: refused when it exists (unless resuming) or when the run to
resume is not this plan's, and created with its run.toml."""

from __future__ import annotations

import shlex
import time
from pathlib import Path

from qdcli.agent.weights import load_weights
from qdcli.atomic import remove_stale_temps
from qdcli.errors import QdError
from qdcli.run.folder.checkpoint import checkpoint_path, load_checkpoint
from qdcli.run.folder.event_log import EVENTS_FILE
from qdcli.run.folder.lock import LOCK_NAME, claim_new_run_dir, hold_run_lock, release_run_lock
from qdcli.run.folder.logs import EPISODES, EVALS, log_path, seed_dir, verify_log
from qdcli.run.folder.run_toml import (
    RUN_TOML,
    RunToml,
    git_commit,
    has_run_toml,
    package_versions,
    read_run_toml,
    stored_form,
    write_run_toml,
)
from qdcli.run.planning.plan import RunPlan


def check_run_dir(plan: RunPlan, *, resume: bool) -> None:
    """Refuse an existing run folder (unless resuming), or a run to resume that is not
    this plan's: a different method, seeds, modules, --from run or config. Takes no
    lock (a --dry-run calls it too); `prepare_run_dir` checks again under the lock."""
    if plan.run_dir.exists() and not resume:
        raise QdError(
            f"{plan.run_dir}: run already exists (use --resume to continue it, "
            "or --name for a new run)"
        )
    if resume:
        if not has_run_toml(plan.run_dir):
            raise QdError(f"{plan.run_dir}: no run to resume (no run.toml)")
        stored = read_run_toml(plan.run_dir)
        difference = run_difference(stored, plan)
        if difference:
            started = stored.run.get("command")
            how = f"; it was started as: {started}" if started else ""
            raise QdError(f"{plan.run_dir}: cannot resume with other options: {difference}{how}")


def run_difference(stored: RunToml, plan: RunPlan) -> str | None:
    """Why `plan` is not the run `stored` describes, or None: first what defines a run
    besides its config (the method, the seeds and the plan's facts: pretrain's modules,
    finetune's --from run, an evaluation's weights and map), then the config."""
    identity = {"method": plan.method, "seeds": plan.seeds, **plan.meta}
    for key, now in identity.items():
        was = stored.run.get(key)
        if key in ("from", "weights") and isinstance(was, str) and isinstance(now, str):
            was, now = str(Path(was).resolve()), str(Path(now).resolve())
        if was != now:
            return f"{key} (run: {was!r}, now: {now!r})"
    found = first_difference(stored.comparable_config, stored_form(plan.config))
    return f"config {found}" if found else None


def first_difference(stored: object, now: object, key: str = "") -> str | None:
    """The first dotted key where two TOML-shaped values differ, with both values."""
    if isinstance(stored, dict) and isinstance(now, dict):
        for k in (*stored, *(k for k in now if k not in stored)):
            found = first_difference(stored.get(k), now.get(k), f"{key}.{k}" if key else k)
            if found:
                return found
        return None
    return None if stored == now else f"{key} (run: {stored!r}, now: {now!r})"


def prepare_run_dir(plan: RunPlan, *, resume: bool, argv: list[str]) -> None:
    """Create `results/<run>/run.toml`, or check it on --resume. Never overwrites."""
    if resume:
        if not has_run_toml(plan.run_dir):
            raise QdError(f"{plan.run_dir}: no run to resume (no run.toml)")
        hold_run_lock(plan.run_dir, argv)  # one writer per run (lock.py)
        check_run_dir(plan, resume=True)
        remove_stale_temps(plan.run_dir)  # a kill mid-write left them; we are the writer
        return
    claim_new_run_dir(plan.run_dir, argv)
    try:
        write_run_toml(plan.run_dir, _run_table(plan, argv), plan.config)
    except BaseException:  # a full disk: no half-made folder that can't start or resume
        discard_unstarted_run(plan.run_dir)
        raise


# What a new run's folder holds before any seed has produced something: a refused
# start (the engine refuses a map, a worker dies at once) leaves only these.
_BEFORE_ANY_RESULT = {RUN_TOML, LOCK_NAME}
_SEED_BEFORE_ANY_RESULT = {EVENTS_FILE}


def discard_unstarted_run(run_dir: Path) -> bool:
    """Remove a new run's folder if no seed has produced anything yet (only run.toml,
    run.lock, seeds' events.log and stale temporaries in it), so that the same command
    can be given again; returns whether it did. Anything else in it is kept."""
    run_dir = Path(run_dir)
    release_run_lock(run_dir)
    try:
        entries = list(run_dir.iterdir())
        seeds = [e for e in entries if e.name.startswith("seed=") and e.is_dir()]
        others = [e for e in entries if e not in seeds and not _is_temp(e)]
        if any(e.name not in _BEFORE_ANY_RESULT or not e.is_file() for e in others):
            return False
        for seed in seeds:
            if seed.is_symlink() or any(
                f.name not in _SEED_BEFORE_ANY_RESULT and not _is_temp(f) for f in seed.iterdir()
            ):
                return False
        for seed in seeds:
            for f in seed.iterdir():
                f.unlink()
            seed.rmdir()
        for e in entries:
            if e not in seeds:
                e.unlink()
        run_dir.rmdir()
    except OSError:
        return False  # a read-only or vanished folder: left as it is
    return True


def _is_temp(path: Path) -> bool:
    return path.name.startswith(".") and path.name.endswith(".tmp") and not path.is_dir()


def _run_table(plan: RunPlan, argv: list[str]) -> dict:
    return {
        "name": plan.run_dir.name,
        "method": plan.method,
        "seeds": [t.seed for t in plan.tasks],
        "command": shlex.join(argv),
        "config_file": str(plan.config.source),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "git_commit": git_commit(),
        "versions": package_versions(),
        **plan.meta,
    }


def seed_progress(run_dir: Path, method: str, seed: int) -> tuple[str, int]:
    """(done | running | missing, learning steps checkpointed) of one seed on disk.
    "running" = a checkpoint but not finished: running now, or interrupted. A done seed's
    logs and weights are read and checked: a corrupt one is a QdError line naming it."""
    if method == "evaluate":
        evals = log_path(run_dir, seed, EVALS)
        if not evals.is_file():
            return "missing", 0
        verify_log(evals, EVALS)  # a corrupt log is one line, never "done"
        return "done", 0
    folder = seed_dir(run_dir, seed)
    ckpt = load_checkpoint(checkpoint_path(folder))
    if ckpt is None:
        return "missing", 0
    if ckpt.done and (folder / "weights.npz").is_file():
        # Done only if what the seed left can be read: its logs and its weights.
        for table in (EPISODES, EVALS):
            if log_path(run_dir, seed, table).is_file():
                verify_log(log_path(run_dir, seed, table), table)
        load_weights(folder / "weights.npz")
        return "done", ckpt.total_step
    return "running", ckpt.total_step


def resume_state(plan: RunPlan) -> str:
    """The plan table's state of a run to resume: done (every seed is), partial k/n
    (k seeds are), else resume."""
    done = sum(seed_progress(plan.run_dir, plan.method, s)[0] == "done" for s in plan.seeds)
    if done == len(plan.seeds):
        return "done"
    return f"partial {done}/{len(plan.seeds)}" if done else "resume"
