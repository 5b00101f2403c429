"""`qd baseline`: stable-baselines3 agents through qdcli.envs, logged as qd runs.

The runs need the optional extra (`qdcli[baselines]`); without stable-baselines3 they
are skipped with the reason, and only the refusal without the extra is tested.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pandas as pd
import pytest
from same_run import assert_same_run
from thesis_names import MODULE_NAMES
from typer.testing import CliRunner

from qdcli.cli.app import app
from qdcli.errors import QdError
from qdcli.run.folder.logs import read_run

QUICK = "experiments/quick.toml"
HAVE_SB3 = importlib.util.find_spec("stable_baselines3") is not None
needs_sb3 = pytest.mark.skipif(
    not HAVE_SB3, reason="stable-baselines3 is not installed (the optional qdcli[baselines])"
)


def qd(*args) -> tuple[int, str]:
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.output


def baseline(results: Path, name: str, *extra) -> Path:
    code, out = qd("baseline", "--config", QUICK, "--results", results, "--name", name,
                   "--seeds", "1", "--eval-episodes", "1", "--workers", "1", *extra)  # fmt: skip
    assert code == 0, out
    return results / name


def test_without_the_extra_it_is_refused_in_one_line(monkeypatch):
    from qdcli.baselines import sb3

    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # import fails
    with pytest.raises(
        QdError, match=r"needs stable-baselines3 .*pip install 'qdcli\[baselines\]'"
    ):
        sb3.check_available()


@needs_sb3
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--algo", "sac"], "--algo: expected one of ppo, dqn, got 'sac'"),
        (["--obs", "depth"], "--obs: expected one of features, rgb, got 'depth'"),
        (["--map", "nowhere"], "--map: unknown map 'nowhere'"),
    ],
)
def test_bad_choices_are_one_line_and_leave_nothing(tmp_path, args, message):
    code, out = qd("baseline", "--config", QUICK, "--results", tmp_path, "--name", "x", *args)
    assert code == 2 and message in out and "Traceback" not in out
    assert not (tmp_path / "x").exists()


@needs_sb3
@pytest.mark.engine
def test_ppo_run_has_qds_schema_budget_and_evaluations(tmp_path):
    run = baseline(tmp_path, "ppo", "--steps", "400", "--eval-every", "200")
    eps, evs = read_run(run, "episodes"), read_run(run, "evals")
    # Episodes tile exactly the budget; the last one is cut by it.
    assert eps.step_start.iloc[0] == 0 and eps.step_end.iloc[-1] == 400
    assert (eps.step_start.iloc[1:].to_numpy() == eps.step_end.iloc[:-1].to_numpy()).all()
    assert eps.end_reason.iloc[-1] == "budget" and set(eps.method) == {"baseline"}
    assert (eps.score == 100 * eps.kills).all()  # deathmatch_practice's rule
    parts = eps[[f"reward_{m}" for m in MODULE_NAMES]].sum(axis=1)
    assert eps.reward.to_numpy() == pytest.approx(parts.to_numpy())
    assert eps[[f"obey_{m}" for m in MODULE_NAMES]].isna().all().all()
    # Evaluations as qd's: before training, every 200 steps, one validation episode each.
    assert sorted(evs.train_step) == [0, 200, 400] and set(evs["map"]) == {"validation"}
    toml = (run / "run.toml").read_text()
    assert 'agent = "ppo-features"' in toml and 'method = "baseline"' in toml
    # qd summary and qd plot take it beside qd's own agents.
    code, out = qd("train", "--config", QUICK, "--results", tmp_path, "--name", "qd",
                   "--seeds", "1", "--steps", "400", "--eval-every", "200",
                   "--eval-episodes", "1", "--workers", "1")  # fmt: skip
    assert code == 0, out
    from qdcli.analysis import summary

    rows, pairs = summary.summarize([run, tmp_path / "qd"], n_boot=50)
    assert rows["agent"].tolist() == ["ppo-features", "q_decomposition"] and len(pairs) == 1
    code, out = qd("plot", run, tmp_path / "qd", "--out", tmp_path / "fig", "--format", "png")
    assert code == 0, out
    drawn = pd.read_csv(tmp_path / "fig" / "validation.csv")
    assert set(drawn["run"]) == {"ppo", "qd"}


@needs_sb3
@pytest.mark.engine
def test_dqn_learns_deterministically_and_resumes_unfinished_seeds(tmp_path):
    # 300 steps: past DQN's learning_starts (100), so its network is updated.
    args = ("--steps", "300", "--eval-every", "0", "--seeds", "2")
    one, two = baseline(tmp_path, "one", "--algo", "dqn", *args), None
    eps = read_run(one, "episodes")
    # Random actions until learning_starts, then SB3's schedule (1 -> 0.05 over 10%).
    warm = eps.step_start < 100
    assert (eps.epsilon[warm] == 1.0).all() and (eps.epsilon[~warm] < 1.0).all()
    assert warm.sum() == 2 and (~warm).any()  # each seed's first episode
    two = baseline(tmp_path, "two", "--algo", "dqn", *args)
    assert_same_run(one, two)
    # An unfinished seed (no evals log) reruns on --resume; a finished one is kept.
    (two / "seed=1" / "evals.parquet").unlink()
    kept = (two / "seed=0" / "evals.parquet").stat().st_mtime_ns
    baseline(tmp_path, "two", "--algo", "dqn", *args, "--resume")
    assert (two / "seed=0" / "evals.parquet").stat().st_mtime_ns == kept
    assert_same_run(one, two)


@needs_sb3
@pytest.mark.engine
def test_ppo_on_pixels_runs(tmp_path):
    run = baseline(tmp_path, "pix", "--obs", "rgb", "--steps", "100", "--eval-every", "0")
    assert read_run(run, "episodes").step_end.max() == 100
    assert 'agent = "ppo-rgb"' in (run / "run.toml").read_text()
