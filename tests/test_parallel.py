"""Backends: local pool and Ray give the same logs; a killed worker resumes from its
checkpoint on both; core slots; worker scaling of `qd bench`."""

from __future__ import annotations

import os
import re
import signal
import sys
import threading
import time
from pathlib import Path

import pytest
from same_run import assert_same_run, frames
from typer.testing import CliRunner

from qdcli.cli.app import app
from qdcli.config import load_config
from qdcli.errors import QdError
from qdcli.run.bench.bench import measure_workers, parse_workers, run_scaling
from qdcli.run.folder.checkpoint import checkpoint_path, load_checkpoint
from qdcli.run.machine import cores
from qdcli.run.workers import backends as parallel
from qdcli.run.workers.ship import STAGING_ENV
from qdcli.world.engine_guard import engines_of

REPO = Path(__file__).resolve().parent.parent
runner = CliRunner()

# Short map timeouts (tics): every episode ends within 100 steps, so evaluations on
# validation stay cheap and a run of a few hundred steps has several episodes.
TINY = f"""
base = "{REPO / "experiments" / "quick.toml"}"
checkpoint_every = 200
[maps.deathmatch_practice]
timeout = 300
[maps.validation]
timeout = 300
"""
ARGS = ("--seeds", "2", "--steps", "1200", "--eval-every", "600", "--eval-episodes", "1")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cfg") / "tiny.toml"
    path.write_text(TINY)
    return path


@pytest.fixture(scope="module")
def worker_root(tmp_path_factory) -> Path:
    """Where Ray workers stage their seed folders: not the driver's results folder."""
    return tmp_path_factory.mktemp("worker-root")


@pytest.fixture(scope="module")
def ray_instance(worker_root):
    """One local Ray instance (2 CPUs) for the whole module: start-up costs seconds.
    Its workers write under their own root, as on nodes without a shared folder."""
    ray = pytest.importorskip("ray")
    ray.init(
        num_cpus=2,
        runtime_env={"env_vars": {STAGING_ENV: str(worker_root)}},
        include_dashboard=False,
        log_to_driver=False,
        logging_level="ERROR",
        object_store_memory=100 * 1024**2,
    )
    yield ray
    ray.shutdown()


def train(cfg: Path, results: Path, name: str, *extra: str) -> Path:
    args = ["train", "--config", cfg, "--results", results, "--name", name, *ARGS, *extra]
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    return results / name


@pytest.fixture(scope="module")
def reference(tiny, tmp_path_factory) -> Path:
    """2 seeds on the local backend, uninterrupted."""
    return train(tiny, tmp_path_factory.mktemp("ref"), "ref", "--workers", "2")


@pytest.mark.engine
def test_the_reference_run_is_a_real_run(reference):
    eps, evs = frames(reference)
    assert set(eps.seed) == {0, 1}
    assert eps.groupby("seed").step_end.max().tolist() == [1200, 1200]
    assert (eps.steps <= 100).all()  # the 300-tic timeout: 100 steps per episode at most
    assert sorted(set(evs.train_step)) == [0, 600, 1200]
    assert len(evs) == 2 * 3


@pytest.mark.engine
def test_ray_gives_the_same_logs_and_weights_as_local(
    ray_instance, worker_root, reference, tiny, tmp_path
):
    run = train(tiny, tmp_path, "ray", "--backend", "ray")
    assert sorted(p.name for p in run.iterdir()) == ["run.lock", "run.toml", "seed=0", "seed=1"]
    for seed in (0, 1):  # written in the workers' own folder, shipped back by the driver
        events = (run / f"seed={seed}" / "events.log").read_text()
        assert f"in {worker_root}/ray-seed{seed}-" in events, events
        names = sorted(p.name for p in (run / f"seed={seed}").iterdir())
        curves = [n for n in names if n.startswith("events.out.tfevents.")]  # live curves
        assert len(curves) == 1 and sorted(set(names) - set(curves)) == [
            "checkpoint.npz", "episodes.parquet", "evals.parquet", "events.log", "weights.npz"
        ]  # fmt: skip
    assert list(worker_root.iterdir()) == []  # staging folders removed
    assert_same_run(reference, run)
    eps, _ = frames(run)
    assert len(eps) == len(frames(reference)[0]) >= 2 * 12  # several episodes per seed


def _resumed_step(run: Path, seed: int) -> int:
    """The step of the checkpoint a worker resumed from (events.log of the seed)."""
    text = (run / f"seed={seed}" / "events.log").read_text()
    found = re.findall(r"resuming from checkpoint at step (\d+)", text)
    assert found, text
    return int(found[0])


def _worker_pid(run: Path, seed: int) -> int:
    """The pid of the worker running `seed`, from the line it writes when it starts."""
    text = (run / f"seed={seed}" / "events.log").read_text()
    return int(re.findall(r" pid (\d+) core", text)[-1])


def _kill_worker_after_first_checkpoint(run: Path, seed: int, killed: dict) -> None:
    """SIGKILL the worker of `seed` once it has checkpointed some training (step >= 200,
    not done). Records the pid and the checkpoint's step in `killed`."""
    path = checkpoint_path(run / f"seed={seed}")
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        ckpt = load_checkpoint(path) if path.exists() else None
        if ckpt is not None and ckpt.done:
            return
        if ckpt is not None and ckpt.phase_step >= 200:
            pid = _worker_pid(run, seed)
            os.kill(pid, signal.SIGKILL)
            killed.update(pid=pid, step=ckpt.phase_step)
            return
        time.sleep(0.01)


@pytest.mark.engine
@pytest.mark.parametrize("backend", ["local", "ray"])
def test_a_killed_worker_resumes_from_its_checkpoint(backend, request, reference, tiny, tmp_path):
    if backend == "ray":
        request.getfixturevalue("ray_instance")
    killed: dict = {}
    killer = threading.Thread(
        target=_kill_worker_after_first_checkpoint, args=(tmp_path / "cut", 1, killed)
    )
    killer.start()
    run = train(tiny, tmp_path, "cut", "--backend", backend, "--workers", "2")
    killer.join()
    assert killed, "the worker was not killed before its seed finished"
    step = _resumed_step(run, 1)
    # From its last checkpoint (one every 200 steps), not from step 0.
    assert 200 <= killed["step"] <= step < 1200
    assert_same_run(reference, run)  # nothing lost, nothing duplicated
    # The dead worker's engines did not outlive it (its watchdog killed them).
    assert engines_of(killed["pid"]) == []


def test_ray_missing_is_one_clear_line(tiny, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    args = ["train", "--config", tiny, "--results", tmp_path, "--name", "x", *ARGS]
    result = runner.invoke(app, [str(a) for a in [*args, "--backend", "ray"]])
    assert result.exit_code == 2
    assert result.output.strip() == f"qd: error: {parallel.RAY_MISSING}"
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (("--backend", "dask"), "--backend: expected one of local, ray, got 'dask'"),
        (("--address", "auto"), "--address only applies with --backend ray"),
    ],
)
def test_bad_backend_options_are_refused_before_anything_is_written(tiny, tmp_path, extra, message):
    args = ["train", "--config", tiny, "--results", tmp_path, "--name", "x", *ARGS, *extra]
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 2
    assert result.output.strip() == f"qd: error: {message}"
    assert not (tmp_path / "x").exists()


def test_core_slots_are_exclusive_and_released(tmp_path, monkeypatch):
    monkeypatch.setattr(cores, "core_slot_dir", lambda: tmp_path)
    mine = cores.available_cores()
    before = os.sched_getaffinity(0)
    with cores.core_slot(mine[:2]) as a:
        assert a == mine[0] and os.sched_getaffinity(0) == {a}
        with cores.core_slot(mine[:2]) as b:
            assert b == mine[1] and os.sched_getaffinity(0) == {b}
            with cores.core_slot(mine[:2]) as c:
                assert c is None  # both slots held: nothing to pin to
    assert os.sched_getaffinity(0) == before
    with cores.core_slot(mine[:2]) as again:
        assert again == mine[0]  # released on exit


def test_parse_workers():
    assert parse_workers("2,1,2") == [1, 2]
    n = len(cores.available_cores())
    for bad, msg in [("0", ">= 1"), ("a", "comma-separated"), (str(n + 1), f"only {n} cores")]:
        with pytest.raises(QdError, match=msg):
            parse_workers(bad)


@pytest.mark.engine
def test_scaling_reports_aggregate_and_efficiency():
    cfg = load_config(REPO / "experiments" / "quick.toml")
    rows = run_scaling(cfg, "deathmatch_practice", 300, [1, 2])
    assert [r["workers"] for r in rows] == [1, 2]
    single = rows[0]["steps_per_s"]
    assert rows[0]["efficiency"] == 1.0
    assert rows[1]["efficiency"] == pytest.approx(rows[1]["steps_per_s"] / (2 * single), abs=1e-3)
    # It ran and counted steps; how fast is qd bench's to say (a suite on both cores
    # leaves a 300-step run with its engine start at any speed).
    assert all(r["steps_per_s"] > 0 for r in rows)
    assert len(rows[1]["worker_steps_per_s"]) == 2


def test_scaling_refuses_more_workers_than_cores_instead_of_waiting():
    cfg = load_config(REPO / "experiments" / "quick.toml")
    n = len(os.sched_getaffinity(0)) + 1
    with pytest.raises(QdError, match=f"{n} workers, but only {n - 1} cores"):
        measure_workers(cfg, "deathmatch_practice", 300, n)
