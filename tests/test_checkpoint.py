"""Checkpoints without pickle: a typed object in an .npz, exact round trip, and results
folders that cannot run code (a planted pickle is refused, unopened)."""

from __future__ import annotations

import pickle
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from qdcli.agent.modular_agent import ModularAgent
from qdcli.agent.weights import save_weights
from qdcli.cli.app import app
from qdcli.errors import QdError
from qdcli.run.folder.checkpoint import (
    Checkpoint,
    checkpoint_path,
    load_checkpoint,
    save_checkpoint,
)

PACKAGE = Path(__file__).resolve().parent.parent / "qdcli"
QUICK = Path(__file__).resolve().parent.parent / "experiments" / "quick.toml"
runner = CliRunner()


def qd(*args) -> tuple[int, str]:
    result = runner.invoke(app, [str(a) for a in args])
    return result.exit_code, result.output


def _agent(seed: int) -> ModularAgent:
    return ModularAgent(
        ["ammo", "shooting"], [7, 12], 4, gamma=0.9, bias_index=[6, None],
        rng=np.random.default_rng(seed),
    )  # fmt: skip


def _features(rng: np.random.Generator) -> list[np.ndarray]:
    return [rng.choice(7, 2, replace=False), rng.choice(12, 3, replace=False)]


def _play(agent: ModularAgent, rng: np.random.Generator, steps: int) -> list[int]:
    actions = []
    for _ in range(steps):
        actions.append(agent.step(rng.random(2), _features(rng), alpha=0.1, epsilon=0.3))
    return actions


def test_a_checkpoint_round_trips_exactly_and_resumes_the_agent_bit_identically(tmp_path):
    rng = np.random.default_rng(1)
    agent = _agent(7)
    agent.begin_episode(_features(rng), 0.3)
    _play(agent, rng, 50)  # mid-episode: the agent holds s, a and obey counters
    finished = {"health": np.random.default_rng(2).normal(size=(4, 9))}
    ckpt = Checkpoint(3, 500, 2500, 17, 2, agent.state_dict(), finished, False, 17, 6)
    path = checkpoint_path(tmp_path)
    save_checkpoint(path, ckpt)
    back = load_checkpoint(path)
    assert path.name == "checkpoint.npz"
    assert (back.phase_index, back.phase_step, back.total_step, back.episode) == (3, 500, 2500, 17)
    assert (back.eval_index, back.done, back.n_episode_rows, back.n_eval_rows) == (2, False, 17, 6)
    np.testing.assert_array_equal(back.finished["health"], finished["health"])
    assert back.agent["rng"] == ckpt.agent["rng"]  # the 128-bit PCG64 state, exactly
    # The restored agent continues exactly as the original does.
    restored = _agent(0)  # another seed: everything must come from the checkpoint
    restored.load_state_dict(back.agent)
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    assert _play(agent, rng_a, 200) == _play(restored, rng_b, 200)
    for name in agent.module_names:
        np.testing.assert_array_equal(agent.weights[name], restored.weights[name])


def test_no_pickle_in_the_package():
    imports = re.compile(r"^\s*(import|from)\s+(c?pickle|dill|cloudpickle|shelve)\b", re.M)
    users = [p for p in PACKAGE.rglob("*.py") if imports.search(p.read_text())]
    assert users == []


class _Payload:
    """Unpickling this creates `marker`: proof that code ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def _plant_object_array(path: Path, marker: Path) -> None:
    """An .npz whose 'header' entry is an object array holding the payload."""
    arr = np.empty(1, dtype=object)
    arr[0] = _Payload(marker)
    np.savez(path, header=arr)


@pytest.mark.parametrize(
    ("plant", "message"),
    [
        (
            "checkpoint.pkl",
            "{seed}/checkpoint.pkl: a pickled checkpoint (an older qd's, or not qd's); qd "
            "never opens pickles, since loading one can run code: delete the seed folder to "
            "rerun it",
        ),
        ("pickle-as-npz", "{seed}/checkpoint.npz: corrupt checkpoint file (not an .npz archive)"),
        (
            "object-array",
            "{seed}/checkpoint.npz: corrupt checkpoint file (an entry holds pickled Python "
            "objects, which qd never loads)",
        ),
    ],
)
def test_a_planted_pickle_runs_no_code_on_status_and_resume(tmp_path, plant, message):
    """A results folder laid out as a one-run grid; its seed's checkpoint replaced by a
    payload. Neither `qd experiment status` nor `--resume` runs it; both say one line."""
    grid = tmp_path / "grid.toml"
    grid.write_text(
        f'base = "{QUICK}"\n[experiment]\nname = "g"\n'
        '[[experiment.runs]]\nname = "train"\nmethod = "train"\n'
    )
    results = tmp_path / "results"
    budget = ("--seeds", "1", "--steps", "100", "--eval-every", "0", "--eval-episodes", "1")
    run = results / "g" / "train"
    seed = run / "seed=0"
    # A run folder as `qd experiment run` leaves it (no engine needed for this test).
    code, out = qd("experiment", "status", grid, "--results", results, *budget)
    assert code == 0, out
    seed.mkdir(parents=True)
    (run / "run.toml").write_text("[run]\nmethod = 'train'\n")
    marker = tmp_path / "code-ran"
    if plant == "checkpoint.pkl":
        (seed / "checkpoint.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    elif plant == "pickle-as-npz":
        (seed / "checkpoint.npz").write_bytes(pickle.dumps(_Payload(marker)))
    else:
        _plant_object_array(seed / "checkpoint.npz", marker)
    expected = "qd: error: " + message.format(seed=seed)

    code, out = qd("experiment", "status", grid, "--results", results, *budget)
    assert (code, out.strip()) == (2, expected)
    assert not marker.exists()
    with pytest.raises(QdError):
        load_checkpoint(checkpoint_path(seed))
    assert not marker.exists()


@pytest.mark.engine
def test_resume_of_a_run_with_a_planted_pickle_runs_no_code(tmp_path):
    args = ("--config", QUICK, "--results", tmp_path, "--name", "r", "--workers", "1")
    budget = ("--seeds", "1", "--steps", "100", "--eval-every", "0", "--eval-episodes", "1")
    code, out = qd("train", *args, *budget)
    assert code == 0, out
    seed = tmp_path / "r" / "seed=0"
    ckpt = load_checkpoint(checkpoint_path(seed))
    save_checkpoint(checkpoint_path(seed), replace(ckpt, done=False))  # interrupted
    marker = tmp_path / "code-ran"
    (seed / "checkpoint.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    code, out = qd("train", *args, *budget, "--resume")
    assert code == 2
    lines = out.strip().splitlines()
    assert lines[-1].startswith(f"qd: error: {seed}/checkpoint.pkl: a pickled checkpoint")
    assert [ln for ln in lines if "error" in ln or "Traceback" in ln] == lines[-1:]
    assert not marker.exists()
    (seed / "checkpoint.pkl").unlink()
    _plant_object_array(seed / "checkpoint.npz", marker)
    code, out = qd("train", *args, *budget, "--resume")
    assert code == 2 and out.strip().splitlines()[-1] == (
        f"qd: error: {seed}/checkpoint.npz: corrupt checkpoint file (an entry holds pickled "
        "Python objects, which qd never loads)"
    )
    assert not marker.exists()


def test_a_corrupt_weights_file_says_so_without_advising_pickles(tmp_path):
    marker = tmp_path / "code-ran"
    planted = tmp_path / "weights.npz"
    _plant_object_array(planted, marker)
    pickled = tmp_path / "pickled.npz"
    pickled.write_bytes(pickle.dumps(_Payload(marker)))
    good = tmp_path / "good.npz"
    save_weights(good, ("ATTACK",), [])
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:-40])
    for path, reason in [
        (planted, "an entry holds pickled Python objects, which qd never loads"),
        (pickled, "not an .npz archive"),
        (truncated, "File is not a zip file"),
    ]:
        code, out = qd("evaluate", "--config", QUICK, "--weights", path,
                       "--results", tmp_path / "res", "--episodes", "1")  # fmt: skip
        assert (code, out.strip()) == (2, f"qd: error: {path}: corrupt weights file ({reason})")
        assert "allow_pickle" not in out
    assert not marker.exists() and not (tmp_path / "res").exists()
