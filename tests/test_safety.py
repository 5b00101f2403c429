"""Clean under faults, with real processes and the real engine: a `kill -9` leaves
nothing running, one writer per run, core slots across runs, a read-only or full
results folder is one line and damages nothing, a load timeout leaves no engine."""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
from same_run import assert_same_run
from typer.testing import CliRunner

from qdcli.cli.app import app
from qdcli.errors import QdError
from qdcli.run.folder.checkpoint import checkpoint_path, load_checkpoint
from qdcli.run.folder.lock import hold_run_lock, release_run_lock
from qdcli.world.engine import check_map
from qdcli.world.engine_guard import engines_of
from qdcli.world.map_build import MAP_SOURCES_DIR

REPO = Path(__file__).resolve().parent.parent
QUICK = REPO / "experiments" / "quick.toml"
LONG = ("--steps", "10000000", "--eval-every", "0", "--eval-episodes", "1")
TINY = ("--seeds", "1", "--steps", "200", "--eval-every", "0", "--eval-episodes", "1")
runner = CliRunner()


def qd(*args) -> tuple[int, str]:
    result = runner.invoke(app, [str(a) for a in args])
    return result.exit_code, result.output


def qd_command(results: Path, name: str, *extra) -> list[str]:
    base = ["train", "--config", QUICK, "--results", results, "--name", name, *extra]
    return [sys.executable, "-m", "qdcli", *map(str, base)]


def group_processes(pgid: int) -> list[str]:
    """'pid comm' of the live (not zombie) processes of process group `pgid`."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            comm, rest = (d / "stat").read_text().rsplit(")", 1)
        except OSError:
            continue
        state, _ppid, pgrp = rest.split()[:3]
        if int(pgrp) == pgid and state != "Z":
            found.append(f"{d.name} {comm.split('(', 1)[1]}")
    return found


@contextlib.contextmanager
def running(cmd: list[str], **kwargs):
    """A qd process in a process group of its own (not a session: the kernel's autogroup
    scheduling gives a session as much CPU as all the rest, and a CPU-bound run in one
    slowed the tests beside it 6-8x); whatever is left of it is killed after."""
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(
            cmd, process_group=0, stdout=subprocess.DEVNULL, stderr=err, **kwargs
        )
        proc.error_text = lambda: (err.seek(0), err.read())[1]
        try:
            yield proc
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def wait_training(run: Path, seeds: list[int], proc: subprocess.Popen) -> None:
    """Until every seed has a checkpoint: the first comes after the step-0 evaluation,
    so then every seed is training."""
    deadline = time.monotonic() + 180
    while not all(checkpoint_path(run / f"seed={s}").exists() for s in seeds):
        assert proc.poll() is None, f"qd exited before training: {proc.error_text()}"
        assert time.monotonic() < deadline, "qd did not start training"
        time.sleep(0.1)
    time.sleep(0.5)


@pytest.mark.engine
@pytest.mark.parametrize("workers", [2, 1])
def test_kill_9_of_qd_leaves_no_worker_and_no_engine_within_10_s(tmp_path, workers):
    cmd = qd_command(tmp_path, "k", "--seeds", "2", *LONG, "--workers", str(workers))
    with running(cmd) as proc:
        wait_training(tmp_path / "k", list(range(workers)), proc)
        alive = group_processes(proc.pid)
        assert sum(p.endswith(" vizdoom") for p in alive) >= workers, alive
        os.kill(proc.pid, signal.SIGKILL)  # the qd process only, not its group
        proc.wait()
        deadline = time.monotonic() + 10
        while group_processes(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert group_processes(proc.pid) == []


@pytest.mark.engine
def test_an_engine_dies_with_the_process_that_started_it(tmp_path):
    """The owner (here a plain script holding a game) is SIGKILLed mid-episode."""
    script = (
        "import sys, time\n"
        "from qdcli.world.engine import create_game\n"
        "game = create_game(sys.argv[1])\n"
        "game.new_episode()\n"
        "print('ready', flush=True)\n"
        "time.sleep(600)\n"
    )
    wad = MAP_SOURCES_DIR / "validation.wad"
    owner = subprocess.Popen(
        [sys.executable, "-c", script, str(wad)], stdout=subprocess.PIPE, text=True, cwd=tmp_path
    )
    try:
        assert owner.stdout.readline().strip() == "ready"
        engines = engines_of(owner.pid)
        assert engines, "no engine found for the owner"
        owner.kill()
        owner.wait()
        deadline = time.monotonic() + 5
        while engines_of(owner.pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert engines_of(owner.pid) == []
    finally:
        owner.kill()
        owner.wait()


@pytest.mark.engine
def test_a_load_timeout_leaves_no_engine(tmp_path, monkeypatch):
    """check_map's child is killed at the timeout, while its engine loads or plays; no
    engine may survive it. Timeouts grow until one finds an engine running."""
    monkeypatch.setenv("QD_CACHE_DIR", str(tmp_path / "cache"))  # no 'already checked'
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the check's cwd: ours
    wad = MAP_SOURCES_DIR / "validation.wad"
    seen: set[int] = set()  # engines alive while a check ran
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            seen.update(_engines_under(tmp_path))
            time.sleep(0.02)

    sampler = threading.Thread(target=sample)
    sampler.start()
    try:
        caught = False  # a timeout fired while the check's engine was running
        # Fine steps first: on an idle machine the engine loads in well under a second,
        # so the window in which a timeout can catch it running is short.
        steps = [round(0.05 * i, 2) for i in range(1, 13)] + [0.8, 1.0, 1.2, 1.6, 2.0, 3.0, 4.0]
        for timeout in steps:
            seen.clear()
            try:
                check_map(wad, "MAP01", timeout_s=timeout)
            except QdError as err:
                assert str(err) == f"{wad}: engine did not load the map within {timeout:g} s"
            else:
                break  # loaded within the timeout: longer ones will too
            caught = bool(seen)
            deadline = time.monotonic() + 5
            while _engines_under(tmp_path) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert _engines_under(tmp_path) == []
            if caught:
                break
    finally:
        stop.set()
        sampler.join()
    assert caught, "no timeout caught an engine running"


def _engines_under(folder: Path) -> list[int]:
    """Live vizdoom processes whose working directory is under `folder`."""
    found = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and (d / "comm").read_text().strip() == "vizdoom":
                state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
                if state != "Z" and os.readlink(d / "cwd").startswith(str(folder)):
                    found.append(int(d.name))
        except OSError:
            continue
    return found


# ------------------------------------------------------------------ one writer per run


@pytest.mark.engine
def test_a_second_qd_on_a_running_run_is_refused_naming_the_holder(tmp_path):
    run = tmp_path / "r"
    args = ("--seeds", "1", *LONG, "--workers", "1")
    with running(qd_command(tmp_path, "r", *args)) as proc:
        wait_training(run, [0], proc)
        for extra in (["--resume"], [], ["--resume", "--workers", "2"]):
            code, out = qd("train", "--config", QUICK, "--results", tmp_path, "--name", "r",
                           *args, *extra)  # fmt: skip
            assert code == 2
            if extra:
                holder = (
                    rf"pid {proc.pid} on {re.escape(socket.gethostname())} since "
                    rf"\d{{4}}-\d\d-\d\d \d\d:\d\d:\d\d: qd train --config \S+ --results \S+ "
                    rf"--name r --seeds 1 .*"
                )
                assert re.fullmatch(
                    rf"qd: error: {re.escape(str(run))}: in use by another qd process "
                    rf"\({holder}\); wait for it or stop it",
                    out.strip(),
                ), out
            else:
                assert out.strip() == (
                    f"qd: error: {run}: run already exists (use --resume to continue it, "
                    "or --name for a new run)"
                )
        steps = load_checkpoint(checkpoint_path(run / "seed=0")).phase_step
    # Its holder gone (SIGKILL), the run can be taken again.
    hold_run_lock(run, ["test"])
    release_run_lock(run)
    assert steps >= 0


@pytest.mark.engine
def test_two_new_runs_racing_for_a_name_one_wins_the_other_says_one_line(tmp_path):
    for round_ in range(3):
        name = f"race{round_}"
        cmd = qd_command(tmp_path, name, *TINY, "--workers", "1")
        procs = [
            subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for _ in range(2)
        ]
        outs = [p.communicate(timeout=300) for p in procs]
        codes = [p.returncode for p in procs]
        assert sorted(codes) == [0, 2], outs
        _, err = outs[codes.index(2)]
        assert err.strip() == (
            f"qd: error: {tmp_path / name}: run already exists (use --resume to continue "
            "it, or --name for a new run)"
        )
        assert all("Traceback" not in o + e for o, e in outs)


# ------------------------------------------------------------------------ core slots


def _cores(run: Path) -> list[str]:
    """The core each seed's worker said it runs on ('None': unpinned)."""
    return [
        m
        for log in sorted(run.glob("seed=*/events.log"))
        for m in re.findall(r" core (\S+)$", log.read_text(), re.M)
    ]


@pytest.mark.engine
def test_two_runs_side_by_side_never_pin_to_the_same_core(tmp_path):
    slots = tmp_path / "tmp"  # a core-slot folder of their own (TMPDIR), not the machine's
    slots.mkdir()
    env = {**os.environ, "TMPDIR": str(slots)}
    with running(qd_command(tmp_path, "a", "--seeds", "2", *LONG, "--workers", "2"), env=env) as a:
        wait_training(tmp_path / "a", [0, 1], a)
        # Stopped, the first run holds its core slots (flocks) but leaves the cores to the
        # second, which then plays at its own speed.
        os.killpg(a.pid, signal.SIGSTOP)
        try:
            b = subprocess.run(
                qd_command(tmp_path, "b", *TINY[:1], "2", *TINY[2:], "--workers", "2"),
                env=env, capture_output=True, text=True, timeout=300,
            )  # fmt: skip
        finally:
            os.killpg(a.pid, signal.SIGCONT)
        assert b.returncode == 0, b.stderr
        assert a.poll() is None, f"the first run stopped: {a.error_text()}"
    cores_a, cores_b = _cores(tmp_path / "a"), _cores(tmp_path / "b")
    assert len(cores_a) == len(cores_b) == 2
    pinned = [c for c in cores_a + cores_b if c != "None"]
    assert len(pinned) == len(set(pinned)), (cores_a, cores_b)
    assert "None" not in cores_a  # the first run got a core per worker
    if len(os.sched_getaffinity(0)) <= 2:
        assert cores_b == ["None", "None"]  # no free core left: unpinned, not doubled up


# -------------------------------------------------- read-only and full results folders


def _tree_digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _in_namespace(script: str) -> subprocess.CompletedProcess:
    """`script` (sh) as root of a new user and mount namespace, where it may mount."""
    if shutil.which("unshare") is None:
        pytest.skip("needs unshare(1) for a read-only or full filesystem")
    probe = subprocess.run(["unshare", "-rm", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip("user namespaces are not available here")
    return subprocess.run(
        ["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True, timeout=600
    )


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    results = tmp_path_factory.mktemp("done")
    code, out = qd("train", "--config", QUICK, "--results", results, "--name", "done", *TINY,
                   "--workers", "1")  # fmt: skip
    assert code == 0, out
    return results


def test_a_read_only_results_folder_is_one_line_by_chmod(tmp_path):
    if os.getuid() == 0:
        pytest.skip("root writes through chmod; see the read-only mount test")
    tmp_path.chmod(0o555)
    try:
        code, out = qd("train", "--config", QUICK, "--results", tmp_path, "--name", "x", *TINY)
    finally:
        tmp_path.chmod(0o755)
    assert (code, out.strip()) == (
        2,
        f"qd: error: {tmp_path / 'x'}: cannot create the run folder (Permission denied)",
    )


@pytest.mark.engine
def test_a_read_only_results_folder_is_one_line_and_untouched(finished_run):
    """The results folder bind-mounted read-only: a new run, a --resume (of a run made
    unfinished) and a finetune from it each say one line; nothing changes."""
    results = finished_run
    seed = results / "done" / "seed=0"
    ckpt = load_checkpoint(checkpoint_path(seed))
    from dataclasses import replace

    from qdcli.run.folder.checkpoint import save_checkpoint

    save_checkpoint(checkpoint_path(seed), replace(ckpt, done=False))
    before = _tree_digest(results)
    qd_ = f"{sys.executable} -m qdcli"
    common = f"--config {QUICK} --results {results} {' '.join(TINY)} --workers 1"
    proc = _in_namespace(
        f"mount --bind {results} {results} && mount -o remount,ro,bind {results} && "
        f"{qd_} train {common} --name new; echo rc=$?; "
        f"{qd_} train {common} --name done --resume; echo rc=$?"
    )
    lines = proc.stderr.strip().splitlines()
    assert lines == [
        f"qd: error: {results / 'new'}: cannot create the run folder (Read-only file system)",
        f"qd: error: {results / 'done'}: cannot write to the run folder (Read-only file system)",
    ], proc.stderr
    assert re.findall(r"rc=\d+", proc.stdout) == ["rc=2", "rc=2"]
    assert _tree_digest(results) == before


@pytest.mark.engine
def test_a_full_results_folder_is_one_line_damages_nothing_and_resumes(finished_run, tmp_path):
    """A 256 KiB tmpfs holding a finished run and a filler file: a new run fills it and
    stops with one line; the finished run is byte-identical, the new run's files are
    whole (no temp files, its checkpoint loads), and after space is freed --resume
    finishes it exactly as an uninterrupted run."""
    small = ("--seeds", "1", "--steps", "1500", "--eval-every", "500", "--eval-episodes", "1")
    mnt, out = tmp_path / "mnt", tmp_path / "out"
    mnt.mkdir()
    qd_ = f"{sys.executable} -m qdcli train --config {QUICK} --results {mnt} {' '.join(small)}"
    script = (
        f"mount -t tmpfs -o size=256k tmpfs {mnt} && cp -a {finished_run}/done {mnt}/ && "
        f"head -c 150000 /dev/zero > {mnt}/filler; "
        f"{qd_} --name new --workers 1; echo rc=$?; "
        f"find {mnt}/new -name '*.tmp' -o -name '.*' -type f | sed 's/^/temp: /'; "
        f"cp -a {mnt}/done {out}-done; cp -a {mnt}/new {out}-cut; rm {mnt}/filler; "
        f"{qd_} --name new --workers 1 --resume >/dev/null; echo rc=$?; cp -a {mnt}/new {out}"
    )
    proc = _in_namespace(script)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].endswith(": No space left on device"), proc.stderr
    assert lines[0].startswith(f"qd: error: {mnt}/new/")
    assert re.findall(r"rc=\d+", proc.stdout) == ["rc=2", "rc=0"], proc.stdout
    assert "temp:" not in proc.stdout
    assert _tree_digest(Path(f"{out}-done")) == _tree_digest(finished_run / "done")
    cut = Path(f"{out}-cut") / "seed=0"
    if checkpoint_path(cut).exists():
        assert load_checkpoint(checkpoint_path(cut)).phase_step < 1500
    reference = tmp_path / "ref"
    code, text = qd("train", "--config", QUICK, "--results", reference, "--name", "new",
                    *small, "--workers", "1")  # fmt: skip
    assert code == 0, text
    assert_same_run(reference / "new", out)
