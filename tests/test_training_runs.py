"""Training runs end to end with the real engine: logs, determinism, resume, bad input."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from same_run import assert_same_run, frames
from typer.testing import CliRunner

from qdcli.agent.weights import load_weights
from qdcli.cli.app import app
from qdcli.config import load_config
from qdcli.run.folder.event_log import read_events
from qdcli.run.folder.logs import read_run

QUICK = "experiments/quick.toml"
runner = CliRunner()


def qd(*args: str) -> tuple[int, str]:
    result = runner.invoke(app, [str(a) for a in args])
    return result.exit_code, result.output


def train(results: Path, name: str, *extra: str, method: str = "train") -> Path:
    code, out = qd(method, "--config", QUICK, "--results", results, "--name", name, *extra)
    assert code == 0, out
    return results / name


# One seed, 300 steps, evaluated only before and after, in this process.
TINY = (
    "--seeds",
    "1",
    "--steps",
    "300",
    "--eval-every",
    "0",
    "--eval-episodes",
    "1",
    "--workers",
    "1",
)
SMALL = ("--seeds", "2", "--steps", "1200", "--eval-every", "600", "--eval-episodes", "1")


@pytest.mark.engine
def test_train_logs_have_the_schema_and_sane_numbers(tmp_path):
    run = train(tmp_path, "t", *SMALL, "--workers", "1")
    eps, evs = frames(run)
    assert set(eps.seed) == {0, 1}
    for _, seed_eps in eps.groupby("seed"):
        # Episodes tile the step budget exactly: no gap, no overlap, last one cut at 1200.
        assert seed_eps.step_start.iloc[0] == 0
        assert (seed_eps.step_start.iloc[1:].to_numpy() == seed_eps.step_end.iloc[:-1]).all()
        assert seed_eps.step_end.iloc[-1] == 1200
        assert (seed_eps.steps == seed_eps.step_end - seed_eps.step_start).all()
    assert set(eps["map"]) == {"deathmatch_practice"}
    assert (eps.score == 100 * eps.kills).all()
    assert set(eps.end_reason) <= {"death", "timeout", "budget"}
    assert eps.reward.to_numpy() == pytest.approx(
        eps[[f"reward_{m}" for m in ("ammo", "health", "armor", "shooting", "exploration")]]
        .sum(axis=1)
        .to_numpy()
    )
    assert eps.epsilon.iloc[0] == pytest.approx(0.3)  # the train schedule's start
    # Evaluations at 0, 600 and 1200 steps, one validation episode each, per seed.
    assert sorted(set(evs.train_step)) == [0, 600, 1200]
    assert set(evs["map"]) == {"validation"}
    assert len(evs) == 2 * 3
    run_toml = (run / "run.toml").read_text()
    assert 'method = "train"' in run_toml and "git_commit" in run_toml and "vizdoom" in run_toml


@pytest.mark.engine
def test_same_seed_same_results_whatever_the_worker_count(tmp_path):
    one = train(tmp_path, "one", *SMALL, "--workers", "1")
    two = train(tmp_path, "two", *SMALL, "--workers", "2")
    assert_same_run(one, two)


@pytest.mark.engine
def test_rotation_cycles_maps_and_scores_each_by_its_rule(tmp_path):
    run = train(
        tmp_path,
        "r",
        "--seeds",
        "1",
        "--steps",
        "2500",
        "--eval-every",
        "0",
        "--eval-episodes",
        "1",
        "--workers",
        "1",
        method="rotate",
    )
    eps, _ = frames(run)
    # quick.toml rotates every episode, in the thesis's order.
    order = [
        "health_gathering",
        "ammo_gathering",
        "armor_gathering",
        "shooting_practice",
        "navigation_practice",
        "deathmatch_practice",
    ]
    assert list(eps["map"]) == [order[i % 6] for i in range(len(eps))]
    items = eps[eps["map"].str.endswith("gathering")]
    picked = items.pickups_health + items.pickups_ammo + items.pickups_armor
    assert (items.score == 10 * picked).all()
    shoot = eps[eps["map"] == "shooting_practice"]
    assert (shoot.score == 100 * shoot.kills - 10 * shoot.shots).all()


@pytest.mark.engine
def test_resume_after_sigkill_equals_an_uninterrupted_run(tmp_path):
    args = [
        "rotate",
        "--config",
        QUICK,
        "--results",
        str(tmp_path),
        "--seeds",
        "1",
        "--steps",
        "6000",
        "--eval-every",
        "2000",
        "--eval-episodes",
        "1",
        "--checkpoint-every",
        "500",
        "--workers",
        "1",
    ]
    reference = train(tmp_path, "ref", *args[5:], method="rotate")
    cmd = [sys.executable, "-m", "qdcli", *args, "--name", "cut"]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, process_group=0
    )
    ckpt = tmp_path / "cut" / "seed=0" / "checkpoint.npz"
    deadline = time.monotonic() + 120
    # Kill it once it has checkpointed past the first evaluation but is not done.
    while time.monotonic() < deadline and proc.poll() is None:
        if ckpt.exists() and ckpt.stat().st_size and _checkpoint_step(ckpt) >= 2500:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be interrupted"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    cut_at = _checkpoint_step(ckpt)
    assert 2500 <= cut_at < 6000
    code, out = qd(*args, "--name", "cut", "--resume")
    assert code == 0, out
    assert_same_run(reference, tmp_path / "cut")


def _checkpoint_step(path: Path) -> int:
    from qdcli.run.folder.checkpoint import load_checkpoint

    try:
        return load_checkpoint(path).phase_step
    except Exception:
        return -1


@pytest.mark.engine
def test_an_existing_run_is_refused_and_left_alone(tmp_path):
    run = train(
        tmp_path,
        "t",
        *TINY,
    )
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    code, out = qd(
        "train", "--config", QUICK, "--results", tmp_path, "--name", "t", "--steps", "300"
    )
    assert code == 2
    assert "already exists" in out and "Traceback" not in out
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["pretrain", "--module", "jumping"], "unknown module 'jumping'"),
        (["train", "--seeds", "0"], "--seeds: must be >= 1"),
        (["train", "--steps", "-5"], "steps"),
        (["train", "--seed-list", "1,x"], "--seed-list"),
        (["train", "--workers", "0"], "--workers"),
        (["finetune", "--from", "/nonexistent/run"], "not a run directory"),
        (["evaluate", "--weights", "/nonexistent.npz"], "no such run folder or weights file"),
        (["evaluate", "--weights", "README.md", "--map", "mars"], "unknown map 'mars'"),
        (["train", "--resume"], "--resume needs --name"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, message):
    code, out = qd(*args, "--config", QUICK, "--results", tmp_path)
    assert code == 2, out
    assert message in out
    assert "Traceback" not in out
    assert len(out.strip().splitlines()) == 1
    assert not any(tmp_path.iterdir())  # nothing was created


def test_corrupt_weights_file_is_refused(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file at all")
    code, out = qd(
        "evaluate",
        "--config",
        QUICK,
        "--weights",
        bad,
        "--results",
        tmp_path / "res",
        "--episodes",
        "1",
    )
    assert code == 2 and "corrupt weights file" in out
    assert not (tmp_path / "res").exists()


@pytest.mark.engine
def test_finetune_starts_from_the_pretrained_weights(tmp_path):
    pre = train(
        tmp_path,
        "pre",
        "--seeds",
        "2",
        "--steps",
        "300",
        "--eval-every",
        "0",
        "--eval-episodes",
        "1",
        "--workers",
        "1",
        method="pretrain",
    )
    eps, evs = frames(pre)
    assert list(dict.fromkeys(eps.phase)) == ["ammo", "health", "armor", "shooting", "exploration"]
    weights = load_weights(pre / "seed=0" / "weights.npz")
    assert set(weights.modules) == {"ammo", "health", "armor", "shooting", "exploration"}
    assert all(m.bias for m in weights.modules.values())

    code, out = qd(
        "evaluate",
        "--config",
        QUICK,
        "--weights",
        pre,
        "--episodes",
        "2",
        "--results",
        tmp_path,
        "--name",
        "pre-only",
        "--workers",
        "1",
    )
    assert code == 0, out
    fine = train(
        tmp_path,
        "fine",
        "--from",
        str(pre),
        "--seeds",
        "2",
        "--steps",
        "300",
        "--eval-every",
        "0",
        "--eval-episodes",
        "2",
        "--workers",
        "1",
        method="finetune",
    )
    _, fine_evs = frames(fine)
    start = fine_evs[fine_evs.train_step == 0].sort_values(["seed", "eval_episode"])
    only = read_run(tmp_path / "pre-only", "evals").sort_values(["seed", "eval_episode"])
    # The finetune's first evaluation is the pretrained-only agent, episode for episode.
    assert start.score.tolist() == only.score.tolist()
    assert start.steps.tolist() == only.steps.tolist()

    code, out = qd(
        "finetune",
        "--config",
        QUICK,
        "--from",
        pre,
        "--seeds",
        "3",
        "--results",
        tmp_path,
        "--name",
        "too-many",
    )
    assert code == 2 and "has no finished seed 2" in out
    assert not (tmp_path / "too-many").exists()


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if int((entry / "stat").read_text().split()[3]) == pid:
                    out.append(int(entry.name))
            except (OSError, IndexError):
                pass
    return out


@pytest.mark.engine
def test_an_engine_crash_restarts_the_game_from_the_last_checkpoint(tmp_path):
    args = [
        "train",
        "--config",
        QUICK,
        "--results",
        str(tmp_path),
        "--seeds",
        "1",
        "--steps",
        "5000",
        "--eval-every",
        "0",
        "--eval-episodes",
        "1",
        "--checkpoint-every",
        "500",
        "--workers",
        "1",
    ]
    reference = train(tmp_path, "ref", *args[5:])
    proc = subprocess.Popen(
        [sys.executable, "-m", "qdcli", *args, "--name", "crash"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    ckpt = tmp_path / "crash" / "seed=0" / "checkpoint.npz"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and _checkpoint_step(ckpt) < 1000:
        time.sleep(0.05)
    # The engine is a child process of the (single, inline) worker: kill it as a crash.
    engines = [
        c for c in _children(proc.pid) if Path(f"/proc/{c}/comm").read_text().strip() == "vizdoom"
    ]
    assert engines, "no engine process found"
    os.kill(engines[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=180)
    assert proc.returncode == 0, err
    events = read_events(tmp_path / "crash" / "seed=0")
    assert any("engine crash" in e and "restart 1" in e for e in events), events
    assert_same_run(reference, tmp_path / "crash")


def pretrain_shooting(tmp_path: Path) -> Path:
    """A tiny one-seed shooting pretrain run: weights to evaluate."""
    return train(
        tmp_path,
        "pre",
        "--module",
        "shooting",
        *TINY,
        method="pretrain",
    )


@pytest.mark.engine
def test_evaluate_plays_any_wad_and_refuses_weights_of_another_grid(tmp_path):
    pre = pretrain_shooting(tmp_path)
    weights = pre / "seed=0" / "weights.npz"
    # A user's own WAD (here one of ours, by path) is played by the full-task rules.
    code, out = qd(
        "evaluate",
        "--config",
        QUICK,
        "--weights",
        weights,
        "--map",
        "maps/shooting_practice.wad",
        "--episodes",
        "2",
        "--results",
        tmp_path,
        "--name",
        "own-wad",
        "--workers",
        "1",
    )
    assert code == 0, out
    evs = read_run(tmp_path / "own-wad", "evals")
    assert set(evs["map"]) == {"shooting_practice"} and len(evs) == 2
    assert (evs.score == 100 * evs.kills).all()
    # --score: the user's rule, a survival term included, scores the same map; it is
    # written into the run's run.toml.
    code, out = qd(
        "evaluate",
        "--config",
        QUICK,
        "--weights",
        weights,
        "--map",
        "maps/shooting_practice.wad",
        "--score",
        "kills=50,survival=2",
        "--episodes",
        "2",
        "--results",
        tmp_path,
        "--name",
        "own-rule",
        "--workers",
        "1",
    )
    assert code == 0, out
    ruled = read_run(tmp_path / "own-rule", "evals")
    frameskip = load_config(QUICK).game.frameskip
    expected = 50 * ruled.kills + 2.0 * ruled.steps * frameskip / 35
    assert np.allclose(ruled.score, expected) and (ruled.score > 50 * ruled.kills).all()
    assert tomllib.loads((tmp_path / "own-rule" / "run.toml").read_text())["run"]["score"] == {
        "kills": 50.0,
        "survival": 2.0,
    }
    code, out = qd("evaluate", "--config", QUICK, "--weights", weights, "--score", "frags=1")
    assert code == 2 and "--score: 'frags=1' is not TERM=WEIGHT" in out
    # The same weights under a config whose shooting grid differs: refused, one line.
    other = tmp_path / "other.toml"
    other.write_text(f'base = "{Path(QUICK).resolve()}"\n[modules.shooting.grid]\nn_angle = 9\n')
    code, out = qd(
        "evaluate",
        "--config",
        other,
        "--weights",
        weights,
        "--episodes",
        "1",
        "--results",
        tmp_path,
        "--name",
        "bad",
    )
    assert code == 2 and "different feature grid" in out
    assert not (tmp_path / "bad").exists()


@pytest.mark.engine
def test_evaluate_record_saves_demo_trace_and_video_that_agree_with_the_log(tmp_path):
    import imageio.v2 as iio

    from qdcli.run.loop.trace import read_trace

    pre = pretrain_shooting(tmp_path)
    rec = tmp_path / "rec"
    code, out = qd(
        "evaluate",
        "--config",
        QUICK,
        "--weights",
        pre,
        "--map",
        "shooting_practice",
        "--episodes",
        "1",
        "--results",
        tmp_path,
        "--name",
        "ev",
        "--workers",
        "1",
        "--record",
        rec,
    )
    assert code == 0, out
    assert sorted(p.name for p in rec.iterdir() if not p.name.endswith(".mp4.csv")) == [
        "seed0-ep0.lmp",
        "seed0-ep0.mp4",
        "seed0-ep0.trace.csv",
    ]
    meta, rows = read_trace(rec / "seed0-ep0.trace.csv")
    row = read_run(tmp_path / "ev", "evals").iloc[0]
    assert meta["map"] == "shooting_practice" and len(rows) == row.steps
    assert rows[-1].score == row.score  # the overlay's score is the logged score
    assert {r.action_name for r in rows} <= set(load_config_actions())
    frames = iio.mimread(rec / "seed0-ep0.mp4", memtest=False)
    assert abs(len(frames) - rows[-1].tic) <= 2


def load_config_actions() -> tuple[str, ...]:
    from qdcli.config import load_config

    return load_config(QUICK).game.actions


@pytest.mark.engine
def test_bootstrap_on_timeout_stops_one_step_before_the_timeout_and_learns_from_it(tmp_path):
    """navigation_practice ends only by its timeout (2100 tics: 700 steps of 3 tics).
    Terminal (the default): 700 steps, the last one's target its reward alone. Truncated:
    699 steps, the last update bootstraps from the state the engine still gave."""
    runs = {}
    for flag in ("false", "true"):
        runs[flag] = train(
            tmp_path, flag, "--module", "exploration", "--seeds", "1", "--steps", "1500",
            "--eval-every", "0", "--eval-episodes", "0", "--workers", "1",
            "--set", f"agent.bootstrap_on_timeout={flag}", method="pretrain",
        )  # fmt: skip
    terminal, truncated = (frames(runs[f])[0] for f in ("false", "true"))
    assert list(terminal.steps) == [700, 700, 100] and list(truncated.steps) == [699, 699, 102]
    assert list(truncated.end_reason) == ["timeout", "timeout", "budget"]
    assert list(terminal.end_reason) == ["timeout", "timeout", "budget"]
    # The first step of each episode is the same (same engine seeds), the learning not.
    w = {f: load_weights(runs[f] / "seed=0" / "weights.npz").modules["exploration"].weights
         for f in runs}  # fmt: skip
    assert not np.array_equal(w["false"], w["true"])
    stored = tomllib.loads((runs["true"] / "run.toml").read_text())
    assert stored["config"]["agent"]["bootstrap_on_timeout"] is True
